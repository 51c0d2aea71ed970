"""The Ørsted estimator: seed eq. 9-11's linearized robust least squares on the eq. 7 model.

On ``|B_CSC| - F`` (a modulus reference), or with reference vectors and method ``vector`` on
the forward residual ``S P ref + b - E`` (see :mod:`.numerics.solver` for the sign of the prior
term). Temperature and time terms the data cannot determine (normalized Fisher information,
:mod:`.observability`) are dropped one at a time and named.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import linalg

from ..inputs.context import FitContext
from ..inputs.data import CalibrationData
from ..metrology import observability as obs
from ..metrology.crlb import crlb_from_info
from ..models.catalog import MODELS
from ..models.orsted import (orsted_calibrate, orsted_from_forward, orsted_from_matrix,
                             orsted_full, orsted_matrix, ORSTED_NAMES, orsted_scalar_residual,
                             ORSTED_STATIC, ORSTED_VARIABLE, orsted_vector_residual, OrstedInputs)
from ..numerics.robust import balance_weights
from ..numerics.solver import robust_gauss_newton
from ..warning_codes import FitWarning, warning
from .estimate import Estimate, failed, STATUS_UNDETERMINED
from .scalar import ellipsoid_start, robust_ellipsoid_start
from .vector import wls_axes

VARIABLE_LABEL = {'temperature_sensor': 'sensor temperature',
                  'temperature_electronics': 'electronics temperature', 'time': 'time'}


def _orsted_scales(names, m24, field_raw, span_time):
    """Return the typical size of each named parameter: field [raw], S0, 1 rad, per degC or s."""
    groups = m24.reshape(8, 3)
    out = []
    for name in names:
        group, _, index = name.partition('_')
        i = int(index) - 1
        s_b, s_s = field_raw, abs(groups[1][i])
        out.append({'b0': s_b, 'S0': s_s, 'u': 1.0, 'bA': s_b / obs.TEMPERATURE_SCALE,
                    'bt': s_b / span_time, 'SA': s_s / obs.TEMPERATURE_SCALE,
                    'SS': s_s / obs.TEMPERATURE_SCALE, 'St': s_s / span_time}[group])
    return np.array(out)


def fit_orsted(ctx: FitContext, vector: bool) -> Estimate:
    """Fit the Ørsted model ``ctx.model`` to reference vectors (``vector``) or the modulus."""
    d = ctx.data
    raw, rel = d.raw, ctx.rel
    inputs = OrstedInputs.from_columns(d.temperature_electronics, d.temperature_sensor, d.time,
                                       ctx.tref_electronics, ctx.tref_sensor, ctx.tref_time)
    active = list(ORSTED_STATIC)
    absent: dict[str, list[str]] = {}
    for name in MODELS[ctx.model][9:]:
        variable = ORSTED_VARIABLE[name.split('_')[0]]
        if getattr(d, variable) is None:
            absent.setdefault(variable, []).append(name)
        else:
            active.append(name)
    warnings: list[FitWarning] = []
    for variable, names_absent in absent.items():
        warnings.append(warning('variable_absent', variable=VARIABLE_LABEL[variable],
                                names=', '.join(names_absent)))
    # start: the static model from a linear fit
    if vector:
        design = np.concatenate([d.reference_vector, np.ones((d.n_samples, 1))], axis=1)
        try:
            theta, _ = wls_axes(design, raw, np.ones((d.n_samples, 3)) / rel[:, None] ** 2)
        except (np.linalg.LinAlgError, ValueError):
            theta = None
        static = None if theta is None else orsted_from_forward(theta[:3].T, theta[3])
        field_raw = float(np.median(np.linalg.norm(d.reference_vector @ theta[:3], axis=1))
                          ) if theta is not None else 1.0
    else:
        start = ellipsoid_start(raw, ctx.field, 1.0 / rel ** 2)
        if ctx.robust:
            start, _ = robust_ellipsoid_start(raw, ctx.field, 1.0 / rel ** 2, start)
        static = None
        if start is not None:
            try:
                static = orsted_from_matrix(*start)
            except (linalg.LinAlgError, ValueError):
                static = None
        field_raw = (ctx.field_value / float(np.sqrt(np.sum(start[0] ** 2) / 3.0))
                     if start is not None else 1.0)
    if static is None or not np.all(np.isfinite(static)):
        directions = d.reference_vector if vector else raw - raw.mean(axis=0)
        geometry = obs.describe_geometry(directions)
        message = ('cannot find a starting static model: the readings do not lie on an '
                   'ellipsoid' + (f' ({geometry})' if geometry else ''))
        return failed(ctx, active, STATUS_UNDETERMINED, message, [], warnings=warnings)
    m24 = np.concatenate([static, np.zeros(15)])
    span_time = float(np.ptp(d.time)) if d.time is not None else 1.0
    span_time = span_time if span_time > 0.0 else 1.0
    base = np.ones(d.n_samples)
    if ctx.robust and not vector:
        base = balance_weights(orsted_calibrate(m24, raw, inputs))

    def residual(names):
        if vector:
            def fun(m, jac):
                r, j = orsted_vector_residual(m, names, raw, d.reference_vector, inputs, jac)
                return (r.ravel(), None if j is None else j.reshape(-1, len(names)),
                        np.ones(r.size))
        else:
            def fun(m, jac):
                return orsted_scalar_residual(m, names, raw, ctx.field, inputs, jac)
            return ctx.with_reference_noise(fun)
        return fun

    def fisher_of(names, m):
        r, jac, gain = residual(names)(m, True)
        scales = _orsted_scales(names, orsted_full(m, names), field_raw, span_time)
        weights = np.repeat(base / rel ** 2, 3) if vector else base / (rel * gain) ** 2
        reference = field_raw if vector else ctx.field_value
        info = obs.normalized_fisher(jac, weights / np.mean(weights), scales, reference)
        return info + ctx.prior_information(names), scales

    # drop the terms the data cannot determine, one at a time
    unobservable: list[str] = []
    m_active = orsted_full(m24, ORSTED_NAMES)[[ORSTED_NAMES.index(n) for n in active]]
    info, scales = fisher_of(active, m_active)
    keep = list(range(len(active)))
    condition = math.inf
    while True:
        sub = info[np.ix_(keep, keep)]
        values, vectors, null, condition = obs.eigen_analysis(sub, ctx.rcond)
        if not null.shape[1]:
            break
        vec = vectors[:, 0]
        loads = [(abs(vec[k]), k) for k in range(len(keep))
                 if active[keep[k]] not in ORSTED_STATIC and active[keep[k]] not in ctx.prior]
        if not loads or max(loads)[0] ** 2 < 0.05:
            sub_names = [active[k] for k in keep]
            undetermined = obs.name_null_space(
                null, obs.parameter_candidates(sub_names, scales[keep]))
            geometry_dirs = d.reference_vector if d.reference_vector is not None else None
            if geometry_dirs is None:
                matrix0, offset0 = orsted_matrix(m24)
                geometry_dirs = (raw - offset0) @ matrix0.T
            return failed(ctx, sub_names, STATUS_UNDETERMINED,
                          obs.undetermined_message(undetermined, geometry_dirs),
                          unobservable + undetermined, condition=condition,
                          warnings=warnings)
        _, k = max(loads)
        name = active[keep[k]]
        others = [active[keep[j]] for j in np.argsort(-np.abs(vec))
                  if j != k and abs(vec[j]) > 0.3][:2]
        unobservable.append(obs.describe_parameter(name))
        warnings.append(warning('term_dropped', term=obs.describe_parameter(name),
                                reason=_drop_reason(d, name, others)))
        keep.pop(k)
    names = [active[k] for k in keep]
    m0 = m_active[keep]
    prior_mean, prior_weight = ctx.prior_arrays(names)
    outcome = robust_gauss_newton(
        residual(names), m0, relative_std=np.repeat(rel, 3) if vector else rel,
        noise_std=ctx.absolute_noise,
        base_weights=np.repeat(base, 3) if vector else base, robust=ctx.robust,
        prior_mean=prior_mean, prior_weight=prior_weight,
        max_iterations=ctx.max_iterations, tolerance=ctx.tolerance,
        noise_floor=ctx.rounding_floor)
    m = outcome.m
    m_full = orsted_full(m, names)
    matrix, offset = orsted_matrix(m_full)
    weights = outcome.weights.reshape(-1, 3).min(axis=1) if vector else outcome.weights
    accepted = weights > 0.0
    noise = ctx.absolute_noise if ctx.absolute_noise is not None else outcome.sigma
    crlb = crlb_from_info(outcome.fisher_unit / noise ** 2, prior_weight)
    model = 'orsted9' if len(names) == 9 else 'orsted'
    calibrated = orsted_calibrate(m_full, raw, inputs)
    message = outcome.message
    return Estimate(success=outcome.converged, status=outcome.status, message=message,
                    model=model, names=names, params=m, cov=outcome.covariance, crlb=crlb,
                    matrix=matrix, offset=offset, accepted=accepted, calibrated=calibrated,
                    directions=d.reference_vector, vector=vector, sigma_raw=noise,
                    gain=None if vector else outcome.gain, iterations=outcome.iterations,
                    converged=outcome.converged, condition=condition,
                    unobservable=unobservable, warnings=warnings)


def _drop_reason(d: CalibrationData, name: str, others: list[str]) -> str:
    """Return why the data cannot determine the temperature or time term ``name``."""
    variable = ORSTED_VARIABLE[name.split('_')[0]]
    column = getattr(d, variable)
    label = VARIABLE_LABEL[variable]
    unit = 's' if variable == 'time' else 'degC'
    std = float(np.std(column))
    if std == 0.0:
        return f'{label} does not vary'
    if variable != 'time' and std < 0.5:
        return f'{label} does not vary enough (std {std:.3g} {unit})'
    if others:
        return f'{label} varies, but not separably from {", ".join(others)}'
    return f'{label} does not vary enough (std {std:.3g} {unit})'
