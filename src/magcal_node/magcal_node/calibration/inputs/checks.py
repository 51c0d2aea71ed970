"""The input checks of :func:`~.fitting.fit`: arguments, frozen, stuck or clipped data, units.

:func:`prepare` turns a request whose model and method are resolved into the
:class:`~.context.FitContext` an estimator works on, or raises :class:`InputDataError`.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from ..errors import InputDataError
from ..models.catalog import default_parameter_names, is_orsted, METHODS, MODELS
from ..models.orsted import ORSTED_STATIC
from ..numerics.robust import median
from ..units import parse_field
from ..warning_codes import FitWarning, warning
from .context import FitContext
from .data import CalibrationData


#: The sizes the fit computes with: the largest raw reading (any unit), the field modulus
#: [T] and the noise level (raw units) must each lie in this range. Beyond it no sensor reads,
#: and the fit's products of squares overflow or underflow (it works from 1e-60 to 1e55
#: times readings in tesla, and fails at 1e-90 and 1e85).
VALUE_RANGE = (1e-50, 1e50)


def check_value(value: float, name: str, unit: str) -> float:
    """Return ``value`` if it lies in :data:`VALUE_RANGE`, else raise InputDataError naming it."""
    low, high = VALUE_RANGE
    if not low <= value <= high:           # (NaN and the infinities are outside)
        raise InputDataError(f'{name} must be positive and finite, from {low:.0e} to '
                             f'{high:.0e} {unit}, got {value!r}')
    return value


def check_readings(rows: NDArray[np.float64], units: str
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Refuse finite raw readings, as (3, N >= 1) rows, that never change or are beyond any sensor.

    Returns each axis's largest and smallest reading. Beyond :data:`VALUE_RANGE` the fit's
    squares overflow or underflow; readings that never change determine nothing (the fit
    would divide by their zero spread). (Every caller has refused empty data before.)
    """
    n = rows.shape[1]
    top, bottom = rows.max(axis=1), rows.min(axis=1)
    if n > 1 and not float((top - bottom).max()) > 0.0:
        first = rows[:, 0]
        raise InputDataError(
            f'all {n} raw readings are the same vector ({first[0]:.6g}, {first[1]:.6g}, '
            f'{first[2]:.6g}) {units}: the sensor did not turn, or its output is frozen; '
            'there is nothing to calibrate')
    largest = max(float(top.max()), -float(bottom.min()))   # the largest |x|
    if not VALUE_RANGE[0] <= largest <= VALUE_RANGE[1]:
        raise InputDataError(
            f'the raw readings reach {largest:.3g} {units} at most: outside the range of any '
            f'sensor ({VALUE_RANGE[0]:.0e} to {VALUE_RANGE[1]:.0e}); check the units and the '
            'file')
    return top, bottom


def check_arguments(data, model: str, method: str) -> None:
    """Refuse arguments of the wrong kind with an error naming the argument."""
    if not isinstance(data, CalibrationData):
        raise InputDataError(f'data must be a CalibrationData, got {type(data).__name__}')
    if model not in MODELS:
        raise InputDataError(f'model must be one of {", ".join(MODELS)}, got {model!r}')
    if method not in METHODS:
        raise InputDataError(f'method must be one of {", ".join(METHODS)}, got {method!r}')


