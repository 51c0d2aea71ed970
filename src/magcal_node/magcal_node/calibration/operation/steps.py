"""``fit_operation``'s steps: validate, analyse what the data determine, fit, assemble.

The front door and the model are in :mod:`.operation.fit`; the iteration in
:mod:`.operation.estimate`; the held-out residual, heading error and shares in
:mod:`.report`; the mounting's name in :mod:`.mounting`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from ..errors import InputDataError
from ..estimators.thin_shell import sigma_eq2
from ..inputs.checks import check_readings, check_value
from ..metrology import observability as obs
from ..metrology.crlb import inversion_jacobian
from ..models.interference import InterferenceTerm
from ..models.linear12 import AXES, LINEAR12_NAMES, linear_parameters
from ..numerics.robust import coverage
from ..numerics.solver import STATUS_CONVERGED, STATUS_MAX_ITERATIONS
from ..result import CalibrationResult
from ..warning_codes import FitWarning, warning
from .data import body_reference, check_quaternions, finite_number, MIN_READINGS, OperationData
from .estimate import correlation_check, CORRELATION_RATIO, estimate, Fit, posterior, Problem
from .mounting import name_mounting, rotation_std_deg, sensor_convention
from .reference import attitude_bias, reference_figures, reference_model, stated_white_exceeds
from .report import attitude_std_from_residual, operation_figures
from .solver import Channel, scaled_inverse

#: Status of a fit refused because the data do not determine the parameters.
STATUS_UNDETERMINED = -3
#: Normalized information below which a delay counts as undetermined.
DELAY_RCOND = obs.RCOND
#: The attitude std is taken from the residual when it shows more than this many times the
#: one given, and its share of the residual is above this fraction of the noise's.
ATTITUDE_UNDERSTATED = 2.0
ATTITUDE_SIGNIFICANT = 0.3
#: The most delays the search grid may hold (the default step makes at most 101): each is a
#: fit of the channels' terms, and a step of nanoseconds would make billions.
MAX_DELAY_GRID = 10001
#: The most time blocks of the held-out residual (each is a refit without it; default 5).
MAX_BLOCKS = 100


def seen_attitude_std(prob: Problem, fit: Fit) -> float:
    """Return the attitude std [rad] the fit's residual shows (:mod:`.report`)."""
    accepted = fit.weight > 0
    matrix = np.linalg.inv(fit.forward)
    resid = (prob.raw[accepted] - fit.x[accepted] @ fit.theta.T) @ matrix.T
    ref = prob.ref[accepted]
    return attitude_std_from_residual(ref + resid, ref, fit.noise.raw ** 2 * matrix @ matrix.T)


@dataclasses.dataclass
class Prepared:
    """The validated arrays of a fit and what was left out on the way."""

    raw: NDArray[np.float64]
    time: NDArray[np.float64]
    attitude: NDArray[np.float64]
    field_world: NDArray[np.float64]
    ref: NDArray[np.float64]
    channels: list[Channel]
    regressors: list
    n_dropped: int
    warnings: list[FitWarning]
    temperature_sensor: Optional[NDArray[np.float64]] = None
    temperature_electronics: Optional[NDArray[np.float64]] = None


def _array(value, name: str, shape: tuple) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputDataError(f'{name} must be numeric') from err
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        raise InputDataError(f'{name} must have shape {shape}, got {arr.shape}'.replace(
            'None', 'N'))
    return arr


