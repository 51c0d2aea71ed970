"""The vector estimator of linear12: closed-form weighted least squares, Huber IRLS.

The forward model ``raw = A ref + c`` is linear in (A, c), and with the noise on the raw
reading its weighted least squares is the exact maximum-likelihood estimate: one 4x4 system
per raw axis, solved in closed form (robust: Huber IRLS per component). Then ``M = A^-1``,
``b = c``; the covariance follows by the Jacobian of the inversion,
``d vec(M) = -(M kron M^T) d vec(A)`` (row-major).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..inputs.context import FitContext
from ..metrology import observability as obs
from ..metrology.crlb import inversion_jacobian, vector_linear_crlb
from ..models.linear12 import LINEAR12_NAMES, linear_parameters
from ..numerics.robust import huber_weights, rejection_cut, robust_scale
from ..numerics.solver import STATUS_CONVERGED, STATUS_MAX_ITERATIONS, STATUS_SINGULAR
from .estimate import Estimate, failed, REJUDGE_MAX, std_of, STATUS_UNDETERMINED


def wls_axes(design, raw, weights):
    """Solve the weighted least squares of each raw axis; weights (N, 3). Return theta, H.

    theta (4, 3) holds (A^T; c), H (3, 4, 4) the normal matrix of each axis.
    """
    xw = design[None, :, :] * weights.T[:, :, None]
    hess = np.matmul(xw.transpose(0, 2, 1), design)
    rhs = np.einsum('jni,nj->ji', xw, raw)
    theta = np.linalg.solve(hess, rhs[:, :, None])[:, :, 0].T
    return theta, hess


def fit_vector(ctx: FitContext) -> Estimate:
    """Fit linear12 to reference vectors [T]; robust: Huber IRLS, then a plain refit."""
    d = ctx.data
    ref, raw = d.reference_vector, d.raw
    rel = ctx.rel
    w0 = 1.0 / rel ** 2
    undetermined, condition = obs.vector_design_analysis(ref, w0, ctx.field_value, ctx.rcond)
    if undetermined:
        return failed(ctx, LINEAR12_NAMES, STATUS_UNDETERMINED,
                      obs.undetermined_message(undetermined, ref), undetermined,
                      condition=condition)
    design = np.concatenate([ref, np.ones((d.n_samples, 1))], axis=1)
    weights = np.ones((d.n_samples, 3))
    try:
        theta, hess = wls_axes(design, raw, w0[:, None] * weights)
    except (np.linalg.LinAlgError, ValueError):
        return failed(ctx, LINEAR12_NAMES, STATUS_SINGULAR,
                      'normal equations are singular', [], condition=condition)
    iterations = 1
    status, message = STATUS_CONVERGED, 'converged (closed form)'
    clean = True
    if ctx.robust:
        rounding = ctx.rounding_floor
        cut = rejection_cut(3 * d.n_samples)
        # The robust start takes the leverage of a large reference down to a typical one's,
        # min(1, (F / |ref|)^2): a reference commanded ten times too large would otherwise
        # pull the least squares onto itself and mask its own residual (a small one has
        # little leverage, and up-weighting it would let a wrong one lead).
        modulus = np.linalg.norm(ref, axis=1)
        level = np.minimum(1.0, (ctx.field_value / np.maximum(modulus, 1e-300)) ** 2)
        try:
            theta_start, _ = wls_axes(design, raw, (w0 * level)[:, None] * weights)
        except (np.linalg.LinAlgError, ValueError):
            theta_start = theta
        # clean data cost nothing: the plain fit stands when every residual of the robust
        # start and of the plain fit is inside the cut
        for candidate in (theta_start, theta):
            z = (design @ candidate - raw) / rel[:, None]
            clean = clean and bool(np.all(np.abs(z) <= cut * axis_scales(z, rounding)))
        if not clean:
            theta = theta_start
    if not clean:
        # Huber IRLS finds the outliers (at most half the iterations); then the inliers are
        # refit plainly (0/1 weights), re-judged on that fit's own noise until they settle.
        status, message = STATUS_MAX_ITERATIONS, 'robust iteration did not settle'
        # Each raw axis is its own regression, and a wrong reference may pull one axis only:
        # residuals are judged per axis, on that axis's own robust scale.
        for iterations in range(2, max(ctx.max_iterations // 2, 1) + 2):
            z = (design @ theta - raw) / rel[:, None]
            scale = axis_scales(z, rounding)
            new_weights = huber_weights(z / scale, 1.0)
            if np.array_equal(new_weights, weights):
                break
            old = theta
            try:
                theta, hess = wls_axes(design, raw, w0[:, None] * new_weights)
            except (np.linalg.LinAlgError, ValueError):
                break                      # too few samples left: the inliers decide
            weights = new_weights
            spread = scale * np.sqrt(np.diagonal(np.linalg.inv(hess), axis1=1, axis2=2).T)
            if np.all(np.abs(theta - old) <= ctx.tolerance * spread):
                break
        z = (design @ theta - raw) / rel[:, None]
        weights = (np.abs(z) <= cut * axis_scales(z, rounding)).astype(float)
        for _ in range(REJUDGE_MAX + 1):
            iterations += 1
            try:
                theta, hess = wls_axes(design, raw, w0[:, None] * weights)
            except (np.linalg.LinAlgError, ValueError):
                return failed(ctx, LINEAR12_NAMES, STATUS_SINGULAR,
                              'normal equations of the inliers are singular', [],
                              condition=condition)
            z = (design @ theta - raw) / rel[:, None]
            level = np.sqrt(np.sum(weights * z ** 2, axis=0)
                            / np.maximum(np.sum(weights, axis=0) - 4.0, 1.0))
            again = (np.abs(z) <= cut * np.maximum(level, rounding)).astype(float)
            if np.array_equal(again, weights):
                status, message = STATUS_CONVERGED, 'converged'
                break
            weights = again
    accepted_c = weights > 0.0
    accepted = accepted_c.all(axis=1)
    z = (design @ theta - raw) / rel[:, None]
    n_comp = int(np.count_nonzero(accepted_c))
    sigma = float(np.sqrt(np.sum(z[accepted_c] ** 2) / max(n_comp - 12, 1)))
    forward = theta[:3].T
    try:
        matrix = np.linalg.inv(forward)
    except np.linalg.LinAlgError:
        return failed(ctx, LINEAR12_NAMES, STATUS_SINGULAR,
                      'the fitted response matrix is singular', [], iterations=iterations)
    offset = theta[3].copy()
    params = linear_parameters(matrix, offset)
    transform = inversion_jacobian(matrix)
    cov_ac = np.zeros((12, 12))
    bread = np.linalg.inv(hess)
    if np.all(weights == 1.0):
        blocks = sigma ** 2 * bread
    else:
        meat = np.matmul((design[None, :, :] * (w0[None, :] * weights.T ** 2)[:, :, None])
                         .transpose(0, 2, 1), design)
        blocks = sigma ** 2 * bread @ meat @ bread
    for j in range(3):
        idx = [3 * j, 3 * j + 1, 3 * j + 2, 9 + j]
        cov_ac[np.ix_(idx, idx)] = blocks[j]
    cov = transform @ cov_ac @ transform.T
    noise = ctx.absolute_noise if ctx.absolute_noise is not None else sigma
    if np.all(weights == 1.0) and d.raw_std is None and ctx.absolute_noise is None:
        # Unit weights at the estimated noise: the bound's information matrix is the
        # covariance's inverse (same design, same noise), so the bound is its diagonal.
        crlb = std_of(cov, 12)
    else:
        crlb = vector_linear_crlb(matrix, ref[accepted], (rel * noise)[accepted])
    calibrated = (raw - offset) @ matrix.T
    return Estimate(success=status == STATUS_CONVERGED, status=status, message=message,
                    model='linear12', names=list(LINEAR12_NAMES), params=params, cov=cov,
                    crlb=crlb, matrix=matrix, offset=offset, accepted=accepted,
                    calibrated=calibrated, directions=ref, vector=True, sigma_raw=noise,
                    gain=None, iterations=iterations, converged=status == STATUS_CONVERGED,
                    condition=condition, unobservable=[])


def axis_scales(z: NDArray[np.float64], floor: float) -> NDArray[np.float64]:
    """Return the robust scale of each column of ``z`` (N, 3), at least ``floor``."""
    return np.array([max(robust_scale(z[:, j]), floor) for j in range(z.shape[1])])
