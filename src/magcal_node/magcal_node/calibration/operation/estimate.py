"""The fit in operation's iteration: weights, delays, robust weights, covariance and bound.

:func:`estimate` runs :mod:`.operation.solver`'s pieces in order:

1. a plain least-squares start (unit weights, no delays);
2. the raw noise level, given or estimated from the residual less the reference's share
   ``tr(A cov(B) A^T)``;
3. the delays by a grid search per channel (:func:`.solver.delay_scan`);
4. the weighted fit, its weights and delays re-solved until they settle (Gauss-Newton on
   the delays, variable projection);
5. robust: Huber weights on each sample's Mahalanobis distance ``sqrt(r^T C^-1 r)``, then the
   inliers refit plainly (0/1 weights), re-judged on the refit's own level (as
   :mod:`.robust` does per component);
6. the covariance ``s^2 F^-1`` (``s^2`` the weighted residual per degree of freedom, so a
   residual above the noise model inflates it) and the Cramér-Rao bound ``F^-1`` with the
   given noise (the estimated one without it), F the Fisher information of
   (A, b, c, tau) for the Gaussian model of :mod:`.operation.solver`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from ..numerics.robust import REJECT_ALPHA, REJECT_K
from .joint import band_product, joint, Joint
from .nuisance import Nuisance, NuisanceNormal, nuisance_scores
from .solver import (accumulate, block_scores, Channel, delay_normal, delay_scan, design,
                     inverse_covariances, mahalanobis2, Noise, Normal, normal_matrix,
                     residual_covariance_trace, residual_sum2, scaled_inverse, solve_linear,
                     solve_scaled)

#: Huber threshold on the Mahalanobis distance (3 degrees of freedom, 95 %).
HUBER_D = math.sqrt(float(stats.chi2.ppf(0.95, 3)))
#: Median of the chi distribution with 3 degrees of freedom (robust scale of a distance).
CHI3_MEDIAN = math.sqrt(float(stats.chi2.ppf(0.5, 3)))
#: Gauss-Newton iterations of the weights and delays at most.
MAX_ITERATIONS = 30
#: Times the inliers are re-judged at most.
REJUDGE_MAX = 3
#: Consecutive time blocks of the residual-correlation check, and the fewest readings in one.
CORRELATION_BLOCKS = 32
CORRELATION_MIN_READINGS = 50
#: Mean variance ratio (block sandwich over model covariance) above which the residuals
#: count as correlated in time and the sandwich covariance is reported.
CORRELATION_RATIO = 1.5


def distance_cut(n: int) -> float:
    """Return the rejection cut of a Mahalanobis distance among ``n`` (3 degrees of freedom).

    The chance that any of ``n`` clean samples falls beyond it is below ``REJECT_ALPHA``; at
    least :data:`~.robust.REJECT_K`.
    """
    return max(REJECT_K, math.sqrt(float(stats.chi2.isf(REJECT_ALPHA / max(n, 1), 3))))


@dataclasses.dataclass
class Problem:
    """The arrays of a fit: body-frame reference [T], raw, times, channels, block edges."""

    ref: NDArray[np.float64]
    raw: NDArray[np.float64]
    time: NDArray[np.float64]
    channels: list[Channel]
    edges: list[int]
    attitude_std: float
    model_std: float
    noise_std: Optional[float]
    max_delay: float
    delay_step: float
    #: The reference's correlated errors, estimated with the rest (:mod:`.nuisance`);
    #: ``ref`` is the reference at its current values.
    nuisance: Optional[Nuisance] = None
    #: A bias common to every attitude that the fit cannot tell from the mounting, 1-sigma
    #: per axis [rad]: a budget term of the matrix's covariance.
    bias_budget: Optional[NDArray[np.float64]] = None


@dataclasses.dataclass
class Fit:
    """One converged state of the iteration (internal order: ``theta[a, p]``, then delays)."""

    theta: NDArray[np.float64]
    delays: NDArray[np.float64]
    estimated: NDArray[np.bool_]
    noise: Noise
    weight: NDArray[np.float64]
    x: NDArray[np.float64]
    winv: NDArray[np.float64]
    normal: Normal
    chi2: float
    hess_inv: NDArray[np.float64]
    iterations: int
    converged: bool
    noise_floored: bool = False
    #: The normal equations of every parameter at this state, when the iteration has them.
    joint: Optional['Joint'] = None

    @property
    def forward(self) -> NDArray[np.float64]:
        """Return A (3, 3): raw = A B + ..."""
        return self.theta[:, :3]


def _noise_level(prob: Problem, x, theta, weight, p: int) -> tuple[float, bool]:
    """Return the raw noise std [raw units] and whether it had to be floored.

    Given: ``noise_std``. Estimated: the residual's mean square per component less the
    reference's share, at least 1 % of the residual (the reference's share alone would
    explain more: the attitude or field-model std is overstated).
    """
    if prob.noise_std is not None:
        return float(prob.noise_std), False
    total = residual_sum2(x, prob.raw, weight, theta)
    noise = Noise(1.0, prob.attitude_std, prob.model_std)
    share = float(weight @ residual_covariance_trace(theta[:, :3], prob.ref, noise))
    dof = max(3.0 * float(np.sum(weight > 0)) - 3 * x.shape[1], 1.0)
    level = (total - share) / dof
    floor = 1e-4 * total / dof
    if level < floor:
        return math.sqrt(max(floor, 1e-300)), True
    return math.sqrt(level), False


def _iterate(prob: Problem, delays, estimated, weight, theta, iterations: int = MAX_ITERATIONS
             ) -> Fit:
    """Re-solve the weights, noise level and delays from ``theta`` until they settle."""
    delays = np.array(delays, dtype=float)
    p = 4 + len(prob.channels)
    converged = False
    floored = False
    it = 0
    last = None
    stale = None
    level = math.nan
    memory: dict = {}
    for it in range(1, iterations + 1):
        x = design(prob.ref, prob.channels, prob.time, delays)
        fresh_level, fresh_floored = _noise_level(prob, x, theta, weight, p)
        if not (floored and fresh_floored and prob.nuisance is not None):
            # a floored level (the stated reference error explains the whole residual) is
            # held once found when the nuisance is estimated: a floor that followed the
            # residual would move the weights with every step of the nuisance
            level, floored = fresh_level, fresh_floored
        noise = Noise(level, prob.attitude_std, prob.model_std)
        winv = inverse_covariances(theta[:, :3], prob.ref, noise)
        normal = accumulate(x, prob.raw, winv, weight, prob.edges)
        new_theta, hess_inv, chi2 = solve_linear(normal.total())
        dof = max(3.0 * float(np.sum(weight > 0)) - 3 * p, 1.0)
        spread = np.sqrt(np.diag(hess_inv) * max(chi2, 1e-300) / dof).reshape(3, -1)
        change = float(np.max(np.abs(new_theta - theta) / np.maximum(spread, 1e-300)))
        theta = new_theta
        step_small, system = True, None
        if np.any(estimated) or prob.nuisance is not None:
            # the nuisance's blocks of an earlier pass serve while the weights' scale (the
            # noise level) has not moved since
            reuse = stale[0] if stale is not None and abs(level / stale[1] - 1.0) < 0.01 \
                else None
            step_small, system = _nonlinear_step(prob, x, winv, weight, theta, normal, delays,
                                                 estimated, change, reuse, memory)
            if reuse is not None and step_small and change < 1e-3:
                # settled with the nuisance's blocks of an earlier pass: settled only if
                # the step is small with this state's own (the final normal equations)
                step_small, system = _nonlinear_step(prob, x, winv, weight, theta, normal,
                                                     delays, estimated, change,
                                                     memory=memory)
            if system is not None and system.fresh:
                stale = (system.nuisance_normal, level)
        if step_small and change < 1e-3:
            # settled: the weights and design of this pass are those of its solution to
            # within 1e-3 sigma, so it is the final state
            converged = True
            last = Fit(theta, delays, np.asarray(estimated, bool), noise, weight, x, winv,
                       normal, chi2, hess_inv, it, converged, floored, system)
            break
    if last is not None:
        return last
    # the final state at the final delays and weights
    x = design(prob.ref, prob.channels, prob.time, delays)
    level, floored = _noise_level(prob, x, theta, weight, p)
    noise = Noise(level, prob.attitude_std, prob.model_std)
    winv = inverse_covariances(theta[:, :3], prob.ref, noise)
    normal = accumulate(x, prob.raw, winv, weight, prob.edges)
    theta, hess_inv, chi2 = solve_linear(normal.total())
    return Fit(theta, delays, np.asarray(estimated, bool), noise, weight, x, winv, normal,
               chi2, hess_inv, it, converged, floored)


def _nonlinear_step(prob: Problem, x, winv, weight, theta, normal: Normal, delays, estimated,
                    change: float, stale: Optional[NuisanceNormal] = None,
                    memory: Optional[dict] = None) -> tuple[bool, Optional[Joint]]:
    """Take one Gauss-Newton step of the delays and the nuisance (variable projection).

    At theta's solution (its gradient zero) the joint step of every parameter is solved,
    the knots eliminated by their banded block; the nuisance's prior enters as a MAP.
    ``delays`` and the nuisance are updated in place (and ``prob.ref`` with them) unless the
    step is small and ``change`` (the linear parameters' last change in sigma) below 1e-3.
    ``stale``: the nuisance's blocks of an earlier pass, reused with this pass's gradient
    (the step's fixed point is the same; a pass of the readings for the gradient alone
    costs a quarter of the blocks'). ``memory``: the iteration's last step and damping
    (a step reversing the last is damped). Return whether the step is small (1e-3 of each
    parameter's sigma; a knot's its conditional one), and the normal equations at the
    point it started from.
    """
    idx = np.flatnonzero(estimated)
    nuis = prob.nuisance
    hess, _, _ = normal_matrix(normal.total())
    sys_ = joint(prob, x, winv, weight, theta, hess, delays, estimated, stale)
    p3, m = hess.shape[0], sys_.m
    rhs = sys_.grad.copy()
    rhs[:p3] = 0.0
    rhs_k = sys_.grad_knots.copy()
    if nuis is not None:
        nf = nuis.n_field
        rhs[m:] -= sys_.prior[m:] * nuis.values[:nf]
        rhs_k -= band_product(sys_.band_prior, nuis.values[nf:])
    try:
        info, solve = sys_.schur()
        eff = rhs if solve is None else rhs - sys_.cross.T @ solve(rhs_k)
        step, inv = solve_scaled(info, eff)
        sigma = np.sqrt(np.clip(np.diag(inv), 0.0, None))
        step_k = (solve(rhs_k - sys_.cross @ step) if solve is not None else np.zeros(0))
    except np.linalg.LinAlgError:
        step, sigma = np.zeros(rhs.size), np.full(rhs.size, np.inf)
        step_k = np.zeros(rhs_k.size)
    new = np.clip(delays[idx] + np.clip(step[p3:m], -prob.delay_step, prob.delay_step),
                  -prob.max_delay, prob.max_delay)
    small = bool(np.all(np.abs(new - delays[idx]) <= 1e-3 * sigma[p3:m] + 1e-9))
    if nuis is not None:
        small = small and bool(np.all(np.abs(step[m:]) <= 1e-3 * sigma[m:] + 1e-300))
        if step_k.size:
            knot_sigma = 1.0 / np.sqrt(np.clip(sys_.band[0] + sys_.band_prior[0], 1e-300,
                                               None))
            small = small and bool(np.all(np.abs(step_k) <= 1e-3 * knot_sigma))
        # or the step's predicted decrease of the objective negligible (below 1e-4 in
        # chi-square units: no parameter can move by more than 0.015 sigma with it): the
        # direction only the prior bounds moves by rounding noise, and a delay known to
        # tens of microseconds cycles by 1e-3 of it on the current's linear interpolation
        decrease = 0.5 * float(step[p3:] @ rhs[p3:] + step_k @ rhs_k)
        small = small or decrease < 1e-4
        if memory is not None:
            # a step that reverses the last one (a two-cycle of the weights and the
            # nuisance) is halved until it does not; the fixed point is the same
            z = np.concatenate([step[p3:], step_k])
            last = memory.get('step')
            damp = memory.get('damp', 1.0)
            if last is not None and float(z @ last) < -0.5 * float(
                    np.linalg.norm(z) * np.linalg.norm(last)):
                damp = max(0.5 * damp, 1.0 / 64.0)
            else:
                damp = min(1.0, 2.0 * damp)
            if not small:
                memory['step'], memory['damp'] = z * damp, damp
            step, step_k = step * damp, step_k * damp
            new = np.clip(delays[idx] + np.clip(step[p3:m], -prob.delay_step,
                                                prob.delay_step), -prob.max_delay,
                          prob.max_delay)
    if not (small and change < 1e-3):
        delays[idx] = new
        if nuis is not None and np.all(np.isfinite(step[m:])) and np.all(
                np.isfinite(step_k)):
            nuis.values = nuis.values + np.concatenate([step[m:], step_k])
            prob.ref = nuis.reference()
    return small, sys_


def start(prob: Problem, weight: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the unit-weight least-squares theta (3, P) with every delay zero."""
    x = design(prob.ref, prob.channels, prob.time, np.zeros(len(prob.channels)))
    unit = inverse_covariances(np.eye(3), prob.ref, Noise(1.0))
    theta, _, _ = solve_linear(accumulate(x, prob.raw, unit, weight, [0, x.shape[0]]))
    return theta


def scan_delays(prob: Problem, theta, weight, estimated) -> NDArray[np.float64]:
    """Return the delays of the grid search, with scalar weights ``tr(C^-1) / 3``."""
    delays = np.zeros(len(prob.channels))
    if not np.any(estimated):
        return delays
    x = design(prob.ref, prob.channels, prob.time, delays)
    level, _ = _noise_level(prob, x, theta, weight, x.shape[1])
    winv = inverse_covariances(theta[:, :3], prob.ref,
                               Noise(level, prob.attitude_std, prob.model_std))
    scalar = weight * (winv[:, 0] + winv[:, 3] + winv[:, 5]) / 3.0
    grid = np.arange(-prob.max_delay, prob.max_delay + 0.5 * prob.delay_step, prob.delay_step)
    channels = [ch for ch, on in zip(prob.channels, estimated) if on]
    idx = np.flatnonzero(estimated)
    # the scan replaces the columns of the estimated channels only
    cols = [0, 1, 2, 3] + [4 + k for k in range(len(prob.channels)) if not estimated[k]] + [
        4 + k for k in idx]
    sub = x[:, cols]
    found = delay_scan(sub, prob.raw, scalar, channels, prob.time, delays[idx], grid,
                       first=len(cols) - idx.size)
    delays[idx] = found
    return delays


def robust_fit(prob: Problem, fit: Fit) -> Fit:
    """Return the plain fit of the inliers (Huber IRLS to find them, then 0/1 weights)."""
    n = prob.raw.shape[0]
    cut = distance_cut(n)
    d = np.sqrt(mahalanobis2(fit.x, prob.raw, fit.winv, fit.theta))
    scale = max(float(np.median(d)) / CHI3_MEDIAN, 1e-12)
    if np.all(d <= cut * scale):
        return fit
    for _ in range(5):
        a = d / scale
        weight = np.where(a <= HUBER_D, 1.0, HUBER_D / np.maximum(a, 1e-300))
        weight[a > REJECT_K] = 0.0
        fit = _iterate(prob, fit.delays, fit.estimated, weight, fit.theta, iterations=8)
        d = np.sqrt(mahalanobis2(fit.x, prob.raw, fit.winv, fit.theta))
        scale = max(float(np.median(d)) / CHI3_MEDIAN, 1e-12)
    weight = (d <= cut * scale).astype(float)
    for _ in range(REJUDGE_MAX + 1):
        fit = _iterate(prob, fit.delays, fit.estimated, weight, fit.theta)
        d = np.sqrt(mahalanobis2(fit.x, prob.raw, fit.winv, fit.theta))
        inl = weight > 0
        level = math.sqrt(float(np.mean(d[inl] ** 2)) / 3.0) if np.any(inl) else 1.0
        again = (d <= cut * max(level, 1e-12)).astype(float)
        if np.array_equal(again, weight):
            break
        weight = again
    return fit


def fisher(prob: Problem, fit: Fit) -> NDArray[np.float64]:
    """Return the Fisher information of (theta, estimated delays) in internal order."""
    hess, _, _ = normal_matrix(fit.normal.total())
    if not np.any(fit.estimated):
        return hess
    dn = delay_normal(fit.x, prob.raw, fit.winv, fit.weight, fit.theta, prob.channels,
                      prob.time, fit.delays)
    idx = np.flatnonzero(fit.estimated)
    m = hess.shape[0]
    out = np.zeros((m + idx.size, m + idx.size))
    out[:m, :m] = hess
    out[m:, :m] = dn.jx[idx]
    out[:m, m:] = dn.jx[idx].T
    out[m:, m:] = dn.jj[np.ix_(idx, idx)]
    return out


def posterior(prob: Problem, fit: Fit) -> Joint:
    """Return the :class:`Joint` information of a converged fit (its data and priors)."""
    if fit.joint is not None and fit.joint.fresh and fit.joint.m == fit.theta.size + int(
            np.count_nonzero(fit.estimated)):
        return fit.joint
    hess, _, _ = normal_matrix(fit.normal.total())
    return joint(prob, fit.x, fit.winv, fit.weight, fit.theta, hess, fit.delays,
                 fit.estimated)


def delay_information(prob: Problem, fit: Fit):
    """Return (indices, normalized information, sigma [s]) of the estimated delays.

    The information of each delay after the linear parameters (a Schur complement),
    normalized as :mod:`.observability` does: the delay scaled by ``max_delay``, the
    residual by the field [raw units], the weights by their mean, per sample.
    """
    post = posterior(prob, fit)
    info = post.marginal()
    m = 3 * fit.theta.shape[1]
    idx = np.flatnonzero(fit.estimated)
    dof = max(3.0 * float(np.sum(fit.weight > 0)) - info.shape[0], 1.0)
    s2 = fit.chi2 / dof
    inv = scaled_inverse(post.marginal(s2), pseudo=True)
    sigma = np.sqrt(np.clip(np.diag(inv)[m:], 0.0, None))
    hess = info[:m, :m]
    reduced = info[m:, m:] - info[m:, :m] @ solve_scaled(hess, info[:m, m:], inverse=False)[0]
    winv = fit.winv
    total = max(float(np.sum(fit.weight)), 1.0)
    mean_w = float(fit.weight @ ((winv[:, 0] + winv[:, 3] + winv[:, 5]) / 3.0)) / total
    f_raw = float(np.median(np.linalg.norm(prob.ref @ fit.forward.T, axis=1)))
    norm = np.diag(reduced) * prob.max_delay ** 2 / (mean_w * f_raw ** 2 * total)
    return idx, norm, sigma


def undetermined_delays(prob: Problem, fit: Fit, rcond: float) -> list[int]:
    """Return the channels whose delay the data do not determine (to be held at 0).

    Undetermined: a normalized information below ``rcond``, or a sigma above half the
    search range ``max_delay``.
    """
    if not np.any(fit.estimated):
        return []
    idx, norm, sigma = delay_information(prob, fit)
    return [int(j) for j, a, s in zip(idx, norm, sigma)
            if not (a >= rcond and s <= 0.5 * prob.max_delay)]


def estimate(prob: Problem, estimated: Sequence[bool], robust: bool, rcond: float,
             previous: Optional[Fit] = None) -> tuple[Fit, list[int]]:
    """Run the whole iteration (see the module docstring); return the fit and held delays.

    The delays the data do not determine (:func:`undetermined_delays`, judged at the
    searched delays before they are refined, and again at the end) are held at 0 and their
    channels returned. ``previous``: a fit to continue from (its parameters, weights and
    delays), instead of the start and the delay search.
    """
    estimated = np.array(estimated, bool)
    held: list[int] = []
    if previous is None:
        weight = np.ones(prob.raw.shape[0])
        theta = start(prob, weight)
        delays = scan_delays(prob, theta, weight, estimated)
        if np.any(estimated):
            # judged at the reference as given: the nuisance is estimated after
            nuisance, prob.nuisance = prob.nuisance, None
            try:
                fixed = _iterate(prob, delays, np.zeros_like(estimated), weight, theta,
                                 iterations=4)
                held = undetermined_delays(prob, dataclasses.replace(
                    fixed, estimated=estimated), rcond)
            finally:
                prob.nuisance = nuisance
            estimated[held] = False
            delays[held] = 0.0
            theta = fixed.theta
    else:
        weight, theta = previous.weight, previous.theta
        delays = np.where(estimated, previous.delays, 0.0)
    fit = _iterate(prob, delays, estimated, weight, theta)
    if robust and previous is None:
        fit = robust_fit(prob, fit)
    more = undetermined_delays(prob, fit, rcond)
    if more:
        estimated[more] = False
        fit, _ = estimate(prob, estimated, robust, rcond, previous=fit)
    return fit, held + more


def sandwich_scales(info: NDArray[np.float64], scores: NDArray[np.float64], s2: float
                    ) -> tuple[float, NDArray[np.float64]]:
    """Return (mean variance ratio, per-parameter 1-sigma factors) of the block scores.

    ``scores`` (nb, p) are the blocks' ``J^T W r``. Each parameter's variance from them,
    ``sum_b (e_i^T F^-1 g_b)^2`` (batch means: the blocks' influences on it), over the
    model's ``s^2 (F^-1)_ii``; a ratio per parameter, valid with fewer blocks than
    parameters (the whole sandwich matrix would be singular then). The factors are
    ``sqrt(max(ratio_i, 1))``: the covariance ``S (s^2 F^-1) S`` keeps the model's
    correlations and takes the blocks' variances where they are larger.
    """
    inv = scaled_inverse(info)
    influence = scores @ inv                     # (nb, p)
    blocks_var = np.sum(influence ** 2, axis=0)
    model_var = np.clip(np.diag(inv), 1e-300, None) * max(s2, 1e-300)
    ratios = blocks_var / model_var
    return float(np.mean(ratios)), np.sqrt(np.maximum(ratios, 1.0))


def correlation_check(prob: Problem, fit: Fit, post: Joint, s2: float
                      ) -> tuple[float, Optional[NDArray[np.float64]]]:
    """Return (ratio, 1-sigma factors) of the residual's correlation in time.

    The scores ``J^T W r`` summed over :data:`CORRELATION_BLOCKS` consecutive time blocks
    estimate the information the residuals really carry (batch means,
    :func:`sandwich_scales`); ``ratio`` is the mean of the parameters' variance ratios, 1
    for independent residuals. With a nuisance model a block's influence on the parameters
    of interest is that of the joint MAP (its nuisance scores through the nuisance's
    information), and their model variance the posterior's, priors included. NaN and None
    when the readings are too few for the blocks.
    """
    n = prob.raw.shape[0]
    nb = CORRELATION_BLOCKS
    if n < nb * CORRELATION_MIN_READINGS:
        return math.nan, None
    edges = [int(round(j * n / nb)) for j in range(nb + 1)]
    scores = block_scores(fit.x, prob.raw, fit.winv, fit.weight, fit.theta, prob.channels,
                          prob.time, fit.delays, fit.estimated, edges)
    if prob.nuisance is None:
        return sandwich_scales(post.dense, scores, s2)
    scale = max(s2, 1e-300)
    nf = prob.nuisance.n_field
    nscores = nuisance_scores(prob.nuisance, fit.x, prob.raw, fit.winv, fit.weight,
                              fit.theta, edges)
    g_a = np.concatenate([scores, nscores[:, :nf]], axis=1) / scale
    g_k = nscores[:, nf:] / scale
    info, solve = post.schur(scale)
    if solve is not None:
        g_a = g_a - (post.cross.T @ solve(g_k.T)).T / scale
    cov = scaled_inverse(info)
    influence = (g_a @ cov)[:, :post.m]
    ratios = np.sum(influence ** 2, axis=0) / np.clip(np.diag(cov)[:post.m], 1e-300, None)
    return float(np.mean(ratios)), np.sqrt(np.maximum(ratios, 1.0))