def prepare(data: OperationData, interference: bool, max_delay: float,
            estimate_delays: bool, temperatures: bool = False) -> Prepared:
    """Validate ``data``; drop non-finite readings and those outside a channel's span.

    ``temperatures``: keep the temperature columns given (a reading without a finite one
    is dropped then).
    """
    raw = _array(data.raw, 'raw', (None, 3))
    n = raw.shape[0]
    time = _array(data.time, 'time', (n,))
    attitude = _array(data.attitude, 'attitude', (n, 4))
    field_world = _array(data.field_world, 'field_world', (n, 3))
    if data.units not in ('T', 'counts'):
        raise InputDataError(f"units must be 'T' or 'counts', got {data.units!r}")
    if not np.all(np.isfinite(time)):
        raise InputDataError('reading times are not all finite')
    if n > 1 and np.any(np.diff(time) < 0.0):
        raise InputDataError('reading times are not in increasing order')
    attitude = check_quaternions(attitude)
    if not np.all(np.isfinite(field_world)):
        raise InputDataError('field_world is not all finite (a position outside the '
                             "field model's range?)")
    keep = np.all(np.isfinite(raw), axis=1)
    columns = {}
    if temperatures:
        for name in ('temperature_sensor', 'temperature_electronics'):
            value = getattr(data, name)
            if value is not None:
                columns[name] = _array(value, name, (n,))
                keep &= np.isfinite(columns[name])
    n_dropped = int(n - np.count_nonzero(keep))
    if n_dropped > n // 2:
        raise InputDataError(f'{n_dropped} of {n} readings are not finite')
    warnings: list[FitWarning] = []
    channels, regressors = [], []
    if interference:
        names = set()
        for reg in data.regressors:
            if reg.name in names:
                raise InputDataError(f'two regressor channels are named {reg.name!r}')
            names.add(reg.name)
            t = np.asarray(reg.time, dtype=float)
            v = np.asarray(reg.value, dtype=float)
            if t.ndim != 1 or t.shape != v.shape or t.size < 2:
                raise InputDataError(f'regressor {reg.name}: time and value must be 1-D of '
                                     'one length, at least 2 samples')
            good = np.isfinite(t) & np.isfinite(v)
            t, v = t[good], v[good]
            if t.size < 2 or np.any(np.diff(t) <= 0.0):
                raise InputDataError(f'regressor {reg.name} ({reg.source}): its times are '
                                     'not increasing, or fewer than 2 are finite')
            # a reading outside the channel's span is left out; within a delay of its ends
            # the channel's first or last value is held (np.interp), a small error there
            covered = (time >= t[0]) & (time <= t[-1])
            lost = int(np.count_nonzero(keep & ~covered))
            if lost:
                warnings.append(warning('regressor_span', count=lost, name=reg.name,
                                        start=float(t[0]), end=float(t[-1])))
            keep &= covered
            channels.append(Channel.of(reg.name, t, v))
            regressors.append(reg)
    if np.count_nonzero(keep) < max(MIN_READINGS, n // 2):
        raise InputDataError(f'only {int(np.count_nonzero(keep))} of {n} readings are finite '
                             'and covered by every regressor channel (at least '
                             f'{max(MIN_READINGS, n // 2)} are needed)')
    if not np.all(keep):
        raw, time = raw[keep], time[keep]
        attitude, field_world = attitude[keep], field_world[keep]
        columns = {name: value[keep] for name, value in columns.items()}
    check_readings(np.ascontiguousarray(raw.T), data.units)
    ref = body_reference(attitude, field_world)
    if np.any(np.einsum('ij,ij->i', ref, ref) <= 0.0):
        raise InputDataError('field_world is zero for some readings')
    return Prepared(raw, time, attitude, field_world, ref, channels, regressors, n_dropped,
                    warnings, columns.get('temperature_sensor'),
                    columns.get('temperature_electronics'))


def undetermined_channels(prep: Prepared, rcond: float) -> list[int]:
    """Return the channels whose coupling the data do not determine (normalized Fisher).

    Columns ``[B / F, 1, u_k / rms(u_k)]``; a channel's information after the other
    columns (a Schur complement, pseudo-inverse for degenerate others) below ``rcond``.
    """
    f = float(np.median(np.linalg.norm(prep.ref, axis=1)))
    dropped: list[int] = []
    while True:
        active = [k for k in range(len(prep.channels)) if k not in dropped]
        if not active:
            return dropped
        cols = [prep.ref / f, np.ones((prep.ref.shape[0], 1))]
        for k in active:
            u = prep.channels[k].at(prep.time, 0.0)
            rms = math.sqrt(float(np.mean(u * u)))
            cols.append((u / rms if rms > 0 else u)[:, None])
        x = np.concatenate(cols, axis=1)
        gram = x.T @ x / x.shape[0]
        info = []
        for j in range(len(active)):
            c = 4 + j
            others = [i for i in range(x.shape[1]) if i != c]
            g_oo = gram[np.ix_(others, others)]
            g_o = gram[others, c]
            info.append(float(gram[c, c] - g_o @ np.linalg.pinv(g_oo, rcond=1e-12) @ g_o))
        worst = int(np.argmin(info))
        if info[worst] >= rcond:
            return dropped
        dropped.append(active[worst])


def _parameter_units(names, channels_unit: dict[str, str], counts: bool) -> list[str]:
    raw = 'count' if counts else 'T'
    out = []
    for name in names:
        if name.startswith('M_'):
            out.append('T/count' if counts else '1')
        elif name.startswith('b_'):
            out.append(raw)
        elif name.startswith('tau_'):
            out.append('s')
        else:
            unit = channels_unit[name[2:-2]]
            out.append(raw if unit == '1' else f'{raw}/{unit}')
    return out


def _failed(data: OperationData, prep: Optional[Prepared], message: str,
            unobservable: list[str], warnings: list[FitWarning],
            condition: float = math.inf) -> CalibrationResult:
    names = list(LINEAR12_NAMES)
    nan = np.full(12, math.nan)
    n = prep.raw.shape[0] if prep is not None else data.n_samples
    return CalibrationResult(
        success=False, status=STATUS_UNDETERMINED, message=message, model='linear12',
        method='attitude', parameter_names=names, parameters=nan,
        parameter_units=_parameter_units(names, {}, data.units == 'counts'), covariance=None,
        std=nan.copy(), crlb_std=nan.copy(), matrix=np.full((3, 3), math.nan),
        offset=np.full(3, math.nan), residual_rms=math.nan, sigma_eq2=math.nan,
        noise_floor=math.nan, n_samples=n, n_rejected=0, iterations=0, converged=False,
        condition_number=condition, unobservable=unobservable,
        coverage=coverage(prep.ref) if prep is not None else math.nan,
        warnings=[w.text for w in warnings], warning_codes=[w.code for w in warnings],
        frame_id=data.frame_id, units=data.units, data_hash=data.digest(),
        reference_frame_id=data.reference_frame_id,
        n_dropped=prep.n_dropped if prep is not None else 0)


def geometry_unobservable(ref: NDArray[np.float64], raw: NDArray[np.float64],
                          rcond: float) -> tuple[list[str], float]:
    """Return the named combinations and the linear12 parameters the attitudes leave open.

    From the normalized design ``[B / F, 1]`` of each raw axis (:mod:`.observability`). A
    near-null direction ``(v, v_1)`` leaves ``dA = w v^T, db = w v_1`` open for any ``w``
    (the response to the body field along ``v``, against the offsets when ``v_1`` is not
    small), so ``dM = -M dA M = -(M w)(v^T M)``: every row of the M columns where the row
    ``v^T M`` is not small. That row is known even so: it is normal to ``A v_perp``, the
    determined response to the fields normal to ``v``. With more than one near-null field
    direction every M entry is open.
    """
    f = float(np.median(np.linalg.norm(ref, axis=1)))
    names, condition = obs.vector_design_analysis(ref, np.ones(ref.shape[0]), f, rcond)
    if not names:
        return [], condition
    design = np.concatenate([ref / f, np.ones((ref.shape[0], 1))], axis=1)
    values, vectors = np.linalg.eigh(design.T @ design / ref.shape[0])
    null = vectors[:, values < rcond]
    params = []
    if np.any(np.abs(null[3]) > 0.2):
        params += ['b_x', 'b_y', 'b_z']
    fields = null[:3][:, np.linalg.norm(null[:3], axis=0) > 0.2]
    if fields.shape[1] == 1:
        v = fields[:, 0] / np.linalg.norm(fields[:, 0])
        forward = np.linalg.lstsq(design, raw, rcond=1e-6)[0][:3].T / f
        perp = np.linalg.svd(np.eye(3) - np.outer(v, v))[0][:, :2]
        row = np.cross(forward @ perp[:, 0], forward @ perp[:, 1])
        row /= max(float(np.linalg.norm(row)), 1e-300)
        columns = [j for j in range(3) if abs(row[j]) > 0.2]
    else:
        columns = [0, 1, 2] if fields.shape[1] else []
    params = [f'M_{i}{AXES[j]}' for i in AXES for j in columns] + params
    return names + params, condition


def run(data: OperationData, *, model: str, robust: bool, estimate_delays: bool,
        max_delay_s: float, interference: bool, blocks: int,
        delay_step_s: Optional[float], mounting_convention: Optional[str],
        reference_temperature_sensor: float = 20.0,
        reference_temperature_electronics: float = 20.0,
        reference_time: Optional[float] = None, estimate_attitude_std: bool = True,
        estimate_reference_errors: bool = True, rcond: float = obs.RCOND
        ) -> CalibrationResult:
    """Fit in operation (see :func:`.fit.fit_operation`)."""
    if model not in ('linear12', 'orsted', 'orsted9'):
        raise InputDataError(f'model {model!r} is not available for fits in operation '
                             "('linear12', 'orsted' or 'orsted9')")
    if not isinstance(data, OperationData):
        raise InputDataError('fit_operation needs an OperationData')
    max_delay = finite_number(max_delay_s, 'max_delay_s', positive=True)
    attitude_std = finite_number(data.attitude_std_rad, 'attitude_std_rad')
    model_std = finite_number(data.field_model_std_T, 'field_model_std_T')
    bias_std, bias_time, bias_frame = attitude_bias(data)
    noise_std = (None if data.noise_std is None else check_value(
        finite_number(data.noise_std, 'noise_std', positive=True), 'noise_std', 'raw units'))
    try:
        blocks = int(blocks)
    except (TypeError, ValueError) as err:
        raise InputDataError(f'blocks must be an integer, got {blocks!r}') from err
    if not 0 <= blocks <= MAX_BLOCKS:
        raise InputDataError(f'blocks must be from 0 to {MAX_BLOCKS}, got {blocks}')
    convention = mounting_convention or sensor_convention(data.frame_id)
    if convention not in ('frd', 'flu'):
        raise InputDataError(f"mounting_convention must be 'frd' or 'flu', got {convention!r}")
    prep = prepare(data, interference, max_delay, estimate_delays,
                   temperatures=model == 'orsted')
    if blocks > prep.raw.shape[0]:
        raise InputDataError(f'blocks {blocks} is more than the {prep.raw.shape[0]} readings: '
                             'each block of the held-out residual needs readings of its own')
    warnings = list(prep.warnings)
    unobservable: list[str] = []
    for k in sorted(undetermined_channels(prep, rcond), reverse=True):
        ch = prep.channels[k]
        reg = prep.regressors[k]
        std = float(np.std(ch.at(prep.time, 0.0)))
        reason = 'does not vary' if std == 0.0 else 'does not vary apart from the other terms'
        warnings.append(warning('channel_constant', name=ch.name, source=reg.source,
                                reason=reason))
        unobservable.append(f'c_{ch.name}')
        del prep.channels[k]
        del prep.regressors[k]
    names_open, condition = geometry_unobservable(prep.ref, prep.raw, rcond)
    if names_open:
        warnings.append(warning('attitude_geometry', names=', '.join(names_open)))
        combos = [n for n in names_open if n[:2] not in ('M_', 'b_')]
        if len(combos) == 1:
            why = ('the attitudes turned the field about one body axis only (as a vehicle '
                   'that only yawed level: the offsets and the response along that axis are '
                   'left open); turn it through pitch and roll too')
        else:
            why = ('the attitudes hardly changed (the field stayed near one body direction): '
                   'turn the vehicle through many attitudes')
        message = obs.undetermined_message(combos[:1], prep.ref) + ': ' + why
        return _failed(data, prep, message, unobservable + names_open, warnings, condition)
    k = len(prep.channels)
    steps = [max(0.5 * float(np.median(np.diff(ch.time))), max_delay / 50.0)
             for ch in prep.channels]
    step = (finite_number(delay_step_s, 'delay_step_s', positive=True)
            if delay_step_s is not None else (min(steps) if steps else 0.1))
    if 2.0 * max_delay / step + 1.0 > MAX_DELAY_GRID:
        raise InputDataError(
            f'delay_step_s {step:g} s makes a grid of {2.0 * max_delay / step + 1.0:.3g} '
            f'delays over +-{max_delay:g} s: at most {MAX_DELAY_GRID} (a step of at least '
            f'{2.0 * max_delay / (MAX_DELAY_GRID - 1):.3g} s)')
    n = prep.raw.shape[0]
    edges = [int(round(j * n / blocks)) for j in range(blocks + 1)] if blocks >= 2 else [0, n]
    prob = Problem(prep.ref, prep.raw, prep.time, prep.channels, edges, attitude_std,
                   model_std, noise_std, max_delay, step)
    reference_model(prob, prep, bias_std, bias_time, bias_frame, estimate_reference_errors)
    estimated = np.full(k, bool(estimate_delays))
    if prob.nuisance is not None and estimate_attitude_std:
        seen_start = stated_white_exceeds(prob)
        if seen_start is not None and seen_start < prob.attitude_std:
            # the stated white attitude error explains more than the whole residual:
            # weights that took it, the raw noise floored, would be so anisotropic that
            # the nuisance's steps cycle with them; the residual's is taken instead
            warnings.append(warning('reference_std_exceeds_residual',
                                    attitude=prob.attitude_std, model=prob.model_std))
            prob.attitude_std = seen_start

    def solved(previous=None):
        """Return (fit, held) of the problem as it stands, or None if it is singular."""
        try:
            return estimate(prob, estimated if previous is None else previous.estimated,
                            robust, DELAY_RCOND, previous=previous)
        except np.linalg.LinAlgError:
            return None

    def singular():
        return _failed(data, prep, 'the normal equations are singular', unobservable,
                       warnings)

    got = solved()
    if got is None:
        return singular()
    fit, held = got
    for j in sorted(held):
        warnings.append(warning('delay_undetermined', name=prep.channels[j].name,
                                limit=max_delay))
        unobservable.append(f'tau_{prep.channels[j].name}')
    seen = seen_attitude_std(prob, fit) if estimate_attitude_std else 0.0
    if fit.noise_floored and prob.nuisance is not None and estimate_attitude_std \
            and seen < prob.attitude_std:
        # the stated white attitude error explains more than the residual: its weights,
        # with the raw noise floored, are so anisotropic that they cycle with the
        # nuisance's steps; the fit takes the residual's (the warning says it was
        # overstated)
        warnings.append(warning('reference_std_exceeds_residual', attitude=prob.attitude_std,
                                model=prob.model_std))
        prob.attitude_std = seen
        got = solved(fit)
        if got is None:
            return singular()
        fit = got[0]
        seen = prob.attitude_std
    if seen > ATTITUDE_UNDERSTATED * attitude_std and (
            seen * float(np.median(np.linalg.norm(prob.ref, axis=1)))
            > ATTITUDE_SIGNIFICANT * fit.noise.raw * math.sqrt(
                float(np.sum(np.linalg.inv(fit.forward) ** 2)) / 3.0)):
        # the residual shows more attitude error than stated: weights that took the
        # stated one would pretend the attitude more exact than it is
        warnings.append(warning('attitude_std_estimated', given=attitude_std, seen=seen))
        prob.attitude_std = seen
        got = solved(fit)
        if got is None:
            return singular()
        fit = got[0]
    for j in np.flatnonzero(fit.estimated):
        if abs(fit.delays[j]) >= max_delay - 0.5 * step:
            warnings.append(warning('delay_at_limit', name=prep.channels[j].name,
                                    delay=float(fit.delays[j]), limit=max_delay))
    if model != 'linear12':
        trefs = (finite_reference(reference_temperature_sensor, 'reference_temperature_sensor'),
                 finite_reference(reference_temperature_electronics,
                                  'reference_temperature_electronics'),
                 float(prep.time[0]) if reference_time is None
                 else finite_reference(reference_time, 'reference_time'))
        return orsted_result(data, prep, prob, fit, model, warnings, unobservable, condition,
                             blocks, convention, trefs, rcond)
    return assemble(data, prep, prob, fit, warnings, unobservable, condition, blocks,
                    convention)


def assemble(data: OperationData, prep: Prepared, prob: Problem, fit: Fit,
             warnings: list[FitWarning], unobservable: list[str], condition: float,
             blocks: int, convention: str) -> CalibrationResult:
    """Return the CalibrationResult of a converged iteration."""
    theta = fit.theta
    p0 = theta.shape[1]
    k = len(prep.channels)
    forward = theta[:, :3]
    matrix = np.linalg.inv(forward)
    offset = theta[:, 3].copy()
    coeff = theta[:, 4:].T                                   # (K, 3)
    idx_est = np.flatnonzero(fit.estimated)
    names = list(LINEAR12_NAMES)
    perm = [a * p0 + j for a in range(3) for j in range(3)] + [a * p0 + 3 for a in range(3)]
    for j, ch in enumerate(prep.channels):
        names += [f'c_{ch.name}_{axis}' for axis in 'xyz']
        perm += [a * p0 + 4 + j for a in range(3)]
        if fit.estimated[j]:
            names.append(f'tau_{ch.name}')
            perm.append(3 * p0 + int(np.flatnonzero(idx_est == j)[0]))
    post = posterior(prob, fit)
    m_info = post.m
    dof = max(3.0 * float(np.sum(fit.weight > 0)) - m_info, 1.0)
    s2 = fit.chi2 / dof
    transform = np.eye(len(names))
    transform[:12, :12] = inversion_jacobian(matrix)
    # the bound: the posterior's at the noise model and the priors; the covariance the same
    # with the data's information scaled by the residual (s^2 per degree of freedom)
    bound = transform @ scaled_inverse(post.marginal())[np.ix_(perm, perm)] @ transform.T
    marginal = scaled_inverse(post.marginal(max(s2, 1e-300)))
    cov = transform @ marginal[np.ix_(perm, perm)] @ transform.T
    ratio, factors = correlation_check(prob, fit, post, s2)
    if factors is not None and ratio > CORRELATION_RATIO:
        # residuals correlated in time (a drifting attitude bias, a field the model
        # lacks): the blocks' scores, not the model, say what the data determine
        scaled = marginal * np.outer(factors, factors)
        cov = transform @ scaled[np.ix_(perm, perm)] @ transform.T
        warnings.append(warning('correlated_residual', ratio=ratio))
    bias = prob.bias_budget
    if bias is not None:
        # a bias common to every attitude turns the body frame, dM = -[d]x M: the
        # mounting cannot tell it from its own rotation (budget, not in the bound)
        for axis, std in zip(np.eye(3), bias):
            column = (-np.cross(axis, matrix.T).T).ravel()
            cov[:9, :9] += std ** 2 * np.outer(column, column)
    params = np.concatenate([linear_parameters(matrix, offset)] + [
        np.concatenate([coeff[j], [fit.delays[j]] if fit.estimated[j] else []])
        for j in range(k)])
    accepted = fit.weight > 0
    n_acc = int(np.count_nonzero(accepted))
    # calibrated field [T]
    calibrated = prep.raw - offset
    if k:
        calibrated -= fit.x[:, 4:] @ coeff
    calibrated = calibrated @ matrix.T
    ref_acc = prob.ref[accepted]             # at the estimated nuisance
    cal_acc = calibrated[accepted]
    residual_rms = float(np.sqrt(np.mean((cal_acc - ref_acc) ** 2)))
    sig2 = sigma_eq2(cal_acc, np.linalg.norm(ref_acc, axis=1))
    figures = operation_figures(prob, fit, matrix, calibrated, prep.attitude,
                                prep.field_world, blocks)
    figures['correlation_ratio'] = ratio
    figures['attitude_bias_std_rad'] = float(np.sqrt(np.mean(
        (bias if bias is not None else prob.nuisance.bias_std if prob.nuisance is not None
         else np.zeros(3)) ** 2)))
    figures.update(reference_figures(prob.nuisance, post, s2))
    gain2 = float(np.trace(matrix @ matrix.T)) / 3.0
    floor_t = math.sqrt(fit.noise.raw ** 2 * gain2 + figures['attitude_share_T'] ** 2
                        + figures['field_model_share_T'] ** 2)
    floor = floor_t * math.sqrt(max(1.0 - len(names) / (3.0 * n_acc), 0.0))
    if fit.noise_floored and 'reference_std_exceeds_residual' not in [w.code for w in warnings]:
        warnings.append(warning('reference_std_exceeds_residual',
                                attitude=prob.attitude_std, model=prob.model_std))
    cov_frac = coverage(prep.ref)
    if math.isfinite(cov_frac) and cov_frac < 0.25:
        warnings.append(warning('low_coverage', percent=100 * cov_frac))
    n_rejected = prep.raw.shape[0] - n_acc
    if n_rejected > 0.1 * prep.raw.shape[0]:
        warnings.append(warning('many_rejected', rejected=n_rejected,
                                total=prep.raw.shape[0]))
    mounting = name_mounting(matrix, cal_acc, ref_acc, np.ones(n_acc), convention)
    if mounting is not None and mounting['proper']:
        mounting['rotation_std_deg'] = rotation_std_deg(matrix, cov[:9, :9])
    if mounting is not None and mounting['confidence_ratio'] < 2.0:
        warnings.append(warning('mounting_ambiguous', name=mounting['name'],
                                other=mounting['second_name'],
                                ratio=mounting['confidence_ratio']))
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    crlb = np.sqrt(np.clip(np.diag(bound), 0.0, None))
    terms = []
    for j, (ch, reg) in enumerate(zip(prep.channels, prep.regressors)):
        base = names.index(f'c_{ch.name}_x')
        u = fit.x[accepted, 4 + j]
        tau_std = (float(std[names.index(f'tau_{ch.name}')]) if fit.estimated[j]
                   else math.nan)
        terms.append(InterferenceTerm(
            name=ch.name, source=reg.source, unit=reg.unit, coefficient=coeff[j].copy(),
            coefficient_std=std[base:base + 3].copy(), delay_s=float(fit.delays[j]),
            delay_std_s=tau_std, reference_value=float(np.mean(u)),
            value_std=float(np.std(u))))
    status = STATUS_CONVERGED if fit.converged else STATUS_MAX_ITERATIONS
    message = ('converged' if fit.converged
               else 'the weights and delays did not settle within the iterations')
    units = {reg.name: reg.unit for reg in prep.regressors}
    return CalibrationResult(
        success=bool(fit.converged), status=status, message=message, model='linear12',
        method='attitude', parameter_names=names, parameters=params,
        parameter_units=_parameter_units(names, units, data.units == 'counts'),
        covariance=cov, std=std, crlb_std=crlb, matrix=matrix, offset=offset,
        residual_rms=residual_rms, sigma_eq2=sig2, noise_floor=floor,
        n_samples=prep.raw.shape[0], n_rejected=n_rejected, iterations=fit.iterations,
        converged=bool(fit.converged), condition_number=float(condition),
        unobservable=unobservable, coverage=cov_frac, warnings=[w.text for w in warnings],
        warning_codes=[w.code for w in warnings], frame_id=data.frame_id, units=data.units,
        data_hash=data.digest(), noise_std=float(fit.noise.raw),
        field=float(np.median(np.linalg.norm(prep.ref, axis=1))), n_dropped=prep.n_dropped,
        time_span=(float(prep.time[0]), float(prep.time[-1])),
        reference_frame_id=data.reference_frame_id, interference=terms, mounting=mounting,
        operation=figures)


def finite_reference(value, name: str) -> float:
    """Return a reference temperature [degC] or time [s] as a finite float, or raise."""
    try:
        out = float(value)
    except (TypeError, ValueError) as err:
        raise InputDataError(f'{name} must be a number, got {value!r}') from err
    if not math.isfinite(out):
        raise InputDataError(f'{name} must be finite, got {value!r}')
    return out


def orsted_result(data, prep: Prepared, prob: Problem, fit: Fit, model: str, warnings,
                  unobservable: list[str], condition: float, blocks: int, convention: str,
                  trefs: tuple[float, float, float], rcond: float) -> CalibrationResult:
    """Fit the Ørsted model from the linear12 fit ``fit``; return its result."""
    from .orsted import deviations, drop_warning, fit_thermal, GROUPS, LABEL, undetermined_groups
    from .orsted_result import assemble_orsted

    dev = deviations(prep, prob, *trefs)
    groups: list[str] = []
    absent: dict[str, list[str]] = {}
    for group, variable in GROUPS.items():
        if model != 'orsted':
            continue
        if dev[variable] is None:
            absent.setdefault(variable, []).extend(f'{group}_{i}' for i in (1, 2, 3))
        else:
            groups.append(group)
    for variable, names in absent.items():
        warnings.append(warning('variable_absent', variable=LABEL[variable],
                                names=', '.join(names)))
    while groups:
        found = undetermined_groups(prob, fit, dev, groups, rcond)
        if found is None:
            break
        group, reason = found
        groups.remove(group)
        warnings.append(drop_warning(group, reason))
        unobservable.extend(obs.describe_parameter(f'{group}_{i}') for i in (1, 2, 3))
    try:
        thermal = fit_thermal(prob, fit, dev, groups)
    except np.linalg.LinAlgError:
        return _failed(data, prep, 'the normal equations of the Ørsted terms are singular',
                       unobservable, warnings)
    return assemble_orsted(data, prep, prob, fit, thermal, warnings, unobservable, condition,
                           blocks, convention, dev, trefs)
