"""Linearized robust least squares (seed eq. 9-11), shared by the nonlinear estimators.

The cost minimized at iteration k is::

    C(m) = (d - f(m))^T W_d^k (d - f(m)) + (m - m_p)^T W_p (m - m_p)

whose Gauss-Newton step, with G = df/dm (eq. 11) and dd = d - f(m^k), is::

    dm = [G^T W_d G + W_p]^-1 [G^T W_d dd - W_p (m^k - m_p)]

The seed prints ``+ W_p (m^k - m_p)`` in eq. 10; that sign pushes the model *away* from the
prior and is not the minimizer of C, so the minus sign is used here (the derivative of the
prior term is ``2 W_p (m - m_p)``).

W_d^k holds, per residual, ``base / (sigma_i g_i)^2 * huber_i`` with ``sigma_i`` the raw noise
(given, or robustly estimated), ``g_i`` the gain from raw noise to that residual and
``huber_i`` the IRLS weight of :mod:`.robust`, re-evaluated at every iteration. A step that
raises C is damped Levenberg-Marquardt style (``+ lambda diag``) before being taken.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional

import numpy as np
from numpy.typing import NDArray

from . import dense
from ..scratch import scratch_like
from .robust import (
    huber_weights, inside_cut, rejection_cut, robust_scale, robust_scale_abs)

#: Status codes of :class:`SolveOutcome` (and of a CalibrationResult).
STATUS_CONVERGED = 1
STATUS_MAX_ITERATIONS = 0
STATUS_SINGULAR = -1
STATUS_NOT_FINITE = -2


@dataclasses.dataclass
class SolveOutcome:
    """What :func:`robust_gauss_newton` found (all arrays at the final parameters)."""

    m: NDArray[np.float64]
    status: int
    message: str
    iterations: int
    resid: NDArray[np.float64]
    jac: NDArray[np.float64]
    gain: NDArray[np.float64]
    weights: NDArray[np.float64]
    hessian: NDArray[np.float64]
    fisher_unit: NDArray[np.float64]
    covariance: Optional[NDArray[np.float64]]
    sigma: float
    scale: float
    #: ``resid / (gain * relative_std)``, the residuals in units of the noise level.
    normalized: Optional[NDArray[np.float64]] = None
    #: True when every element of ``weights`` is known to be 1.0 (no sample down-weighted).
    unit_weights: bool = False

    @property
    def converged(self) -> bool:
        """True when the step fell below the tolerance."""
        return self.status == STATUS_CONVERGED


Residual = Callable[[NDArray[np.float64], bool], tuple]


class NoiseFloor:
    """A noise floor that is computed only when it can matter.

    Every use of a floor is a maximum with it (or a comparison against it); a value at or
    above ``upper`` (a bound of the floor from above) wins such a maximum whatever the
    floor, so ``compute()`` (e.g. a median over every sample) runs only when a value falls
    below the bound (exact, noise-free data). The results are those of the floor itself.
    """

    def __init__(self, compute: Callable[[], float], upper: float) -> None:
        """Hold the floor's computation and an upper bound of its value (same units)."""
        self._compute = compute
        self._value: Optional[float] = None
        self.upper = float(upper)

    @classmethod
    def known(cls, value: float) -> 'NoiseFloor':
        """Return the floor of a value already known."""
        floor = cls(lambda: value, value)
        floor._value = float(value)
        return floor

    def value(self) -> float:
        """Return the floor (computed once)."""
        if self._value is None:
            self._value = float(self._compute())
        return self._value

    def max(self, x: float) -> float:
        """Return the larger of ``x`` and the floor (``x`` when equal)."""
        if x >= self.upper:
            return x
        return max(x, self.value())

    def max_over(self, x: float, sigma: float) -> float:
        """Return ``max(x, floor / sigma)`` for ``sigma > 0``."""
        if x >= self.upper / sigma:
            return x
        return max(x, self.value() / sigma)

    def covers(self, largest: float, factor: float) -> bool:
        """Return ``largest <= factor * floor``."""
        if largest > factor * self.upper:
            return False
        return bool(largest <= factor * self.value())


