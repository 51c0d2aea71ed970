"""The F'SATI thin-shell interval-bisection procedure (seed section 2), kept as written.

It is the benchmark's baseline, not the recommended estimator (use ``scalar``).
:func:`fit_thin_shell` is its estimator: the bisection, then the covariance, bound and
observability of the result in the minimum-norm gauge of the rotations.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from ..errors import InputDataError
from ..inputs.context import FitContext
from ..metrology import observability as obs
from ..metrology.crlb import pinv_gauge
from ..models.linear12 import full_linear_scalar_jacobian, LINEAR12_NAMES, linear_parameters
from ..numerics.solver import STATUS_CONVERGED, STATUS_MAX_ITERATIONS, STATUS_SINGULAR
from ..warning_codes import FitWarning, warning
from .estimate import Estimate, failed, STATUS_UNDETERMINED

#: The 12 parameters of seed eq. 1, ``x~ = B x + A``, in the order of one pass.
EQ1_NAMES: tuple[str, ...] = ('B_x', 'B_xy', 'B_xz', 'B_yx', 'B_y', 'B_yz',
                              'B_zx', 'B_zy', 'B_z', 'A_x', 'A_y', 'A_z')


@dataclasses.dataclass
class ThinShellOutcome:
    """Result of :func:`thin_shell_bisection`: eq. 1's B and A and the search's history."""

    matrix: NDArray[np.float64]
    additive: NDArray[np.float64]
    sigma: float
    passes: int
    evaluations: int
    stopped: bool
    at_edge: list[str]  # parameters that ended outside their initial intervals
    intervals: NDArray[np.float64]
    #: Parameters still moving in the last pass, the fastest first.
    moving: list[str] = dataclasses.field(default_factory=list)


def sigma_eq2(calibrated: NDArray[np.float64], field) -> float:
    """Return seed eq. 2: sqrt(sum (|x~|^2 - |T|^2)^2 / (N - 1)) [T^2]."""
    e = np.einsum('ij,ij->i', calibrated, calibrated) - np.asarray(field) ** 2
    return float(np.sqrt(np.dot(e, e) / max(calibrated.shape[0] - 1, 1)))


def default_intervals(raw: NDArray[np.float64], field: float) -> NDArray[np.float64]:
    """Return (12, 2) intervals around the rough min/max start of each axis.

    Rough start: centre c = (max + min)/2 and half-range h = (max - min)/2 per axis, so
    B = diag(F/h), A = -B c. Intervals: B_ii within +-20 % of its start, off-diagonal B_ij
    within +-10 % of the mean diagonal, A_i within +-(0.2 F + 0.25 |A_i|).
    """
    top, bottom = raw.max(axis=0), raw.min(axis=0)
    centre, half = (top + bottom) / 2.0, (top - bottom) / 2.0
    if not np.all(half > 0.0):
        raise InputDataError('thin_shell_bisection: an axis of raw does not vary')
    diag = field / half
    b0 = np.diag(diag)
    a0 = -b0 @ centre
    mean = np.concatenate([b0.ravel(), a0])
    width = np.empty(12)
    width[:9] = 0.1 * diag.mean()
    width[[0, 4, 8]] = 0.2 * diag
    width[9:] = 0.2 * field + 0.25 * np.abs(a0)
    return np.stack([mean - width, mean + width], axis=1)


def parse_intervals(intervals, raw: NDArray[np.float64], field: float) -> NDArray[np.float64]:
    """Return (12, 2) intervals from a mapping of EQ1_NAMES, an array, or the default."""
    base = default_intervals(raw, field)
    if intervals is None:
        return base
    if isinstance(intervals, Mapping):
        unknown = sorted(set(intervals) - set(EQ1_NAMES))
        if unknown:
            raise InputDataError(f'intervals: unknown parameters {unknown}; use {EQ1_NAMES}')
        for name, (lo, hi) in intervals.items():
            base[EQ1_NAMES.index(name)] = (float(lo), float(hi))
        out = base
    else:
        out = np.asarray(intervals, dtype=float)
        if out.shape != (12, 2):
            raise InputDataError(f'intervals must have shape (12, 2), got {out.shape}')
    if not np.all(np.isfinite(out)) or not np.all(out[:, 1] > out[:, 0]):
        raise InputDataError('intervals: each must be finite with k_min < k_max')
    return out


def thin_shell_bisection(raw: NDArray[np.float64], field, intervals: NDArray[np.float64],
                         max_passes: int = 100, halvings: int = 32,
                         rtol: float = 1e-9) -> ThinShellOutcome:
    """Minimize eq. 2 over the 12 parameters of eq. 1 by the seed's interval halving.

    A pass is 12 cycles, one per parameter in EQ1_NAMES order. In a cycle the parameter's
    value is *found* (seed: "in each cycle the value of one parameter is found so to minimize
    the standard deviation") by repeating the seed's three steps ``halvings`` times: the
    parameter takes k_min, k_mean and k_max with the others at their current values (the
    start: the interval means), sigma of eq. 2 is evaluated for each (3 cost evaluations)
    and the interval is halved:

    1. sigma_mean <= sigma_min and sigma_mean <= sigma_max: keep k_mean, halve the width
       around it (ties with the mean go here);
    2. otherwise sigma_min < sigma_max: k_max = k_mean (keep the lower half);
    3. otherwise sigma_max < sigma_min: k_min = k_mean (keep the upper half);
    4. sigma_min == sigma_max < sigma_mean (not covered by the seed): keep the lower half.

    The seed's rules 2 and 3 require the mean between the ends; "both ends lower than the
    mean" (not covered) follows the lower end, where the seed's intent (move towards the lower
    sigma) points. After each halving k_mean is the midpoint of the new interval.

    The first pass searches the given intervals. Each later pass re-opens every parameter's
    interval, with its original width, centred on its current value (a single pass cannot
    undo the coupling between parameters, and a collapsed interval could not move any more).
    Passes repeat until sigma (at the current values, one evaluation per pass) stops falling:
    a relative decrease below ``rtol``, or ``max_passes``.

    The search runs on the readings centred on their mid-range ``c`` and divided by their
    half-range ``h`` per axis, ``x = (raw - c) / h``: eq. 1 is the same model there,
    ``x~ = B' x + A'`` with ``B' = B diag(h)`` and ``A' = A + B c``, and each interval maps to
    one that holds it (``B'`` exactly, ``A'`` by interval arithmetic). Without it, a sensor
    whose offset is large against its range (hard iron) has ``A`` and ``B`` so correlated that
    one parameter at a time crawls: hundreds of passes instead of tens. B and A are mapped
    back exactly; ``at_edge`` is judged against the given intervals, and ``moving`` names the
    parameters still moving in the last pass (by more than ``rtol`` of their interval).
    """
    field = np.asarray(field, dtype=float)
    given = np.array(intervals, dtype=float)
    top, bottom = raw.max(axis=0), raw.min(axis=0)
    centre = (top + bottom) / 2.0
    half = (top - bottom) / 2.0
    half = np.where(half > 0.0, half, 1.0)
    raw = (raw - centre) / half
    start = given.copy()
    start[:9] = given[:9] * np.tile(half, 3)[:, None]
    for i in range(3):
        ends = given[3 * i:3 * i + 3] * centre[:, None]
        start[9 + i] = given[9 + i] + (ends.min(axis=1).sum(), ends.max(axis=1).sum())
    f2 = field ** 2
    width0 = start[:, 1] - start[:, 0]
    bounds = start.copy()
    mean = bounds.mean(axis=1)
    denom = max(raw.shape[0] - 1, 1)
    ones = np.ones(raw.shape[0])
    cal = raw @ mean[:9].reshape(3, 3).T + mean[9:]
    best = sigma_eq2(cal, field)
    evaluations = 1
    passes = 0
    stopped = False
    before = mean.copy()
    for passes in range(1, max_passes + 1):
        before = mean.copy()
        if passes > 1:
            bounds = np.stack([mean - width0 / 2.0, mean + width0 / 2.0], axis=1)
        for k in range(12):
            row = k // 3 if k < 9 else k - 9
            basis = raw[:, k % 3] if k < 9 else ones
            others = np.einsum('ij,ij->i', cal, cal) - cal[:, row] ** 2 - f2
            base = cal[:, row] - mean[k] * basis
            lo, hi = bounds[k]
            mid = mean[k] if passes > 1 else 0.5 * (lo + hi)
            for _ in range(halvings):
                sig = []
                for value in (lo, mid, hi):
                    col = base + value * basis
                    e = others + col * col
                    sig.append(np.dot(e, e) / denom)
                evaluations += 3
                s_min, s_mean, s_max = sig
                if s_mean <= s_min and s_mean <= s_max:
                    quarter = (hi - lo) / 4.0
                    lo, hi = mid - quarter, mid + quarter
                elif s_min <= s_max:
                    hi = mid
                else:
                    lo = mid
                mid = 0.5 * (lo + hi)
            bounds[k] = (lo, hi)
            mean[k] = mid
            cal[:, row] = base + mid * basis
        cal = raw @ mean[:9].reshape(3, 3).T + mean[9:]
        sigma = sigma_eq2(cal, field)
        evaluations += 1
        falling = sigma < best * (1.0 - rtol)
        best = min(best, sigma)
        if not falling:
            stopped = True
            break
    matrix = mean[:9].reshape(3, 3) / half[None, :]
    additive = mean[9:] - matrix @ centre
    found = np.concatenate([matrix.ravel(), additive])
    at_edge = [EQ1_NAMES[k] for k in range(12)
               if not given[k, 0] <= found[k] <= given[k, 1]]
    moved = np.abs(mean - before) / width0
    moving = [EQ1_NAMES[k] for k in np.argsort(-moved) if moved[k] > rtol]
    bounds[:9] /= np.tile(half, 3)[:, None]
    bounds[9:] -= (matrix @ centre)[:, None]
    return ThinShellOutcome(matrix=matrix, additive=additive, sigma=sigma_eq2(cal, field),
                            passes=passes, evaluations=evaluations, stopped=stopped,
                            at_edge=at_edge, intervals=bounds, moving=moving)


def fit_thin_shell(ctx: FitContext) -> Estimate:
    """Fit linear12 by :func:`thin_shell_bisection` to the modulus ``ctx.field`` [T]."""
    d = ctx.data
    raw, field = d.raw, ctx.field
    bounds = parse_intervals(ctx.intervals, raw, ctx.field_value)
    outcome = thin_shell_bisection(raw, field, bounds)
    b_mat, a_vec = outcome.matrix, outcome.additive
    try:
        offset = -linalg.solve(b_mat, a_vec)
    except (linalg.LinAlgError, ValueError):
        return failed(ctx, LINEAR12_NAMES, STATUS_SINGULAR,
                      'bisection ended with a singular matrix', [],
                      iterations=outcome.passes, evaluations=outcome.evaluations)
    matrix = b_mat
    params = linear_parameters(matrix, offset)
    jac, gain = full_linear_scalar_jacobian(matrix, offset, raw)
    gain = ctx.modulus_gain(gain)
    rel = ctx.rel
    resid = np.linalg.norm((raw - offset) @ matrix.T, axis=1) - field
    z = resid / (gain * rel)
    sigma = float(np.sqrt(np.dot(z, z) / max(d.n_samples - 9, 1))) or 1e-300
    noise = ctx.absolute_noise if ctx.absolute_noise is not None else sigma
    scales = obs.linear_scales(matrix, ctx.field_value)
    fisher = obs.normalized_fisher(jac, 1.0 / (rel * gain) ** 2, scales, ctx.field_value)
    _, _, null, condition = obs.eigen_analysis(fisher, ctx.rcond)
    unobservable = obs.name_null_space(null, obs.linear12_candidates(matrix, scales))
    info = (jac / (rel * gain * sigma)[:, None] ** 2).T @ jac
    cov = pinv_gauge(info)
    info_crlb = (jac / (rel * gain * noise)[:, None] ** 2).T @ jac
    crlb = np.sqrt(np.clip(np.diag(pinv_gauge(info_crlb)), 0.0, None))
    rotations = {'rotation about x', 'rotation about y', 'rotation about z'}
    extra = [u for u in unobservable if u not in rotations]
    success = outcome.stopped and not extra
    if extra:
        message = obs.undetermined_message(extra, (raw - offset) @ matrix.T)
        status = STATUS_UNDETERMINED
    elif outcome.stopped:
        message = (f'sigma (eq. 2) stopped falling after {outcome.passes} passes '
                   f'({outcome.evaluations} cost evaluations)')
        status = STATUS_CONVERGED
    else:
        message = f'sigma still falling after {outcome.passes} passes'
        walked = [name for name in outcome.moving if name in outcome.at_edge]
        if walked:
            message += (': ' + ', '.join(walked) + ' walked out of their initial intervals '
                        'and were still moving')
        elif outcome.moving:
            message += ': ' + ', '.join(outcome.moving[:3]) + ' were still moving'
        geometry = obs.describe_geometry(d.reference_vector if d.reference_vector is not None
                                         else (raw - offset) @ matrix.T)
        if geometry:
            message += f' ({geometry})'
        status = STATUS_MAX_ITERATIONS
    warnings: list[FitWarning] = []
    if outcome.at_edge:
        warnings.append(warning('interval_edge', names=', '.join(outcome.at_edge)))
    return Estimate(success=success, status=status, message=message, model='linear12',
                    names=list(LINEAR12_NAMES), params=params, cov=cov, crlb=crlb,
                    matrix=matrix, offset=offset, accepted=np.ones(d.n_samples, dtype=bool),
                    calibrated=(raw - offset) @ matrix.T, directions=d.reference_vector,
                    vector=False, sigma_raw=noise, gain=gain, iterations=outcome.passes,
                    converged=outcome.stopped, condition=condition,
                    unobservable=sorted(set(unobservable) & rotations) + extra,
                    evaluations=outcome.evaluations, warnings=warnings)
