"""The scalar estimator of linear12: Gauss-Newton on the modulus, from an ellipsoid start.

Gauss-Newton on ``r_i = |M (raw_i - b)| - F_i`` weighted by ``1 / (sigma_i |M^T u_i|)^2``
(the modulus measurement model: the noise of |M x| is ``sigma |M^T u|`` with u the unit
calibrated direction), started from a linear least-squares quadric (ellipsoid) fit. The
modulus cannot see a rotation of M, so M is parametrized upper triangular with a positive
diagonal (the QR gauge); the three rotations are reported as unobservable.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
from numpy.typing import NDArray

from ..inputs.context import FitContext
from ..metrology import observability as obs
from ..metrology.crlb import crlb_from_info
from ..models.linear12 import (BlockScalarJacobian, linear_from_parameters, linear_parameters,
                               SCALAR_LINEAR_NAMES, scalar_linear_normal, scalar_linear_residual,
                               UPPER_INDEX)
from ..numerics import dense
from ..numerics.robust import (balance_cells, balance_weights, cell_coverage, inside_cut, REJECT_K,
                               robust_scale, robust_scale_abs)
from ..numerics.solver import robust_gauss_newton
from ..scratch import scratch
from .estimate import Estimate, failed, REJUDGE_MAX, std_of, STATUS_UNDETERMINED

#: Samples per block of the quadric fit's normal equations.
_QUADRIC_BLOCK = 8192


def ellipsoid_start(raw: NDArray[np.float64], field: NDArray[np.float64],
                    weights: Optional[NDArray[np.float64]] = None,
                    rows: Optional[NDArray[np.float64]] = None):
    """Return (M upper triangular, b) of a linear least-squares quadric fit, or None.

    On centred, scaled data fits ``x^T Q x + 2 g^T x = F^2`` (9 unknowns, linear; with a
    constant term h added when F varies by more than 1 %), then ``b = -Q^-1 g``, rescales Q
    so that the quadric ``(x - b)^T Q (x - b)`` is F^2 at the data, and takes the Cholesky
    factor ``Q = M^T M``. None when Q is not positive definite. The normal equations are
    accumulated in blocks of samples, so memory stays a small multiple of the input.
    ``rows``: raw as contiguous (3, N) rows, if the caller has them (else made here).
    """
    n = raw.shape[0]
    rows = np.ascontiguousarray(raw.T) if rows is None else rows
    centre = rows.sum(axis=1) / n           # np.mean's sum and division
    field = _per_sample(field, n)
    f_min, f_max = float(field.min()), float(field.max())
    if f_min == f_max:                     # one modulus (the common case): no spread to judge
        f0, varying = f_min, False
    else:
        f0 = float(np.mean(field))
        varying = float(np.std(field)) > 1e-2 * f0
    w_all = None if weights is None else np.broadcast_to(weights, (n,))
    k = 10 if varying else 9
    gram = np.zeros((k, k))
    rhs = np.zeros(k)
    blocks = range(0, n, _QUADRIC_BLOCK)
    sum_sq = 0.0
    centred = None                         # one block: its centred rows, reused below
    work = scratch('quadric centred', (3, min(n, _QUADRIC_BLOCK)))  # (no fresh memory pages)
    for lo in blocks:
        d = np.subtract(rows[:, lo:lo + _QUADRIC_BLOCK], centre[:, None],
                        out=_contiguous(work, n - lo))
        sum_sq += float(np.einsum('ij,ij->', d, d))
        if n <= _QUADRIC_BLOCK:
            centred = d
    scale = float(np.sqrt(sum_sq / n))
    if not (scale > 0.0 and f0 > 0.0):
        return None
    sum_w = 0.0
    sum_wf2 = 0.0
    design = scratch('quadric design', (k, min(n, _QUADRIC_BLOCK)))
    unit_f2 = np.ones(design.shape[1]) if f_min == f_max else None
    for lo in blocks:
        # one block of centred, scaled samples as contiguous (3, B) rows, in the CPU cache
        x = centred if centred is not None else np.subtract(
            rows[:, lo:lo + _QUADRIC_BLOCK], centre[:, None], out=_contiguous(work, n - lo))
        x /= scale
        b = x.shape[1]
        # one modulus: every (F / f0)^2 is exactly 1
        f2 = unit_f2[:b] if unit_f2 is not None else (field[lo:lo + _QUADRIC_BLOCK] / f0) ** 2
        dsg = design[:, :b]
        np.multiply(x, x, out=dsg[0:3])         # (element-wise: the same values as row by row)
        np.multiply(x[0], x[1:3], out=dsg[3:5])
        np.multiply(x[1], x[2], out=dsg[5])
        dsg[3:6] *= 2.0
        np.multiply(x, 2.0, out=dsg[6:9])
        if varying:
            dsg[9] = 1.0
        if w_all is None:
            gram += dsg @ dsg.T
            rhs += dsg @ f2
            sum_w += float(b)
            sum_wf2 += float(b) if unit_f2 is not None else float(f2.sum())
        else:
            w = w_all[lo:lo + _QUADRIC_BLOCK]
            dw = np.multiply(dsg, w, out=scratch('quadric weighted', dsg.shape))
            gram += dw @ dsg.T
            rhs += dw @ f2
            sum_w += float(np.sum(w))
            sum_wf2 += float(np.dot(w, f2))
    # numpy's LAPACK drivers: the same factorizations as scipy's without its per-call
    # checks and wrappers (a small fit's fixed cost); singular or non-finite gives None
    try:
        coef = dense.solve(gram, rhs)
    except np.linalg.LinAlgError:
        return None
    if not dense.all_finite(coef):
        return None
    q = np.array([[coef[0], coef[3], coef[4]], [coef[3], coef[1], coef[5]],
                  [coef[4], coef[5], coef[2]]])
    try:
        centre_n = -dense.solve_lapack(q, coef[6:9])  # (coef is finite: checked above)
    except np.linalg.LinAlgError:
        return None
    mean_f2 = sum_wf2 / sum_w
    level = mean_f2 + centre_n @ q @ centre_n - (coef[9] if varying else 0.0)
    if not level > 0.0:
        return None
    try:
        upper = dense.cholesky(q * (mean_f2 / level), upper=True)
    except np.linalg.LinAlgError:
        return None
    return upper * (f0 / scale), centre + scale * centre_n


def _contiguous(work: NDArray[np.float64], left: int) -> NDArray[np.float64]:
    """Return ``work`` for a whole block, else a fresh contiguous (3, left) array.

    (A view of part of ``work`` is strided: numpy's reductions and BLAS would take its
    elements in another order.)
    """
    return work if left >= work.shape[1] else np.empty((3, left))


def _per_sample(field, n: int) -> NDArray[np.float64]:
    """Return ``field`` as an (n,) float array (a read-only broadcast of a scalar)."""
    if isinstance(field, np.ndarray) and field.shape == (n,) and field.dtype == np.float64:
        return field
    return np.broadcast_to(np.asarray(field, dtype=float), (n,))


def robust_ellipsoid_start(raw: NDArray[np.float64], field: NDArray[np.float64],
                           weights: Optional[NDArray[np.float64]], start):
    """Return (start or None, kept): an ellipsoid start a few wrong moduli cannot spoil.

    The quadric fit is linear in F^2, so one sample whose reference says 500 uT among 50 uT
    ones can leave it not positive definite or far off. Without a start, the median modulus
    stands in for every reference (also when that start is much tighter than the plain one:
    wrong moduli pull the quadric's scale to a compromise); then samples whose relative
    modulus residual is beyond ``REJECT_K`` robust scales are left out of the start and it
    is fit again (at most three times). On clean data nothing is beyond and the start is the
    plain one. ``kept`` marks the samples the start was fit on.
    """
    return _robust_start(np.ascontiguousarray(raw.T), field, weights, start)[:2]


def _relative_error(raw_t, candidate, field):
    """Return (|M (raw - b)| / F - 1, M (raw - b) as (3, N) rows) of a start (M, b)."""
    calibrated = rows_calibrated(raw_t, *candidate)
    e = np.einsum('ij,ij->j', calibrated, calibrated)
    np.sqrt(e, out=e)
    e /= field
    e -= 1.0
    return e, calibrated


def _robust_start(raw_t, field, weights, start):
    """Return (start, kept, M (raw - b) rows of that start or None): see robust_ellipsoid_start.

    ``raw_t`` is raw as (3, N) rows; the calibrated rows are returned so that the caller's
    direction balance does not compute them again.
    """
    raw = raw_t.T
    field = _per_sample(field, raw.shape[0])

    def spread(candidate):
        return robust_scale(_relative_error(raw_t, candidate, field)[0])

    if field.max() > field.min():          # np.ptp(field) > 0
        # wrong moduli pull the plain quadric's scale to a compromise of both groups
        median = ellipsoid_start(raw, float(np.median(field)), weights)
        if start is None or (median is not None and spread(median) < 0.5 * spread(start)):
            start = median
    keep = np.ones(raw.shape[0], dtype=bool)
    calibrated = None
    for _ in range(REJUDGE_MAX):
        if start is None:
            return None, keep, None
        e, calibrated = _relative_error(raw_t, start, field)
        np.abs(e, out=e)
        all_kept = bool(keep.all())
        if all_kept and inside_cut(e, REJECT_K, 1e-12):
            break                          # nothing beyond the cut (decided by counting)
        # robust_scale of e (already absolute values) from a copy it may partition
        out = e > REJECT_K * max(robust_scale_abs(e.copy() if all_kept else e[keep]), 1e-12)
        if not out.any() if all_kept else np.array_equal(~out, keep):
            break
        if np.count_nonzero(~out) < 10:
            break
        keep = ~out
        again = ellipsoid_start(raw[keep], field[keep],
                                None if weights is None else weights[keep])
        if again is None:
            break
        start, calibrated = again, None
    return start, keep, calibrated


def _rough_start(raw, field_value):
    """Return a diagonal (M, b) from the readings' extremes: the start without an ellipsoid."""
    top, bottom = raw.max(axis=0), raw.min(axis=0)
    half = (top - bottom) / 2.0
    half = np.maximum(half, 1e-3 * max(float(half.max()), 1e-300))
    return np.diag(field_value / half), (top + bottom) / 2.0


def _scalar_index():
    """Return the indices of the scalar fit's nine parameters among linear12's twelve."""
    return _SCALAR_INDEX


_SCALAR_INDEX = np.array(list(UPPER_INDEX) + [9, 10, 11], dtype=np.intp)
_SCALAR_INDEX.flags.writeable = False


#: Largest N for which the scalar fit stores its (9, N) Jacobian (beyond: block operator).
_STORED_JACOBIAN_MAX = 32768


def fit_scalar(ctx: FitContext) -> Estimate:
    """Fit linear12 (M upper triangular) to the modulus ``ctx.field`` [T]."""
    d = ctx.data
    raw, field = d.raw, ctx.field
    rel = None if d.raw_std is None else ctx.rel
    raw_t = ctx.raw_rows()
    ones_rel = d.raw_std is None           # rel is all ones: products with it are exact
    names = SCALAR_LINEAR_NAMES
    base = None
    weights0 = None if d.raw_std is None else 1.0 / rel ** 2
    start = ellipsoid_start(raw, field, weights0, rows=raw_t)
    if ctx.robust:
        start, kept, at_start = _robust_start(raw_t, field, weights0, start)
    stored = d.n_samples <= _STORED_JACOBIAN_MAX
    # the start's (M, b), M (raw - b) rows and their direction cells, kept (small N) for the
    # result when the solver ends where it started
    at_first = None
    if start is not None and ctx.robust:
        rows0 = rows_calibrated(raw_t, *start) if at_start is None else at_start
        balance, cells0, capped = balance_cells(rows0.T)
        at_start = None
        if capped:                         # some weight below one
            start = ellipsoid_start(raw, field, balance * kept * (1.0 if weights0 is None
                                                                  else weights0),
                                    rows=raw_t) or start
            base = balance_weights(rows_calibrated(raw_t, *start).T)
        elif stored:
            at_first = (start, rows0, cells0)
        balance = rows0 = cells0 = None
    if start is None:
        matrix0, offset0 = _rough_start(raw, ctx.field_value)
    else:
        matrix0, offset0 = start
    index = _scalar_index()
    m0 = linear_parameters(matrix0, offset0, names)
    scales = obs.linear_scales(matrix0, ctx.field_value, index)
    rotations = ['rotation about x', 'rotation about y', 'rotation about z']
    # observability at the start, on at most ~20000 samples (geometry, not precision)
    step = max(1, d.n_samples // 20000)
    buffer = scratch('scalar jacobian', (9, d.n_samples)) if stored else None
    first: dict = {}
    if step == 1 and stored:
        # the solver's first evaluation, at the same point: computed once, used twice
        r0, j0, g0 = scalar_linear_residual(m0, raw_t, field, True, transposed=True,
                                            out=buffer)
        first[m0.tobytes()] = (r0, j0, g0)
    else:
        _, j0, g0 = scalar_linear_residual(m0, raw_t[:, ::step], field[::step],
                                           transposed=True)
    if ctx.reference_std_T is not None:
        first.clear()                      # the solver's residual folds in the reference
        g0 = ctx.modulus_gain(g0, slice(None, None, step))
    w0 = (1.0 if base is None else base[::step]) / (g0 if ones_rel else rel[::step] * g0) ** 2
    if np.shape(w0) != g0.shape:
        w0 = np.broadcast_to(w0, g0.shape)
    # the gate: a Fisher information equal up to rounding decides when the start is clearly
    # determined; else the eigen-analysis of the normalized information itself
    gate = obs.gate_fisher(j0, w0, scales, ctx.field_value)
    if ctx.prior:
        gate = gate + ctx.prior_information(names)
    if start is not None and obs.clearly_determined(gate, ctx.rcond):
        null = np.empty((len(names), 0))   # the eigen-analysis would find no direction
    else:
        fisher = obs.normalized_fisher(j0, w0, scales, ctx.field_value)
        if ctx.prior:
            fisher = fisher + ctx.prior_information(names)
        _, _, null, condition = obs.eigen_analysis(fisher, ctx.rcond)
    gate = w0 = None
    if null.shape[1] or start is None:
        undetermined = obs.name_null_space(
            null, obs.linear12_candidates(matrix0, scales, index)) if null.shape[1] else []
        message = (obs.undetermined_message(undetermined, raw - offset0) if undetermined else
                   'the ellipsoid fit is not positive definite: the readings do not lie on '
                   'an ellipsoid around the offset')
        return failed(ctx, names, STATUS_UNDETERMINED, message,
                      rotations + undetermined, condition=condition)
    prior_mean, prior_weight = ctx.prior_arrays(names)
    if d.n_samples > _STORED_JACOBIAN_MAX and ctx.reference_std_T is None:
        # large N: one sweep gives the residual, the gain and the normal equations at
        # unit-noise weights; the solver's trial point, once accepted, is not evaluated again
        unit_base = 1.0 if base is None else base
        unit_rel = 1.0 if d.raw_std is None else rel
        last: dict = {}

        def residual(m, jac):
            key = np.asarray(m, dtype=float).tobytes()
            if key not in last:
                last.clear()
                last[key] = scalar_linear_normal(m, raw_t, field, unit_base, unit_rel)
            r, g, hessian, grad = last[key]
            if not jac:
                return r, None, g
            finite = dense.all_finite(g) and dense.all_finite(np.asarray(m, dtype=float))
            return r, BlockScalarJacobian(m, raw_t, field, finite, (hessian, grad)), g
    elif d.n_samples > _STORED_JACOBIAN_MAX:
        # large N: the Jacobian is evaluated block by block into the normal equations
        def residual(m, jac):
            r, _, g = scalar_linear_residual(m, raw_t, field, False, transposed=True)
            if not jac:
                return r, None, g
            finite = dense.all_finite(g) and dense.all_finite(np.asarray(m, dtype=float))
            return r, BlockScalarJacobian(m, raw_t, field, finite), g
    else:
        # a trial point is evaluated with its Jacobian, into the buffer the solver does not
        # hold, so that its acceptance (the same point asked again) costs no evaluation
        buffers, held, trial = [buffer, None], [0], {}

        def residual(m, jac):
            key = np.asarray(m, dtype=float).tobytes()
            if first:
                cached = first.popitem()   # valid once: later evaluations reuse the buffer
                if jac and cached[0] == key:
                    return cached[1]
            if trial:
                cached_key, (cached, index) = trial.popitem()
                if jac and cached_key == key:
                    held[0] = index        # that buffer now holds the solver's Jacobian
                    return cached
            index = held[0] if jac else 1 - held[0]
            if buffers[index] is None:
                buffers[index] = scratch('scalar jacobian trial', (9, d.n_samples))
            out = scalar_linear_residual(m, raw_t, field, True, transposed=True,
                                         out=buffers[index])
            if not jac:
                trial[key] = (out, index)
            return out
    outcome = robust_gauss_newton(
        ctx.with_reference_noise(residual), m0,
        relative_std=None if d.raw_std is None else rel, noise_std=ctx.absolute_noise,
        base_weights=base, robust=ctx.robust, prior_mean=prior_mean,
        prior_weight=prior_weight, max_iterations=ctx.max_iterations,
        tolerance=ctx.tolerance, noise_floor=ctx.lazy_rounding_floor())
    # the Jacobian (9 N numbers, the largest array of the fit) is not needed any more
    residual = buffer = buffers = j0 = first = None
    outcome.jac = outcome.normalized = None
    m = outcome.m
    matrix, offset = linear_from_parameters(m, names)
    flip = np.sign(np.diag(matrix))
    flip[flip == 0] = 1.0
    if (flip == 1.0).all():                # a positive diagonal: nothing to flip
        m = np.array(m, dtype=float)
        cov, fisher_unit = outcome.covariance, outcome.fisher_unit
    else:
        matrix = flip[:, None] * matrix
        m = linear_parameters(matrix, offset, names)
        sign = np.concatenate([[flip[0]] * 3 + [flip[1]] * 2 + [flip[2]], np.ones(3)])
        flip2 = np.outer(sign, sign)
        cov = None if outcome.covariance is None else outcome.covariance * flip2
        fisher_unit = outcome.fisher_unit * flip2
    accepted = (np.ones(d.n_samples, dtype=bool) if outcome.unit_weights
                else outcome.weights > 0.0)
    scales = obs.linear_scales(matrix, ctx.field_value, index)
    unit_sq = outcome.gain * outcome.gain if ones_rel else (rel * outcome.gain) ** 2
    np.divide(accepted, unit_sq, out=unit_sq)  # accepted / (rel g)^2, in place
    unit_sum = float(unit_sq.sum())
    unit_sq = None
    fisher = fisher_unit * np.outer(scales, scales) / ctx.field_value ** 2 / unit_sum
    if ctx.prior:
        fisher = fisher + ctx.prior_information(names)
    _, _, null, condition = obs.eigen_analysis(fisher, ctx.rcond)
    undetermined = obs.name_null_space(
        null, obs.linear12_candidates(matrix, scales, index)) if null.shape[1] else []
    noise = ctx.absolute_noise if ctx.absolute_noise is not None else outcome.sigma
    if (cov is not None and prior_weight is None and base is None and ctx.absolute_noise is None
            and (outcome.unit_weights or np.all(outcome.weights == 1.0))):
        # Unit weights at the estimated noise: the sandwich collapses to the inverse of the
        # Fisher information the bound inverts, so the bound is the covariance's diagonal.
        crlb = std_of(cov, 9)
    else:
        crlb = crlb_from_info(fisher_unit / noise ** 2, prior_weight)
    cov_frac = None
    if (at_first is not None and np.array_equal(matrix, at_first[0][0])
            and np.array_equal(offset, at_first[0][1])):
        calibrated = at_first[1].T         # the same (M, b): the same rows and cells
        if d.reference_vector is None:
            cov_frac = cell_coverage(at_first[2])
    else:
        calibrated = rows_calibrated(raw_t, matrix, offset).T
    at_first = None
    raw_t = None                           # the transposed copy of raw is not needed any more
    ctx.cache.pop('rows', None)
    success = outcome.converged and not undetermined
    message = outcome.message if not undetermined else obs.undetermined_message(
        undetermined, calibrated)
    if success:
        message += '; M upper triangular (rotation not observable from the modulus)'
    return Estimate(success=success,
                    status=outcome.status if not undetermined else STATUS_UNDETERMINED,
                    message=message, model='linear12', names=list(names), params=m, cov=cov,
                    crlb=crlb, matrix=matrix, offset=offset, accepted=accepted,
                    calibrated=calibrated, directions=d.reference_vector, vector=False,
                    sigma_raw=noise, gain=outcome.gain, iterations=outcome.iterations,
                    converged=outcome.converged, condition=condition,
                    unobservable=rotations + undetermined, coverage=cov_frac)


def rows_calibrated(raw_t, matrix, offset) -> NDArray[np.float64]:
    """Return M (raw - b) as a (3, N) array from raw as (3, N) rows (fast for large N).

    In blocks of columns beyond :data:`_QUADRIC_BLOCK` samples (each column is its own
    3-term product, so the blocking does not change the values).
    """
    n = raw_t.shape[1]
    if n <= _QUADRIC_BLOCK:
        return matrix @ (raw_t - offset[:, None])
    out = np.empty((3, n))
    work = np.empty((3, _QUADRIC_BLOCK))   # (no fresh memory pages per block)
    for lo in range(0, n, _QUADRIC_BLOCK):
        hi = min(lo + _QUADRIC_BLOCK, n)
        np.matmul(matrix, np.subtract(raw_t[:, lo:hi], offset[:, None],
                                      out=_contiguous(work, hi - lo)), out=out[:, lo:hi])
    return out