def robust_gauss_newton(fun: Residual, m0: NDArray[np.float64], *,
                        relative_std: Optional[NDArray[np.float64]] = None,
                        noise_std: Optional[float] = None,
                        base_weights: Optional[NDArray[np.float64]] = None,
                        robust: bool = True,
                        prior_mean: Optional[NDArray[np.float64]] = None,
                        prior_weight: Optional[NDArray[np.float64]] = None,
                        n_parameters_free: Optional[int] = None,
                        max_iterations: int = 50, tolerance: float = 1e-3,
                        noise_floor: float | NoiseFloor = 0.0) -> SolveOutcome:
    """Minimize the robust weighted cost of residuals ``fun(m, jacobian) -> (r, J, g)``.

    ``r`` (n,) is model minus data, ``J`` (n, p) its Jacobian (an array, or an operator as
    :func:`weighted_normal` takes), ``g`` (n,) the gain from raw noise to each residual.
    ``fun`` may reuse one Jacobian buffer: a Jacobian is only asked for at the point the
    iteration moves to, after the previous one is no longer needed.
    The raw noise of residual i is ``relative_std[i] * noise_std``; ``noise_std=None``
    estimates it (MAD while iterating, rms of accepted residuals at the
    end). The iteration stops when the step's length in units of the parameters' standard
    deviations (sqrt(dm^T H dm / p)) is below ``tolerance``. ``noise_floor`` bounds the noise
    level (and the robust scale) from below, in the units of ``r / (g * relative_std)``:
    residuals of exact data are rounding, and in units of rounding every step looks long;
    a :class:`NoiseFloor` is computed only if it can bind.
    """
    floor = noise_floor if isinstance(noise_floor, NoiseFloor) else NoiseFloor.known(
        float(noise_floor))
    if robust:
        # Clean data cost nothing: the plain fit, kept when every residual is inside the cut.
        plain = robust_gauss_newton(
            fun, m0, relative_std=relative_std, noise_std=noise_std, base_weights=base_weights,
            robust=False, prior_mean=prior_mean, prior_weight=prior_weight,
            n_parameters_free=n_parameters_free, max_iterations=max_iterations,
            tolerance=tolerance, noise_floor=floor)
        if plain.converged:
            z = plain.normalized
            a = np.abs(z).ravel()
            cut_n = rejection_cut(z.size)
            # every |z| inside the cut <=> the largest is (NaN: neither): decided by counting
            # where it can be, else by the MAD (partitioning the same absolute values)
            # (the floor's part, largest <= cut * floor, is judged apart: inside_cut's
            # verdict on the MAD alone is final when True, and when False the floor decides)
            inside = inside_cut(a, cut_n, 0.0)
            if inside is False:
                inside = floor.covers(float(a.max()), cut_n)
            elif inside is None:
                largest = a.max() if a.size else -np.inf
                inside = bool(largest <= cut_n * floor.max(robust_scale_abs(a)))
            if inside:
                return plain
    m = np.array(m0, dtype=float)
    p = m.size
    # without a prior its terms are exact zeros: they are left out (the same sums)
    has_prior = prior_weight is not None
    prior_w = np.zeros(p) if prior_weight is None else np.asarray(prior_weight, dtype=float)
    prior_m = np.zeros(p) if prior_mean is None else np.asarray(prior_mean, dtype=float)
    prior_diag = np.diag(prior_w) if has_prior else None
    r, jac, gain = fun(m, True)
    n = r.size
    # absent per-residual factors are the scalar 1.0 (broadcast: same values, no N arrays)
    rel = 1.0 if relative_std is None else relative_std
    base = 1.0 if base_weights is None else base_weights
    dof_p = p if n_parameters_free is None else n_parameters_free
    status, message = STATUS_MAX_ITERATIONS, 'maximum number of iterations reached'
    iterations = 0
    weights = np.ones(n)
    scratch = None                         # weighted_normal's copy of a stored Jacobian
    # Absent factors are exact ones, and so are the weights while no sample is down-weighted:
    # the products and masks with them are left out (the same values, fewer passes).
    plain_rel, plain_base = relative_std is None, base_weights is None
    weights_one = True                     # every element of ``weights`` is 1.0
    scale = 1.0
    hessian = np.zeros((p, p))
    sigma_h = 1.0
    current = False
    # Robust: Huber IRLS finds the outliers (at most half the iterations), then the inliers
    # are refit plainly with 0/1 weights, re-judged on that fit until they settle.
    huber = robust
    huber_budget = max(max_iterations // 2, 1)
    inliers: Optional[NDArray[np.float64]] = None
    cut = rejection_cut(n)
    rejudged = 0
    for iterations in range(1, max_iterations + 1):
        if not (dense.all_finite(r) and _all_finite(jac)):
            status, message = STATUS_NOT_FINITE, 'residuals became non-finite'
            break
        # N-sized temporaries are built in place (same values as the plain expressions)
        if plain_rel:
            z = r / gain
        else:
            z = gain * rel
            np.divide(r, z, out=z)
        # lean: the fused sweep's normal equations at unit weights, so that the cost is
        # sum z^2 / sigma^2 and the weights ``wd`` are never formed (same sums up to rounding)
        lean = (weights_one and plain_base and plain_rel and n > dof_p
                and getattr(jac, 'unit_normal', None) is not None)
        zz = float(np.dot(z, z)) if lean else math.nan
        if noise_std is not None:
            sigma_now = noise_std
        else:                              # (_estimate's sum and division when lean)
            sigma_now = (float(np.sqrt(zz / (n - dof_p))) if lean
                         else _estimate(z, None if weights_one else weights, dof_p))
        sigma_now = floor.max(sigma_now)
        if not sigma_now > 0.0:
            sigma_now = 1.0
        if huber:
            z_scaled = z / sigma_now
            scale = floor.max_over(robust_scale(z_scaled), sigma_now)
            if not scale > 0.0:
                scale = 1.0
            if iterations > huber_budget:
                # the Huber weights did not settle: the plain refit of the inliers decides
                huber, inliers = False, _inside(z_scaled, cut * scale)
                robust_w = inliers
            else:
                robust_w = huber_weights(z_scaled, scale)
            del z_scaled
        elif inliers is not None:
            robust_w = inliers
        else:
            robust_w = weights if weights_one else np.ones(n)  # (ones: the same values)
        weights = robust_w
        weights_one = not huber and inliers is None
        # (the floor 1e-300 of the noise g sigma cannot bind: the lean cost is the same sum)
        lean = lean and weights_one and float(gain.min()) * sigma_now >= 1e-300
        if lean:
            wd = None
        else:
            if plain_rel:
                noise_r = gain * sigma_now
            else:
                noise_r = gain * rel
                noise_r *= sigma_now
            np.maximum(noise_r, 1e-300, out=noise_r)
            np.square(noise_r, out=noise_r)
            if plain_base and weights_one:
                wd = np.divide(1.0, noise_r, out=noise_r)
            else:
                wd = base * robust_w
                wd /= noise_r
            del noise_r
        fused = _fused_normal(jac, robust_w, sigma_now, base, rel, gain, r, weights_one)
        if fused is None and scratch is None and isinstance(jac, np.ndarray):
            scratch = scratch_like('weighted jacobian', jac)
        data_h, data_g = fused if fused is not None else weighted_normal(jac, wd, r,
                                                                         out=scratch)
        sigma_h, current = sigma_now, True
        # the weighted sums of squares without an N-sized temporary
        cost = zz / (sigma_now * sigma_now) if lean else float(np.einsum('i,i,i->', wd, r, r))
        if has_prior:
            hessian = data_h + prior_diag
            grad = data_g + prior_w * (m - prior_m)
            cost += float(np.dot(prior_w, (m - prior_m) ** 2))
        else:
            hessian, grad = data_h, data_g
        step = _solve(hessian, -grad)
        if step is None:
            status, message = STATUS_SINGULAR, 'normal equations are singular'
            break
        decrement = float(step @ hessian @ step)
        settled = np.sqrt(max(decrement, 0.0) / p) < tolerance
        if settled and huber:
            huber, inliers = False, _inside(z / sigma_now, cut * scale)
            del z
            continue
        if settled and inliers is not None and rejudged < _REJUDGE_MAX:
            again = _inside(z, cut * floor.max(_estimate(z, inliers, dof_p)))
            if not np.array_equal(again, inliers):
                inliers, rejudged = again, rejudged + 1
                del z
                continue
        del z
        if settled:
            status, message = STATUS_CONVERGED, 'converged'
            break
        damping = 0.0
        accepted = False
        for _ in range(12):
            trial = m + step
            r_t = fun(trial, False)[0]
            # a non-finite residual makes the sum non-finite: the trial is refused
            if lean:
                z_t = r_t / gain           # (r_t may be cached by fun: not written)
                cost_t = float(np.dot(z_t, z_t)) / (sigma_now * sigma_now)
                del z_t
            else:
                cost_t = float(np.einsum('i,i,i->', wd, r_t, r_t))
            if has_prior:
                cost_t += float(np.dot(prior_w, (trial - prior_m) ** 2))
            if not math.isfinite(cost_t):
                cost_t = np.inf
            del r_t
            if cost_t <= cost * (1.0 + 1e-12):
                accepted = True
                break
            damping = 1e-3 if damping == 0.0 else damping * 10.0
            step = _solve(hessian + damping * np.diag(np.diag(hessian)), -grad)
            if step is None:
                break
        if not accepted:
            if decrement <= 1e-12 * max(cost, 1e-300) and huber:
                # the Huber phase cannot improve: judge the inliers and refit them plainly
                huber = False
                inliers = _inside((r / (gain * rel)) / sigma_now, cut * scale)
                continue
            if decrement <= 1e-12 * max(cost, 1e-300):
                status, message = STATUS_CONVERGED, 'converged (no further decrease)'
            else:
                status, message = STATUS_SINGULAR, 'no step decreases the cost'
            break
        m = trial
        del r, jac, gain, wd
        r, jac, gain = fun(m, True)
        current = False
    noise_unit = gain if plain_rel else gain * rel
    z = r / noise_unit
    sigma = _estimate(z, None if weights_one else weights, dof_p)
    factor = weights if plain_base else base * weights
    if not current:  # the loop left after a step: the normal matrix is at the old point
        fused = _fused_normal(jac, weights, sigma_h, base, rel, gain, r, weights_one)
        hessian = (fused[0] if fused is not None else weighted_normal(
            jac, factor * (1.0 / noise_unit ** 2) / sigma_h ** 2)[0])
        if has_prior:
            hessian = hessian + prior_diag
    data_unit = (hessian - prior_diag if has_prior else hessian) * sigma_h ** 2
    # rows whose weight is not one (Huber, balance) correct the unit-noise Fisher
    # information and the sandwich's meat; on clean data they are few (and only they are
    # evaluated)
    sel = None if weights_one and plain_base else (factor != 1.0) & (factor > 0.0)
    if sel is not None and sel.any():
        js = jac.take_rows(sel) if hasattr(jac, 'take_rows') else jac[sel]
        f_sel = factor[sel]
        unit_sel = 1.0 / noise_unit[sel] ** 2
        fisher_unit = data_unit + (js * ((1.0 - f_sel) * unit_sel)[:, None]).T @ js
        meat_unit = data_unit + (js * ((f_sel ** 2 - f_sel) * unit_sel)[:, None]).T @ js
    else:                                  # every weight one: no correction (zero sums)
        fisher_unit = meat_unit = data_unit
    covariance = None
    if status == STATUS_CONVERGED:
        inv = pinv_scaled(hessian)
        if inv is not None:
            meat = meat_unit * (sigma ** 2 / sigma_h ** 4)
            if has_prior:
                meat = meat + prior_diag
            covariance = inv @ meat @ inv
    return SolveOutcome(m=m, status=status, message=message, iterations=iterations,
                        resid=r, jac=jac, gain=gain, weights=weights, hessian=hessian,
                        fisher_unit=fisher_unit, covariance=covariance, sigma=sigma,
                        scale=scale, normalized=z, unit_weights=weights_one)


#: Rows per block when accumulating the normal equations of a large problem.
NORMAL_BLOCK = 32768


def weighted_normal(jac: NDArray[np.float64], weights: NDArray[np.float64],
                    r: Optional[NDArray[np.float64]] = None, *,
                    out: Optional[NDArray[np.float64]] = None):
    """Return ``(J^T W J, J^T W r)`` (the second None without ``r``) for diagonal W.

    Up to :data:`NORMAL_BLOCK` rows in one product; beyond, accumulated over blocks of rows
    so that the weighted copy of the Jacobian never exceeds one block (the sums then differ
    from the one-product ones by rounding only). ``jac`` may also be a Jacobian operator
    that is never stored whole (an object with ``normal(weights, r)``, ``take_rows(mask)``
    and ``all_finite()``, e.g. :class:`.linear12.BlockScalarJacobian`). ``out``: a scratch
    array like ``jac`` (``np.empty_like``) for the weighted copy, reused across calls (the
    same values; a fresh array of that size costs new memory pages each time).
    """
    if hasattr(jac, 'normal'):
        return jac.normal(weights, r)
    n, p = jac.shape
    if n <= NORMAL_BLOCK:
        if out is not None and out.shape == jac.shape and out.strides == jac.strides:
            jw = np.multiply(jac, weights[:, None], out=out)
        else:
            jw = jac * weights[:, None]
        return jw.T @ jac, (None if r is None else jw.T @ r)
    hessian = np.zeros((p, p))
    grad = None if r is None else np.zeros(p)
    for lo in range(0, n, NORMAL_BLOCK):
        block = jac[lo:lo + NORMAL_BLOCK]
        jw = block * weights[lo:lo + NORMAL_BLOCK, None]
        hessian += jw.T @ block
        if grad is not None:
            grad += jw.T @ r[lo:lo + NORMAL_BLOCK]
    return hessian, grad


#: The unit-weight normal equations of a fused sweep are corrected row by row for the samples
#: whose robust weight is not one while they are at most this fraction of all.
FUSED_CORRECTION_MAX = 0.125


def _fused_normal(jac, robust_w, sigma: float, base, rel, gain, r, ones: bool = False):
    """Return ``(J^T W J, J^T W r)`` from the residual's fused sweep, or None without one.

    The sweep (``jac.unit_normal``, see :func:`.linear12.scalar_linear_normal`) accumulated
    them at the unit-noise weights ``U = base / (g rel)^2``; the solver's weights are
    ``U robust_w / sigma^2``, so the few rows whose robust weight is not one are corrected
    by ``(robust_w - 1) U`` on their own Jacobian rows and the sums divided by sigma^2.
    ``ones``: every robust weight is known to be one (no row to correct).
    """
    unit = getattr(jac, 'unit_normal', None)
    if unit is None:
        return None
    hessian, grad = unit
    if ones:
        k = 0
    else:
        off = robust_w != 1.0
        k = int(np.count_nonzero(off))
        if k > FUSED_CORRECTION_MAX * off.size:
            return None
    if k:
        js = jac.take_rows(off)
        b = base[off] if np.ndim(base) else base
        q = rel[off] if np.ndim(rel) else rel
        jc = js * ((robust_w[off] - 1.0) * b / (gain[off] * q) ** 2)[:, None]
        hessian = hessian + jc.T @ js
        grad = grad + jc.T @ r[off]
    s2 = sigma * sigma
    return hessian / s2, grad / s2


#: Times the inliers of the plain refit are re-judged on its own noise level at most.
_REJUDGE_MAX = 3


def _inside(z: NDArray[np.float64], limit: float) -> NDArray[np.float64]:
    """Return 1.0 where ``|z| <= limit`` (an inlier), else 0.0."""
    return (np.abs(z) <= limit).astype(float)


def _all_finite(jac) -> bool:
    if hasattr(jac, 'all_finite'):
        return bool(jac.all_finite())
    return dense.all_finite(jac)


def _estimate(z: NDArray[np.float64], weights: Optional[NDArray[np.float64]], p: int) -> float:
    """Return the rms of the accepted normalized residuals with p degrees of freedom removed.

    ``weights`` None: every residual is accepted (all weights one).
    """
    if weights is None:
        accepted, n_acc = None, z.size
    else:
        accepted = weights > 0.0
        n_acc = int(np.count_nonzero(accepted))
    if n_acc <= p:
        return float(np.sqrt(np.mean(z * z))) if z.size else 0.0
    zz = z if n_acc == z.size else z[accepted]
    return float(np.sqrt(np.dot(zz, zz) / (n_acc - p)))


def _solve(matrix: NDArray[np.float64], rhs: NDArray[np.float64]):
    """Solve the symmetric positive system with Jacobi scaling; None when singular."""
    diag = matrix.diagonal()
    if not (diag > 0.0).all() or not dense.all_finite(matrix):
        return None
    d = 1.0 / np.sqrt(diag)
    scaled = matrix * (d[:, None] * d[None, :])  # np.outer's product
    if not dense.is_positive_definite(scaled):
        return None                         # positive definite, else singular (None)
    try:
        return d * dense.solve_lapack(scaled, d * rhs)
    except np.linalg.LinAlgError:
        return None


def pinv_scaled(matrix: NDArray[np.float64]) -> Optional[NDArray[np.float64]]:
    """Return the inverse of a symmetric positive matrix via Jacobi scaling (None if singular)."""
    diag = matrix.diagonal()
    if not (diag > 0.0).all():
        return None
    d = 1.0 / np.sqrt(diag)
    outer = d[:, None] * d[None, :]         # np.outer's product
    try:
        inv = dense.inv(matrix * outer)
    except np.linalg.LinAlgError:
        return None
    return inv * outer
