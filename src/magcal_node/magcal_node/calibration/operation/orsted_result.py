"""The CalibrationResult of an Ørsted fit in operation (:mod:`.operation.orsted`).

The parameters are the Ørsted model's (the static nine and the temperature and time terms
kept), then each channel's coupling and delay; ``matrix`` and ``offset`` the model at the
reference temperatures and time, in the sensor's orthogonal frame (the Ørsted gauge), as
every Ørsted result; ``reference_frame_id`` is then the sensor's frame, and ``mounting``
carries the rotation R from it to the body (with ``rotation_std_deg``, its 1-sigma about
each body axis). Their covariance follows from the per-axis parameters' by the Jacobian of
the conversion (central differences at a hundredth of each 1-sigma). The held-out residuals
are the Ørsted model's, each block's fit one Gauss-Newton step from the whole fit
(:func:`.orsted.heldout`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from ..estimators.thin_shell import sigma_eq2
from ..models.catalog import parameter_units
from ..models.interference import InterferenceTerm
from ..models.orsted import orsted_calibrate, orsted_full, orsted_matrix, OrstedInputs
from ..numerics.robust import coverage
from ..numerics.solver import STATUS_CONVERGED, STATUS_MAX_ITERATIONS
from ..result import CalibrationResult
from ..warning_codes import warning
from .estimate import (CORRELATION_BLOCKS, CORRELATION_MIN_READINGS, CORRELATION_RATIO, Fit,
                       Problem, sandwich_scales)
from .mounting import name_mounting
from .orsted import active_names, heldout, normal, orsted_values, Thermal
from .report import operation_figures
from .solver import inverse_covariances, scaled_inverse


def _conversion(thermal: Thermal, names: list[str], rotation0, k: int, idx):
    """Return z -> (Ørsted values, couplings, delays, mounting rotation vector)."""
    p1 = thermal.phi.shape[1]
    first_c = 4 + len(thermal.groups)

    def convert(z):
        phi = z[:3 * p1].reshape(3, p1)
        values, rotation = orsted_values(phi, thermal.groups, names)
        coupling = phi[:, first_c:].T.ravel()
        turn = Rotation.from_matrix(rotation0.T @ rotation).as_rotvec()
        return np.concatenate([values, coupling, z[3 * p1:], turn])
    return convert


def assemble_orsted(data, prep, prob: Problem, fit: Fit, thermal: Thermal, warnings,
                    unobservable, condition: float, blocks: int, convention: str,
                    dev: dict, trefs: tuple[float, float, float]) -> CalibrationResult:
    """Return the result of the Ørsted fit ``thermal`` (see the module docstring)."""
    k = len(prob.channels)
    idx = np.flatnonzero(fit.estimated)
    names_o = active_names(thermal.groups)
    values, rotation = orsted_values(thermal.phi, thermal.groups, names_o)
    convert = _conversion(thermal, names_o, rotation, k, idx)
    z = np.concatenate([thermal.phi.ravel(), thermal.delays[idx]])
    inv = scaled_inverse(thermal.hessian)
    step = 1e-2 * np.sqrt(np.clip(np.diag(inv), 1e-300, None))
    jac = np.empty((convert(z).size, z.size))
    for i in range(z.size):
        hi, lo = z.copy(), z.copy()
        hi[i] += step[i]
        lo[i] -= step[i]
        jac[:, i] = (convert(hi) - convert(lo)) / (2.0 * step[i])
    n_acc = int(np.count_nonzero(fit.weight > 0))
    dof = max(3.0 * n_acc - z.size, 1.0)
    s2 = thermal.chi2 / dof
    # order: Ørsted names, then per channel c_x, c_y, c_z and its delay; then the turn
    n_o = len(names_o)
    order = list(range(n_o))
    names = list(names_o)
    for j, ch in enumerate(prob.channels):
        names += [f'c_{ch.name}_{axis}' for axis in 'xyz']
        order += [n_o + 3 * j + a for a in range(3)]
        if fit.estimated[j]:
            names.append(f'tau_{ch.name}')
            order.append(n_o + 3 * k + int(np.flatnonzero(idx == j)[0]))
    turn = list(range(n_o + 3 * k + idx.size, n_o + 3 * k + idx.size + 3))
    full_bound = jac @ inv @ jac.T
    full_cov = s2 * full_bound
    ratio = math.nan
    n = prob.raw.shape[0]
    if n >= CORRELATION_BLOCKS * CORRELATION_MIN_READINGS:
        edges = [int(round(j * n / CORRELATION_BLOCKS)) for j in range(CORRELATION_BLOCKS + 1)]
        winv = inverse_covariances(thermal.phi[:, :3], prob.ref, thermal.noise)
        _, scores, _, _ = normal(prob, fit, dev, thermal.groups, thermal.phi, thermal.delays,
                                 fit.estimated, winv, edges)
        ratio, factors = sandwich_scales(thermal.hessian, scores, s2)
        if ratio > CORRELATION_RATIO:
            full_cov = jac @ ((s2 * inv) * np.outer(factors, factors)) @ jac.T
            warnings.append(warning('correlated_residual', ratio=ratio))
    cov = full_cov[np.ix_(order, order)]
    bound = full_bound[np.ix_(order, order)]
    params = convert(z)[order]
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    crlb = np.sqrt(np.clip(np.diag(bound), 0.0, None))
    m24 = orsted_full(values, names_o)
    matrix, offset = orsted_matrix(m24)
    tref_sensor, tref_electronics, tref_time = trefs
    inputs = OrstedInputs(dev['temperature_electronics'], dev['temperature_sensor'],
                          dev['time'])
    coeff = thermal.phi[:, 4 + len(thermal.groups):].T
    stray = np.zeros_like(prob.raw)
    for j, ch in enumerate(prob.channels):
        stray += ch.at(prob.time, thermal.delays[j])[:, None] * coeff[j][None, :]
    sensor = orsted_calibrate(m24, prob.raw - stray, inputs)
    body = sensor @ rotation.T
    accepted = fit.weight > 0
    ref_acc, body_acc = prob.ref[accepted], body[accepted]
    residual_rms = float(np.sqrt(np.mean((body_acc - ref_acc) ** 2)))
    figures = operation_figures(prob, fit, rotation @ matrix, body, prep.attitude,
                                prep.field_world, blocks)
    if len(prob.edges) > 2:
        # the Ørsted model's own held-out residual, from its blocks' normal equations
        body_matrix = rotation @ matrix
        figures['heldout_rms_T'] = heldout(prob, fit, dev, thermal, body_matrix, prob.edges,
                                           True)
        figures['heldout_rms_without_interference_T'] = (
            heldout(prob, fit, dev, thermal, body_matrix, prob.edges, False) if k
            else figures['heldout_rms_T'])
    figures['correlation_ratio'] = ratio
    figures['attitude_bias_std_rad'] = 0.0
    gain2 = float(np.trace(matrix @ matrix.T)) / 3.0
    figures['noise_share_T'] = thermal.noise.raw * math.sqrt(gain2)
    floor_t = math.sqrt(thermal.noise.raw ** 2 * gain2 + figures['attitude_share_T'] ** 2
                        + figures['field_model_share_T'] ** 2)
    floor = floor_t * math.sqrt(max(1.0 - len(names) / (3.0 * n_acc), 0.0))
    mounting = name_mounting(rotation @ matrix, body_acc, ref_acc, np.ones(n_acc), convention,
                             rotation=rotation)
    if mounting is not None:
        # the turn is R0^T R about the sensor's axes; about the body's: R0 cov R0^T
        turn_cov = rotation @ full_cov[np.ix_(turn, turn)] @ rotation.T
        mounting['rotation_std_deg'] = [
            float(math.degrees(math.sqrt(max(v, 0.0)))) for v in np.diag(turn_cov)]
        if mounting['confidence_ratio'] < 2.0:
            warnings.append(warning('mounting_ambiguous', name=mounting['name'],
                                    other=mounting['second_name'],
                                    ratio=mounting['confidence_ratio']))
    terms = []
    for j, (ch, reg) in enumerate(zip(prob.channels, prep.regressors)):
        base = names.index(f'c_{ch.name}_x')
        u = ch.at(prob.time[accepted], thermal.delays[j])
        terms.append(InterferenceTerm(
            name=ch.name, source=reg.source, unit=reg.unit, coefficient=coeff[j].copy(),
            coefficient_std=std[base:base + 3].copy(), delay_s=float(thermal.delays[j]),
            delay_std_s=(float(std[names.index(f'tau_{ch.name}')]) if fit.estimated[j]
                         else math.nan),
            reference_value=float(np.mean(u)), value_std=float(np.std(u))))
    counts = data.units == 'counts'
    raw_unit = 'count' if counts else 'T'
    units = parameter_units(names_o, counts)
    for name in names[n_o:]:
        if name.startswith('tau_'):
            units.append('s')
        else:
            unit = {r.name: r.unit for r in prep.regressors}[name[2:-2]]
            units.append(raw_unit if unit == '1' else f'{raw_unit}/{unit}')
    cov_frac = coverage(prob.ref)
    n_rejected = prob.raw.shape[0] - n_acc
    status = STATUS_CONVERGED if thermal.converged else STATUS_MAX_ITERATIONS
    message = ('converged' if thermal.converged
               else 'the Ørsted terms did not settle within the iterations')
    return CalibrationResult(
        success=bool(thermal.converged), status=status, message=message,
        model='orsted' if thermal.groups else 'orsted9', method='attitude',
        parameter_names=names, parameters=params, parameter_units=units, covariance=cov,
        std=std, crlb_std=crlb, matrix=matrix, offset=offset, residual_rms=residual_rms,
        sigma_eq2=sigma_eq2(body_acc, np.linalg.norm(ref_acc, axis=1)), noise_floor=floor,
        n_samples=prob.raw.shape[0], n_rejected=n_rejected,
        iterations=fit.iterations + thermal.iterations, converged=bool(thermal.converged),
        condition_number=float(condition), unobservable=unobservable, coverage=cov_frac,
        warnings=[w.text for w in warnings], warning_codes=[w.code for w in warnings],
        reference_temperature_sensor=tref_sensor,
        reference_temperature_electronics=tref_electronics, reference_time=tref_time,
        frame_id=data.frame_id, units=data.units, data_hash=data.digest(),
        noise_std=float(thermal.noise.raw),
        field=float(np.median(np.linalg.norm(prob.ref, axis=1))), n_dropped=prep.n_dropped,
        time_span=(float(prob.time[0]), float(prob.time[-1])),
        temperature_sensor_span=_span(prep.temperature_sensor),
        temperature_electronics_span=_span(prep.temperature_electronics),
        reference_frame_id=data.frame_id, interference=terms, mounting=mounting,
        operation=figures)


def _span(column):
    return None if column is None else (float(np.min(column)), float(np.max(column)))
