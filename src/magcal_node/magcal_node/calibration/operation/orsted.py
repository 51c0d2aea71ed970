"""The Ørsted model in operation: the seed's temperature and time terms against an attitude.

Per raw axis i (the seed's eq. 7, with the mounting R between the sensor's orthogonal frame
and the body)::

    raw_i = S_i(T) (P R^T B)_i + b_i(T) + sum_k c_k,i u_k(t - tau_k)
    S_i = S0_i + SA_i dT_A + SS_i dT_S + St_i dt,      b_i = b0_i + bA_i dT_A + bt_i dt

Written as ``A(T)_i = (1 + s_i) A0_i`` with ``A0 = S0 P R^T`` and
``s_i = (SA_i dT_A + SS_i dT_S + St_i dt) / S0_i`` the model is bilinear; it is fitted by
Gauss-Newton from the linear12 fit in operation (its robust weights held, its delays
refined with the rest), with that fit's weights ``C_i^-1`` (:mod:`.operation.solver`).
Then ``S0_i = |A0_i|`` and ``A0 / S0 = P R^T`` by an LQ decomposition (P lower triangular
with unit rows and a positive diagonal: the Ørsted gauge of :mod:`.models`), so the
parameters are the Ørsted model's own, in the sensor's orthogonal frame, and R is the
mounting. A temperature or time term the data do not determine (normalized information,
:mod:`.observability`) is dropped with all three of its axes, and named.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from ..metrology import observability as obs
from ..models.orsted import ORSTED_NAMES, ORSTED_STATIC
from ..warning_codes import FitWarning, warning
from .estimate import Fit, Problem
from .solver import (_apply, BLOCK, inverse_covariances, Noise, PAIR_INDEX,
                     residual_covariance_trace, solve_scaled)

#: Term group -> the variable it multiplies; offset groups first, then the scale groups.
GROUPS = {'bA': 'temperature_electronics', 'bt': 'time', 'SA': 'temperature_electronics',
          'SS': 'temperature_sensor', 'St': 'time'}
OFFSET_GROUPS = ('bA', 'bt')
LABEL = {'temperature_sensor': 'sensor temperature',
         'temperature_electronics': 'electronics temperature', 'time': 'time'}
#: Gauss-Newton iterations at most.
MAX_ITERATIONS = 30


@dataclasses.dataclass
class Thermal:
    """The state of the Ørsted fit: per axis ``phi[a] = [A0_a, b0_a, groups..., c_a]``."""

    phi: NDArray[np.float64]
    delays: NDArray[np.float64]
    groups: list[str]
    noise: Noise
    hessian: NDArray[np.float64]
    chi2: float
    iterations: int
    converged: bool


def _columns(prob: Problem, dev: dict, groups, phi_a, lo, hi, delays):
    """Return the axis's design (B, P1), its prediction (B,), the channels' values (B, K)."""
    ref = prob.ref[lo:hi]
    a0 = phi_a[:3]
    proj = ref @ a0
    s = np.zeros(hi - lo)
    for j, g in enumerate(groups):
        if g not in OFFSET_GROUPS:
            s += phi_a[4 + j] * dev[GROUPS[g]][lo:hi]
    k = len(prob.channels)
    u = np.empty((hi - lo, k))
    for m, ch in enumerate(prob.channels):
        u[:, m] = ch.at(prob.time[lo:hi], delays[m])
    cols = [(1.0 + s)[:, None] * ref, np.ones((hi - lo, 1))]
    pred = (1.0 + s) * proj + phi_a[3]
    for j, g in enumerate(groups):
        d = dev[GROUPS[g]][lo:hi]
        if g in OFFSET_GROUPS:
            cols.append(d[:, None])
            pred += phi_a[4 + j] * d
        else:
            cols.append((d * proj)[:, None])
    cols.append(u)
    c = phi_a[4 + len(groups):]
    pred += u @ c
    return np.concatenate(cols, axis=1), pred, u


def normal(prob: Problem, fit: Fit, dev: dict, groups, phi, delays, estimated, winv,
           edges) -> tuple[NDArray[np.float64], ...]:
    """Return per block (H (nb, D, D), g (nb, D), r'Wr (nb,), w|r|^2 (nb,)) at (phi, delays).

    D = 3 P1 + the estimated delays; ``H = J^T W J``, ``g = J^T W r`` with the robust
    weights ``w`` of ``fit``.
    """
    p1 = phi.shape[1]
    idx = np.flatnonzero(estimated)
    dim = 3 * p1 + idx.size
    nb = len(edges) - 1
    hess = np.zeros((nb, dim, dim))
    grad = np.zeros((nb, dim))
    rwr = np.zeros(nb)
    rr = np.zeros(nb)
    coeff = phi[:, 4 + len(groups):].T                   # (K, 3)
    for j in range(nb):
        for lo in range(edges[j], edges[j + 1], BLOCK):
            hi = min(lo + BLOCK, edges[j + 1])
            w6 = winv[lo:hi] * fit.weight[lo:hi, None]
            xs, preds = [], []
            for a in range(3):
                x, pred, _ = _columns(prob, dev, groups, phi[a], lo, hi, delays)
                xs.append(x)
                preds.append(pred)
            resid = prob.raw[lo:hi] - np.stack(preds, axis=1)
            wr = _apply(w6, resid)
            jt = []
            for m in idx:
                du = prob.channels[m].rate_at(prob.time[lo:hi], delays[m])
                jt.append(-du[:, None] * coeff[m][None, :])
            wjt = [_apply(w6, v) for v in jt]
            for a in range(3):
                for b in range(a, 3):
                    block = (xs[a] * w6[:, PAIR_INDEX[a, b]:PAIR_INDEX[a, b] + 1]).T @ xs[b]
                    hess[j, a * p1:(a + 1) * p1, b * p1:(b + 1) * p1] += block
                    if b != a:
                        hess[j, b * p1:(b + 1) * p1, a * p1:(a + 1) * p1] += block.T
                grad[j, a * p1:(a + 1) * p1] += xs[a].T @ wr[:, a]
                for t, v in enumerate(wjt):
                    col = xs[a].T @ v[:, a]
                    hess[j, a * p1:(a + 1) * p1, 3 * p1 + t] += col
                    hess[j, 3 * p1 + t, a * p1:(a + 1) * p1] += col
            for t, v in enumerate(wjt):
                grad[j, 3 * p1 + t] += float(np.einsum('ij,ij->', v, resid))
                for q, other in enumerate(jt):
                    hess[j, 3 * p1 + t, 3 * p1 + q] += float(np.einsum('ij,ij->', other, v))
            rwr[j] += float(np.einsum('ij,ij->', resid, wr))
            rr[j] += float(fit.weight[lo:hi] @ np.einsum('ij,ij->i', resid, resid))
    return hess, grad, rwr, rr


def deviations(prep, prob: Problem, tref_sensor: float, tref_electronics: float,
               tref_time: float) -> dict:
    """Return each variable's deviation from its reference (None when absent)."""
    return {'temperature_sensor': None if prep.temperature_sensor is None
            else prep.temperature_sensor - tref_sensor,
            'temperature_electronics': None if prep.temperature_electronics is None
            else prep.temperature_electronics - tref_electronics,
            'time': prob.time - tref_time}


def undetermined_groups(prob: Problem, fit: Fit, dev: dict, groups: list[str], rcond: float
                        ) -> Optional[tuple[str, str]]:
    """Return (group, reason) of the term the data determine least, if below ``rcond``.

    The normalized information of each raw axis's design (:mod:`.observability`): the
    offset terms scaled by the field per ``TEMPERATURE_SCALE`` degC (per the time span for
    drifts), the scale terms by 1 per that, the channels by their rms.
    """
    f_raw = float(np.median(np.linalg.norm(prob.ref @ fit.forward.T, axis=1)))
    f_body = float(np.median(np.linalg.norm(prob.ref, axis=1)))
    span = max(float(np.ptp(prob.time)), 1e-300)
    keep = fit.weight > 0
    worst: Optional[tuple[float, str]] = None
    for a in range(3):
        proj = (prob.ref[keep] @ fit.forward[a]) / f_raw
        cols = [prob.ref[keep] / f_body, np.ones((int(np.count_nonzero(keep)), 1))]
        for g in groups:
            var = GROUPS[g]
            scale = span if var == 'time' else obs.TEMPERATURE_SCALE
            d = dev[var][keep] / scale
            cols.append((d if g in OFFSET_GROUPS else d * proj)[:, None])
        for m in range(len(prob.channels)):
            u = fit.x[keep, 4 + m]
            rms = math.sqrt(float(np.mean(u * u)))
            cols.append((u / rms if rms > 0 else u)[:, None])
        x = np.concatenate(cols, axis=1)
        gram = x.T @ x / x.shape[0]
        for j, g in enumerate(groups):
            c = 4 + j
            others = [i for i in range(x.shape[1]) if i != c]
            info = float(gram[c, c] - gram[others, c] @ np.linalg.pinv(
                gram[np.ix_(others, others)], rcond=1e-12) @ gram[others, c])
            if worst is None or info < worst[0]:
                worst = (info, g)
    if worst is None or worst[0] >= rcond:
        return None
    g = worst[1]
    column = dev[GROUPS[g]]
    std = float(np.std(column))
    label = LABEL[GROUPS[g]]
    if std == 0.0:
        reason = f'{label} does not vary'
    elif GROUPS[g] != 'time' and std < 0.5:
        reason = f'{label} does not vary enough (std {std:.3g} degC)'
    else:
        reason = f'{label} varies, but not separably from the other terms'
    return g, reason


def fit_thermal(prob: Problem, fit: Fit, dev: dict, groups: list[str]) -> Thermal:
    """Gauss-Newton of the bilinear model from the linear12 fit ``fit``.

    The raw noise level, when not given, is re-estimated from each pass's residual less the
    reference's share (as :mod:`.operation.estimate` does).
    """
    k = len(prob.channels)
    p1 = 4 + len(groups) + k
    phi = np.zeros((3, p1))
    phi[:, :4] = fit.theta[:, :4]
    phi[:, 4 + len(groups):] = fit.theta[:, 4:]
    delays = fit.delays.copy()
    estimated = fit.estimated
    idx = np.flatnonzero(estimated)
    edges = [0, prob.raw.shape[0]]
    dof = max(3.0 * float(np.sum(fit.weight > 0)) - (3 * p1 + idx.size), 1.0)
    converged = False
    noise = fit.noise
    it = 0
    for it in range(1, MAX_ITERATIONS + 1):
        winv = inverse_covariances(phi[:, :3], prob.ref, noise)
        h, g, rwr, rr = normal(prob, fit, dev, groups, phi, delays, estimated, winv, edges)
        step, inv = solve_scaled(h[0], g[0])
        sigma = np.sqrt(np.clip(np.diag(inv), 0.0, None) * max(float(rwr[0]), 1e-300) / dof)
        phi = phi + step[:3 * p1].reshape(3, p1)
        if idx.size:
            delays[idx] = np.clip(delays[idx] + np.clip(step[3 * p1:], -prob.delay_step,
                                                        prob.delay_step),
                                  -prob.max_delay, prob.max_delay)
        noise = _noise(prob, fit, phi[:, :3], noise, float(rr[0]), dof)
        if np.all(np.abs(step) <= 1e-3 * sigma):
            converged = True
            break
    winv = inverse_covariances(phi[:, :3], prob.ref, noise)
    h, g, rwr, _ = normal(prob, fit, dev, groups, phi, delays, estimated, winv, edges)
    return Thermal(phi, delays, list(groups), noise, h[0], float(rwr[0]), it, converged)


def _noise(prob: Problem, fit: Fit, forward, noise: Noise, total: float, dof: float) -> Noise:
    """Return the noise model with the raw level from ``total = sum w |r|^2`` (not given)."""
    if prob.noise_std is not None:
        return noise
    share = float(fit.weight @ residual_covariance_trace(
        forward, prob.ref, Noise(1.0, prob.attitude_std, prob.model_std)))
    level = max((total - share) / dof, 1e-4 * total / dof, 1e-300)
    return Noise(math.sqrt(level), noise.attitude, noise.model)


def lq(matrix: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (L lower triangular with a positive diagonal, Q orthogonal), ``matrix = L Q``."""
    q, r = linalg.qr(matrix.T)
    signs = np.sign(np.diag(r))
    signs[signs == 0] = 1.0
    return (r.T * signs[None, :]), (q * signs[None, :]).T


def orsted_values(phi: NDArray[np.float64], groups: list[str], names: list[str]
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (the Ørsted parameters named ``names``, the mounting R) of the per-axis phi."""
    forward = phi[:, :3]
    sens = np.linalg.norm(forward, axis=1)
    lower, q = lq(forward / sens[:, None])
    rotation = q.T
    values = {f'b0_{i + 1}': phi[i, 3] for i in range(3)}
    values.update({f'S0_{i + 1}': sens[i] for i in range(3)})
    values.update({'u_1': math.asin(max(-1.0, min(1.0, -lower[1, 0]))),
                   'u_2': math.asin(max(-1.0, min(1.0, lower[2, 0]))),
                   'u_3': math.asin(max(-1.0, min(1.0, lower[2, 1])))})
    for j, g in enumerate(groups):
        for i in range(3):
            coef = phi[i, 4 + j]
            values[f'{g}_{i + 1}'] = coef if g in OFFSET_GROUPS else coef * sens[i]
    return np.array([values[n] for n in names]), rotation


def active_names(groups: list[str]) -> list[str]:
    """Return the Ørsted names of the static model and the active term groups, in order."""
    return [n for n in ORSTED_NAMES if n in ORSTED_STATIC or n.split('_')[0] in groups]


def drop_warning(group: str, reason: str) -> FitWarning:
    """Return the ``term_dropped`` warning of a dropped group (its three axes)."""
    term = ', '.join(obs.describe_parameter(f'{group}_{i}') for i in (1, 2, 3))
    return warning('term_dropped', term=term, reason=reason)


def heldout(prob: Problem, fit: Fit, dev: dict, thermal: Thermal, matrix: NDArray[np.float64],
            edges: list[int], interference: bool) -> float:
    """Return the held-out calibrated residual rms [T] of the Ørsted fit over ``edges``.

    Each block's fit on the others is one Gauss-Newton step from the whole fit, from the
    blocks' normal equations at it (exact for the terms that enter linearly). Without
    ``interference`` the couplings are set to 0 (their delays held) and the rest refitted
    the same way. ``matrix`` takes a raw residual to the body frame [T per raw unit].
    """
    nb = len(edges) - 1
    if nb < 2:
        return math.nan
    groups, phi, delays = thermal.groups, thermal.phi, thermal.delays
    p1 = phi.shape[1]
    k = len(prob.channels)
    first_c = 4 + len(groups)
    idx = np.flatnonzero(fit.estimated)
    winv = inverse_covariances(phi[:, :3], prob.ref, thermal.noise)
    hess, grad, _, _ = normal(prob, fit, dev, groups, phi, delays, fit.estimated, winv, edges)
    dim = hess.shape[1]
    coupling = [a * p1 + first_c + m for a in range(3) for m in range(k)]
    dropped = coupling + [3 * p1 + t for t in range(idx.size)] if not interference else []
    keep = [i for i in range(dim) if i not in dropped]
    c_hat = np.zeros(dim)
    c_hat[coupling] = phi[:, first_c:].ravel()
    total, count = 0.0, 0.0
    for j in range(nb):
        h = hess.sum(axis=0) - hess[j]
        g = grad.sum(axis=0) - grad[j]
        if not interference:
            g = g + h @ c_hat                  # the residual with the couplings removed
        delta = np.zeros(dim)
        delta[keep], _ = solve_scaled(h[np.ix_(keep, keep)], g[keep], inverse=False)
        if not interference:
            delta[coupling] = -c_hat[coupling]
        for lo in range(edges[j], edges[j + 1], BLOCK):
            hi = min(lo + BLOCK, edges[j + 1])
            accepted = fit.weight[lo:hi] > 0
            resid = np.empty((hi - lo, 3))
            change = np.zeros((hi - lo, 3))
            for a in range(3):
                x, pred, _ = _columns(prob, dev, groups, phi[a], lo, hi, delays)
                resid[:, a] = prob.raw[lo:hi, a] - pred
                change[:, a] = x @ delta[a * p1:(a + 1) * p1]
            coeff = phi[:, first_c:].T
            for t, m in enumerate(idx):
                du = prob.channels[m].rate_at(prob.time[lo:hi], delays[m])
                change -= du[:, None] * coeff[m][None, :] * delta[3 * p1 + t]
            cal = ((resid - change) @ matrix.T)[accepted]
            total += float(np.sum(cal * cal))
            count += 3.0 * float(np.count_nonzero(accepted))
    return math.sqrt(total / count) if count else math.nan
