"""The human-readable summary of a calibration (shared by ``magcal fit``, ``session``, ``get``).

Offsets in nT, scale errors in ppm, non-orthogonality angles in arcsec (in degrees when one of
a line is above about 1 degree), each with its 1-sigma (propagated from the fit's covariance)
and rounded to the precision the 1-sigma supports (:mod:`.precision`); the residual rms against
the noise floor, also in ppm of the modulus. For raw counts, offsets are in counts and scales
in nT per count. The scales and angles are those of the sensor's own axes (the rows of
``M^-1``), which the mounting rotation does not change: they are the same from the soft-iron
part ``K`` of ``M = R K``. A vector fit whose mounting ``R`` is more than about 1 degree from
the identity gets a ``mounting:`` line; a modulus fit has no observable rotation and none.
"""

from __future__ import annotations

import math
from typing import Callable, Iterator, Optional, TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy import linalg
from scipy.optimize import approx_fprime

from ..models.catalog import is_orsted
from ..models.frames import nearest_axis_permutation, polar_split
from ..models.linear12 import AXES, linear_from_parameters
from ..models.orsted import orsted_full
from ..result import CalibrationResult, relative_note
from .precision import (angle_unit, estimate_parts, format_estimate, format_sigma, format_value,
                        NOT_AVAILABLE, PLUS_MINUS)
from .summary_operation import operation_lines

if TYPE_CHECKING:
    from ..metrology.budget import Budget

ARCSEC = math.degrees(1.0) * 3600.0

#: A residual rms above this many noise floors is pointed out in the summary.
EXCESS_RESIDUAL = 2.0
#: A mounting rotation of at most this angle [deg] is not printed.
MOUNTING_SMALL_DEG = 1.0
#: A mounting within this angle [deg] of a signed axis permutation is named as one.
PERMUTATION_WITHIN_DEG = 5.0


def _sensor_axes(matrix: NDArray[np.float64]):
    """Return (scale of each sensor axis, angle between axis pairs xy, xz, yz [rad])."""
    forward = linalg.inv(matrix)
    scale = np.linalg.norm(forward, axis=1)
    unit = forward / scale[:, None]
    angles = np.array([np.arcsin(np.clip(unit[i] @ unit[j], -1, 1))
                       for i, j in ((0, 1), (0, 2), (1, 2))])
    return scale, angles


def derived_quantities(result: CalibrationResult) -> list[tuple[str, str, int, int]]:
    """Return the summary's quantities: (label, unit, first index, count) and values, std.

    The values come from :func:`_derive`; this lists how the vector is laid out.
    """
    counts = result.units == 'counts'
    if is_orsted(result.model):
        rows = [('offset b0', 'count' if counts else 'nT', 0, 3),
                ('scale S0', 'count/uT' if counts else 'ppm', 3, 3),
                ('non-orthogonality u', 'arcsec', 6, 3)]
        names = set(result.parameter_names)
        extra = [('bA', 'count/degC' if counts else 'nT/degC'),
                 ('bt', 'count/h' if counts else 'nT/h'),
                 ('SA', 'count/uT/degC' if counts else 'ppm/degC'),
                 ('SS', 'count/uT/degC' if counts else 'ppm/degC'),
                 ('St', 'count/uT/h' if counts else 'ppm/h')]
        start = 9
        for group, unit in extra:
            if any(f'{group}_{i}' in names for i in (1, 2, 3)):
                rows.append((f'coefficient {group}', unit, start, 3))
            start += 3
        return rows
    return [('offset', 'count' if counts else 'nT', 0, 3),
            ('scale', 'nT/count' if counts else 'ppm', 3, 3),
            ('non-orthogonality (xy, xz, yz)', 'arcsec', 6, 3)]