def prepare(data: CalibrationData, model: str, method: str, robust: bool, field,
            noise_std: Optional[float], prior, intervals, tref_s: float, tref_a: float,
            tref_t: Optional[float], rcond: float, max_iterations: int,
            tolerance: float) -> FitContext:
    """Check a request whose model and method are resolved; return its context.

    The arguments are :func:`~.fitting.fit`'s (``tref_s``, ``tref_a`` [degC] and ``tref_t``
    [s] its reference temperatures and time); ``field`` is a modulus [T] or a string with
    its unit. Raises :class:`InputDataError` naming the first thing wrong.
    """
    has_vector = data.reference_vector is not None
    if method == 'thin_shell_bisection' and is_orsted(model):
        raise InputDataError('method thin_shell_bisection fits the linear12 model only')
    if method == 'vector' and not has_vector:
        raise InputDataError("method 'vector' needs reference vectors "
                             '(reference_vector, or ref_x,ref_y,ref_z columns)')
    if noise_std is not None:
        noise_std = check_value(float(noise_std), 'noise_std', 'raw units')
    warnings: list[FitWarning] = []
    rows = np.ascontiguousarray(data.raw.T)  # per-axis passes over contiguous rows: fast
    extremes = _sanity_check_rows(data, rows)
    n = data.n_samples
    field_arr: Optional[NDArray[np.float64]] = None
    if method != 'vector':
        if field is not None:
            value = parse_field(field) if isinstance(field, str) else float(field)
            check_value(value, 'field', 'T')
            if data.reference_scalar is not None:
                warnings.append(warning('field_overrides_reference'))
            field_arr = np.full(n, value)
            field_value = value                  # the median of n equal values
        elif data.reference_scalar is not None:
            field_arr = data.reference_scalar
        elif has_vector:
            field_arr = np.linalg.norm(data.reference_vector, axis=1)
        else:
            raise InputDataError('no reference: give the field modulus (field=, e.g. 50uT) or '
                                 'reference_scalar or reference_vector columns')
        if field is None:
            field_value = median(field_arr)
    else:
        field_value = median(np.linalg.norm(data.reference_vector, axis=1))
        if not field_value > 0.0:
            raise InputDataError('reference_vector is zero for most samples')
    if method == 'vector':
        needed = 5 if not is_orsted(model) else (len(ORSTED_STATIC) // 3 + 2)
    elif method == 'thin_shell_bisection':
        needed = 13
    else:
        needed = 10
    if n < needed:
        raise InputDataError(f'too few samples: {n} (method {method} of {model} needs at '
                             f'least {needed})')
    names = default_parameter_names(model, method)
    prior_dict: dict[str, tuple[float, float]] = {}
    if prior:
        if method == 'vector' and not is_orsted(model):
            raise InputDataError('prior: the closed-form vector fit of linear12 takes no '
                                 'priors (use the scalar or orsted estimators)')
        for name, spec in prior.items():
            if name not in names:
                raise InputDataError(f'prior: {name!r} is not a parameter of {model} '
                                     f'({method}); use {", ".join(names)}')
            try:
                value, std = (float(v) for v in spec)
            except (TypeError, ValueError):
                raise InputDataError(f'prior: {name!r} must be (value, std)') from None
            if not (math.isfinite(value) and math.isfinite(std) and std > 0.0):
                raise InputDataError(f'prior: {name!r} needs a finite value and std > 0')
            prior_dict[name] = (value, std)
    if data.time is not None and tref_t is None:
        tref_t = float(data.time[0])
    raw_median = _units_check(data, field_value, warnings)
    reference_std_t = None
    if (method != 'vector' and field is None and data.raw_std is not None
            and data.reference_scalar is not None and data.reference_std is not None):
        reference_std_t = data.reference_std
    ctx = FitContext(data=data, model=model, method=method, robust=bool(robust),
                     field=field_arr, field_value=field_value, noise_std=noise_std,
                     prior=prior_dict, rcond=float(rcond), max_iterations=int(max_iterations),
                     tolerance=float(tolerance), tref_sensor=float(tref_s),
                     tref_electronics=float(tref_a), tref_time=tref_t, intervals=intervals,
                     warnings=warnings, reference_std_T=reference_std_t,
                     field_given=field is not None)
    ctx.cache['rows'] = (data.raw, rows)
    ctx.cache['extremes'] = (data.raw, extremes)
    if raw_median is not None:
        ctx.cache['median'] = (data.raw, raw_median)
    return ctx


#: An axis whose spread is below this fraction of the largest axis spread is stuck.
STUCK_FRACTION = 1e-6
#: This many samples (or this fraction of them) at exactly an axis's extreme is saturation.
SATURATED_MIN, SATURATED_FRACTION = 3, 0.02


#: Up to this many samples the saturation counts are taken for all axes at once.
_SMALL_N = 4096


def sanity_check(data: CalibrationData) -> None:
    """Refuse raw readings that never change, beyond any sensor's range, stuck or clipped.

    Stuck: an axis constant while the references vary; clipped: many readings at exactly an
    axis's extreme, the sensor's range.
    """
    _sanity_check_rows(data, np.ascontiguousarray(data.raw.T))


def _sanity_check_rows(data: CalibrationData, rows: NDArray[np.float64]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Do :func:`sanity_check` with the raw readings as (3, N) rows; return (top, bottom).

    ``top`` and ``bottom`` are each axis's largest and smallest raw reading.
    """
    raw = data.raw
    n = data.n_samples
    top, bottom = check_readings(rows, data.units)
    spread = top - bottom
    widest = float(spread.max())
    # Without reference vectors that vary on every axis, a constant axis may be a planar
    # rotation: the fit then reports the axis unobservable.
    ref = data.reference_vector
    ref_spread = np.ptp(ref, axis=0) if ref is not None and n >= 3 else None
    if (ref_spread is not None and widest > 0.0
            and ref_spread.min() > 0.1 * ref_spread.max()):
        for axis, name in enumerate('xyz'):
            if spread[axis] <= STUCK_FRACTION * widest:
                raise InputDataError(
                    f'axis {name} of the raw readings is stuck at {raw[0, axis]:.6g} (constant '
                    f'over all {n} samples while the others vary): a dead or disconnected '
                    'sensor axis cannot be calibrated')
    limit = max(SATURATED_MIN, int(np.ceil(SATURATED_FRACTION * n)))
    # fewer samples at the three axes' extremes together than the limit: none is saturated
    if n <= _SMALL_N and (np.count_nonzero(rows == top[:, None]) < limit
                          and np.count_nonzero(rows == bottom[:, None]) < limit):
        return top, bottom
    for axis, name in enumerate('xyz'):
        extremes = ((top[axis], 'largest'), (bottom[axis], 'smallest'))
        for extreme, which in extremes:
            count = int(np.count_nonzero(rows[axis] == extreme))
            if count >= limit and spread[axis] > 0.0:
                raise InputDataError(
                    f'{count} of {n} samples of axis {name} sit at exactly {extreme:.6g}, the '
                    f'{which} reading: saturated at the sensor range? Calibrate in a field '
                    'within the range, or leave those samples out')
    return top, bottom


def units_check(data: CalibrationData, field: float, warnings: list[FitWarning]) -> None:
    """Warn (``units_suspect``) when tesla readings look like microtesla, nanotesla or gauss.

    ``field`` is the expected modulus [T].
    """
    _units_check(data, field, warnings)


def _units_check(data: CalibrationData, field: float,
                 warnings: list[FitWarning]) -> Optional[float]:
    """Do :func:`units_check`; return the median modulus of every raw reading if it took it.

    (It takes every reading up to 19999 of them, and then the fit's rounding floor reuses
    that median, see :meth:`.context.FitContext.raw_median`.)
    """
    if data.units != 'T':
        return None
    step = max(1, data.n_samples // 10000)
    sample = data.raw[::step]
    modulus = np.einsum('ij,ij->i', sample, sample)
    value = median(np.sqrt(modulus, out=modulus), overwrite=True)
    for low, high, unit in ((5.0, 1e3, 'uT'), (0.02, 5.0, 'G'), (2e3, 1e6, 'nT')):
        if low <= value < high:
            warnings.append(warning('units_suspect', median=value, unit=unit, field=field))
            break
    return value if step == 1 else None