def _derive(result: CalibrationResult) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    counts = result.units == 'counts'
    names = result.parameter_names
    if is_orsted(result.model):
        def orsted(p):
            m = orsted_full(p, names).reshape(8, 3)
            raw_unit = 1.0 if counts else 1e9
            sens = 1e-6 if counts else 1e6
            out = [m[0] * raw_unit, (m[1] * 1e-6) if counts else (m[1] - 1.0) * 1e6,
                   m[2] * ARCSEC, m[3] * raw_unit, m[4] * raw_unit * 3600.0,
                   m[5] * sens, m[6] * sens, m[7] * sens * 3600.0]
            return np.concatenate(out)
        return orsted

    def linear(p):
        matrix, offset = linear_from_parameters(p, names)
        scale, angles = _sensor_axes(matrix)
        if counts:
            return np.concatenate([offset, 1e9 / scale, angles * ARCSEC])
        return np.concatenate([offset * 1e9, (scale - 1.0) * 1e6, angles * ARCSEC])
    return linear


def derived_function(result: CalibrationResult
                     ) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """Return parameters -> the derived quantities of :func:`derived_quantities`."""
    return _derive(result)


def _propagate(result: CalibrationResult,
               func: Callable[[NDArray[np.float64]], NDArray[np.float64]]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return ``func(parameters)`` and its 1-sigma from the covariance (NaN without one)."""
    p = np.asarray(result.parameters, dtype=float)
    values = func(p)
    if result.covariance is None or not np.all(np.isfinite(p)):
        return values, np.full(values.shape, math.nan)
    step = np.maximum(np.abs(p), 1e-12) * 1e-7
    jac = np.atleast_2d(approx_fprime(p, func, step))
    cov = jac @ np.asarray(result.covariance) @ jac.T
    return values, np.sqrt(np.clip(np.diag(cov), 0.0, None))


def derived_values(result: CalibrationResult) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the derived quantities and their 1-sigma (NaN without a covariance)."""
    return _propagate(result, _derive(result))


def _tesla(value: float) -> str:
    if not math.isfinite(value):
        return NOT_AVAILABLE
    for scale, unit in ((1e-6, 'uT'), (1e-9, 'nT'), (1e-12, 'pT')):
        if abs(value) >= scale:
            return f'{format_value(value / scale, 4)} {unit}'
    return f'{value:.3g} T'


def _axis_name(sign: float, axis: int) -> str:
    return ('-' if sign < 0 else '') + AXES[axis]


def mounting_line(result: CalibrationResult) -> str | None:
    """Return the ``mounting:`` line of a vector fit whose rotation is not small, else None.

    ``M = R K`` (:func:`.frames.polar_split`): ``R`` takes sensor axes to reference axes.
    Within :data:`PERMUTATION_WITHIN_DEG` of a signed axis permutation ``P`` it is named
    (``sensor x -> reference -y, y -> x, z -> z``, with "an axis wired reversed" when
    ``det R = -1``), followed by the roll, pitch, yaw [deg] of the rest ``R P^T`` when that is
    above :data:`MOUNTING_SMALL_DEG`. Otherwise roll, pitch, yaw [deg] (ROS fixed axes xyz) of
    ``R``, or of ``R`` with sensor z negated when it is improper. A modulus fit (scalar,
    thin-shell, Ørsted) does not observe ``R``: None.
    """
    if result.method != 'vector' or is_orsted(result.model):
        return None
    names = result.parameter_names
    try:
        split = polar_split(linear_from_parameters(result.parameters, names)[0])
    except ValueError:
        return None
    reversed_axis = not split.proper
    if not reversed_axis and math.degrees(split.angle) <= MOUNTING_SMALL_DEG:
        return None
    permutation, rest = nearest_axis_permutation(split.rotation)
    named = (math.degrees(rest) <= PERMUTATION_WITHIN_DEG
             and (reversed_axis or not np.allclose(permutation, np.eye(3))))
    if named:
        right = permutation.T
    else:
        right = np.diag([1.0, 1.0, -1.0]) if reversed_axis else np.eye(3)

    def rpy(p: NDArray[np.float64]) -> NDArray[np.float64]:
        rotation = polar_split(linear_from_parameters(p, names)[0]).rotation @ right
        return np.degrees(polar_split(rotation).roll_pitch_yaw)

    def angles() -> str:
        nominal = rpy(np.asarray(result.parameters, dtype=float))

        def unwrapped(p: NDArray[np.float64]) -> NDArray[np.float64]:
            # Near +-180 deg a finite difference must not jump by a turn.
            return nominal + (rpy(p) - nominal + 180.0) % 360.0 - 180.0

        value, std = _propagate(result, unwrapped)
        text = ', '.join(f'{label} {format_estimate(value[i], std[i])}'
                         for i, label in enumerate(('roll', 'pitch', 'yaw')))
        return f'{text} (ROS fixed axes xyz, sensor to reference)'

    reversal = 'an axis wired reversed (det R = -1)'
    if not named:
        if reversed_axis:
            return f'mounting [deg]: {reversal}; with sensor z negated, {angles()}'
        return f'mounting [deg]: {angles()}'
    target = [int(np.flatnonzero(permutation[:, i])[0]) for i in range(3)]
    parts = [f'{AXES[i]} -> {_axis_name(permutation[target[i], i], target[i])}'
             for i in range(3)]
    text = f'mounting: sensor {parts[0].replace("-> ", "-> reference ")}, ' + ', '.join(parts[1:])
    if reversed_axis:
        text += f': {reversal}'
    if math.degrees(rest) > MOUNTING_SMALL_DEG:
        text += f'; then [deg] {angles()}'
    return text


def format_summary(result: CalibrationResult, budget: Optional['Budget'] = None) -> str:
    """Return a multi-line human summary of ``result``.

    With an uncertainty ``budget`` (:mod:`.budget`), each derived quantity gets a line of its
    budget; without one, a note says what the coefficients are relative to.
    """
    state = 'success' if result.success else 'FAILED'
    lines = [f'calibration {state}: model {result.model}, method {result.method}: '
             f'{result.message}']
    lines.append(f'samples: {result.n_samples} used, {result.n_rejected} rejected as '
                 f'outliers, {result.n_dropped} non-finite dropped; coverage '
                 f'{100 * result.coverage:.0f} % of 48 direction cells'
                 if math.isfinite(result.coverage) else
                 f'samples: {result.n_samples} used')
    if result.units == 'counts':
        lines.append('raw readings are counts: offsets in counts, scales in nT per count')
    if budget is not None and np.all(np.isfinite(result.parameters)):
        lines.extend(format_budget(result, budget))
        mounting = mounting_line(result)
        if mounting is not None:
            lines.append(mounting)
    elif np.all(np.isfinite(result.parameters)):
        values, std = derived_values(result)
        for label, unit, start, count in derived_quantities(result):
            axes = AXES if count == 3 else [str(i) for i in range(count)]
            if label.startswith('non-orthogonality ('):
                axes = ('xy', 'xz', 'yz')
            elif is_orsted(result.model):
                axes = ('1', '2', '3')
            value, sigma = values[start:start + count], std[start:start + count]
            if unit == 'arcsec':
                factor, unit = angle_unit(value)
                value, sigma = value * factor, sigma * factor
            parts = [f'{a} {format_estimate(value[i], sigma[i])}' for i, a in enumerate(axes)]
            lines.append(f'{label} [{unit}]: ' + ', '.join(parts))
        mounting = mounting_line(result)
        if mounting is not None:
            lines.append(mounting)
    lines.extend(operation_lines(result))
    if math.isfinite(result.residual_rms):
        text = f'residual rms {_tesla(result.residual_rms)}'
        if math.isfinite(result.noise_floor):
            text += f' (noise floor {_tesla(result.noise_floor)})'
        if result.field:
            ppm = format_value(1e6 * result.residual_rms / result.field, 4)
            text += f', {ppm} ppm of the modulus'
        text += f'; sigma eq. 2 {result.sigma_eq2:.4g} T^2'
        lines.append(text)
        excess = result.residual_rms / result.noise_floor if result.noise_floor > 0 else 0.0
        if excess > EXCESS_RESIDUAL:
            lines.append(
                f'note: the residual is {format_value(excess, 3)} x the noise floor: errors the '
                'model does not describe (non-linearity, a drifting field or reference, '
                'misaligned steps) dominate; the 1-sigma above come from the residual, not the '
                'noise floor')
    if math.isfinite(result.condition_number):
        lines.append(f'condition number {format_value(result.condition_number, 3)}, '
                     f'{result.iterations} iterations')
    if result.unobservable:
        lines.append('not determined by the data: ' + ', '.join(result.unobservable))
    for warning in result.warnings:
        lines.append(f'warning: {warning}')
    if budget is None and result.success:
        lines.append(f'note: {relative_note(result)} (--reference-certificate gives the '
                     'uncertainty budget)')
    return '\n'.join(lines)


def derived_budget(result: CalibrationResult, budget: 'Budget'
                   ) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
    """Return the summary's derived quantities and each budget line's 1-sigma of them.

    The quantities are those of :func:`.summary.derived_quantities` (offsets in nT, scales in
    ppm, angles in arcsec, ...), propagated by the Jacobian of their definition.
    """
    func = derived_function(result)
    p = np.asarray(result.parameters, dtype=float)
    step = np.maximum(np.abs(p), 1e-12) * 1e-7
    jac = np.atleast_2d(approx_fprime(p, func, step))
    return func(p), {line: np.sqrt(np.clip(np.diag(jac @ cov @ jac.T), 0.0, None))
                     for line, cov in budget.contributions.items()}


def labelled_quantities(result: CalibrationResult
                        ) -> Iterator[tuple[str, str, int, tuple[str, ...]]]:
    """Yield (label, unit, first index, axis names) of each group of derived quantities.

    The labels a budget prints and saves: ``offset x``, ``non-orthogonality xy``, and for an
    Ørsted model the terms' own axes ``1 2 3``.
    """
    for label, unit, start, count in derived_quantities(result):
        axes: tuple[str, ...] = AXES if count == 3 else tuple(str(i) for i in range(count))
        if label.startswith('non-orthogonality ('):
            label, axes = 'non-orthogonality', ('xy', 'xz', 'yz')
        elif is_orsted(result.model):
            axes = ('1', '2', '3')
        yield label, unit, start, axes


def format_budget(result: CalibrationResult, budget: 'Budget') -> list[str]:
    """Return one human line per derived quantity: each budget line, then k=1 and k=k.

    e.g. ``offset x 153.5 nT ± 0.021 (stat) ± 3.0 (coil residual field) → ± 3.0 nT (k=1),
    ± 6.0 (k=2)``. Lines of zero contribution are left out. Rounded by :mod:`.precision`.
    """
    values, parts = derived_budget(result, budget)
    combined = np.sqrt(sum(std ** 2 for std in parts.values()))
    k = budget.coverage_factor
    lines = []
    for label, unit, start, axes in labelled_quantities(result):
        count = len(axes)
        factor = 1.0
        if unit == 'arcsec':
            factor, unit = angle_unit(values[start:start + count])
        for i, axis in enumerate(axes):
            j = start + i
            value_text, _ = estimate_parts(values[j] * factor, combined[j] * factor)
            terms = ''.join(f' {PLUS_MINUS} {format_sigma(std[j] * factor)} ({line})'
                            for line, std in parts.items() if std[j] > 0.0)
            lines.append(f'{label} {axis} {value_text} {unit}{terms} → '
                         f'{PLUS_MINUS} {format_sigma(combined[j] * factor)} {unit} (k=1), '
                         f'{PLUS_MINUS} {format_sigma(k * combined[j] * factor)} '
                         f'(k={k:g})')
    return lines + [f'note: {note}' for note in budget.notes]
