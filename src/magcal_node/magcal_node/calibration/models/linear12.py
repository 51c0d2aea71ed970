"""The linear12 model: parameter names, forward and inverse maps, Jacobians.

Common form of every model: ``calibrated = M (raw - b)`` [T]. Seed eq. 1 with B = M, A = -M b:
a full 3x3 matrix M and offset b. Parameters ``M_xx, M_xy, ..., M_zz`` (row-major) and
``b_x, b_y, b_z``. The scalar estimator, which cannot see rotations, fits M upper triangular
(``M_yx = M_zx = M_zy = 0``, positive diagonal: the QR gauge, in which the sensor's z axis is
the calibrated z axis and its y axis lies in the calibrated y-z plane).

Every function here is vectorized over samples (no Python loop over samples).
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from ..scratch import scratch
from .indexing import positions

AXES = ('x', 'y', 'z')

LINEAR12_NAMES: tuple[str, ...] = tuple(
    f'M_{a}{b}' for a in AXES for b in AXES) + tuple(f'b_{a}' for a in AXES)

#: Upper-triangular gauge of the scalar linear12 fit (indices into row-major M).
UPPER_INDEX = (0, 1, 2, 4, 5, 8)
SCALAR_LINEAR_NAMES: tuple[str, ...] = tuple(
    LINEAR12_NAMES[i] for i in UPPER_INDEX) + LINEAR12_NAMES[9:]


def linear_from_parameters(p: NDArray[np.float64], names: Sequence[str] = LINEAR12_NAMES
                           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (M, b) from parameter values with the given linear12 names (others zero)."""
    p = np.asarray(p, dtype=float)
    index = positions(tuple(names), LINEAR12_NAMES)
    if index is None or p.shape != (len(names),):
        full = dict(zip(names, p))
        values = np.array([full.get(n, 0.0) for n in LINEAR12_NAMES])
    else:                                  # the same values placed by a cached index
        values = np.zeros(12)
        values[index] = p
    return values[:9].reshape(3, 3), values[9:].copy()


def linear_parameters(matrix: NDArray[np.float64], offset: NDArray[np.float64],
                      names: Sequence[str] = LINEAR12_NAMES) -> NDArray[np.float64]:
    """Return the parameter vector of (M, b) in the order of ``names``."""
    values = np.concatenate([np.ravel(matrix), np.ravel(offset)])
    index = positions(tuple(names), LINEAR12_NAMES)
    if index is None:
        full = dict(zip(LINEAR12_NAMES, values))
        return np.array([full[n] for n in names])
    return values[index]


#: Samples per block of the vectorized residuals: the temporaries of one block (a few dozen
#: arrays of this length) stay in the CPU cache and in the allocator's reused memory.
BLOCK = 4096
#: Samples per block of the fused sweep (:func:`scalar_linear_normal`): fewer calls per sample.
SWEEP_BLOCK = 16384


def scalar_linear_residual(p: NDArray[np.float64], raw: NDArray[np.float64],
                           field: NDArray[np.float64] | float, jacobian: bool = True,
                           transposed: bool = False,
                           out: Optional[NDArray[np.float64]] = None):
    """Residual ``|M (raw - b)| - F`` [T] of the upper-triangular gauge and its derivatives.

    ``raw`` is (N, 3), or (3, N) with ``transposed=True`` (contiguous rows: the fast layout
    for large N). Returns ``(r, J, g)``: r (N,), J (N, 9) in the order of
    SCALAR_LINEAR_NAMES (a view of a (9, N) array, ``out`` if given; None unless
    ``jacobian``), and g (N,) = |M^T u|, the gain from raw noise to the residual.

    Evaluated in blocks of :data:`BLOCK` samples (element-wise, so the values do not depend
    on the blocking): the temporaries stay small whatever N.
    """
    rows = raw if transposed else raw.T
    m = np.asarray(p, dtype=float)
    n = rows.shape[1]
    jac = (np.empty((9, n)) if out is None else out) if jacobian else None
    modulus, g = np.empty(n), np.empty(n)
    work = scratch('residual work', (10, min(BLOCK, n)))
    field_arr = np.asarray(field, dtype=float)
    per_sample = field_arr.ndim > 0
    for lo in range(0, n, BLOCK):
        hi = min(lo + BLOCK, n)
        _scalar_linear_block(m, rows[:, lo:hi], field_arr[lo:hi] if per_sample else field_arr,
                             modulus[lo:hi], g[lo:hi],
                             None if jac is None else jac[:, lo:hi], work)
    return modulus, None if jac is None else jac.T, g


def _scalar_linear_block(m, rows, field, modulus, g, jac, work=None) -> None:
    """Fill modulus (the residual), g and, unless None, jac (9, B) for one block of rows.

    ``work``: scratch of (10, >= B) for every temporary (reused across blocks, it costs no
    fresh memory pages); the operations and their order are those of the plain expressions.
    """
    b = rows.shape[1]
    work = np.empty((10, b)) if work is None else work
    d, y, t = work[0:3, :b], work[3:6, :b], work[9, :b]
    rr = work[6:9, :b] if jac is None else jac[6:9]   # M^T u
    np.subtract(rows, m[6:9, None], out=d)
    (d0, d1, d2), (y0, y1, y2), (r0, r1, r2) = d, y, rr
    np.multiply(d0, m[0], out=y0)
    y0 += np.multiply(d1, m[1], out=t)
    y0 += np.multiply(d2, m[2], out=t)
    np.multiply(d1, m[3], out=y1)
    y1 += np.multiply(d2, m[4], out=t)
    np.multiply(d2, m[5], out=y2)
    np.multiply(y0, y0, out=modulus)
    modulus += np.multiply(y1, y1, out=t)
    modulus += np.multiply(y2, y2, out=t)
    np.sqrt(modulus, out=modulus)
    y *= np.divide(1.0, modulus, out=t)    # y now holds the unit direction u
    np.multiply(y0, m[0], out=r0)
    np.multiply(y0, m[1], out=r1)
    r1 += np.multiply(y1, m[3], out=t)
    np.multiply(y0, m[2], out=r2)
    r2 += np.multiply(y1, m[4], out=t)
    r2 += np.multiply(y2, m[5], out=t)
    np.multiply(r0, r0, out=g)
    g += np.multiply(r1, r1, out=t)
    g += np.multiply(r2, r2, out=t)
    np.sqrt(g, out=g)
    modulus -= field
    if jac is None:
        return
    np.multiply(y0, d, out=jac[0:3])
    np.multiply(y1, d[1:3], out=jac[3:5])
    np.multiply(y2, d2, out=jac[5])
    np.negative(rr, out=rr)


def scalar_linear_normal(p: NDArray[np.float64], rows: NDArray[np.float64],
                         field: NDArray[np.float64] | float,
                         base: NDArray[np.float64] | float = 1.0,
                         rel: NDArray[np.float64] | float = 1.0):
    """Return ``(r, g, J^T U J, J^T U r)`` of :func:`scalar_linear_residual` in one sweep.

    ``rows`` is raw as (3, N) rows; U is diagonal with the unit-noise weights
    ``base / (g rel)^2`` (the solver's weights at unit noise level and unit robust weights).
    Each block's Jacobian is formed and accumulated into the 9x9 normal equations while it
    is in the CPU cache, so one pass over the data gives the residual, the gain and both
    sums (the same values as a residual pass followed by :meth:`BlockScalarJacobian.normal`
    with those weights, up to the order of summation).
    """
    m = np.asarray(p, dtype=float)
    n = rows.shape[1]
    r, g = np.empty(n), np.empty(n)
    field_arr = np.asarray(field, dtype=float)
    base_arr, rel_arr = np.asarray(base, dtype=float), np.asarray(rel, dtype=float)
    unit_rel = rel_arr.ndim == 0 and float(rel_arr) == 1.0
    k = min(SWEEP_BLOCK, n)
    jac, jw_all = scratch('sweep jacobian', (9, k)), scratch('sweep weighted', (9, k))
    w, work = np.empty(k), scratch('residual work', (10, k))
    hessian, grad = np.zeros((9, 9)), np.zeros(9)
    for lo in range(0, n, SWEEP_BLOCK):
        hi = min(lo + SWEEP_BLOCK, n)
        k = hi - lo
        block = jac[:, :k]
        _scalar_linear_block(m, rows[:, lo:hi], field_arr[lo:hi] if field_arr.ndim
                             else field_arr, r[lo:hi], g[lo:hi], block, work)
        u = w[:k]
        np.square(g[lo:hi] if unit_rel else np.multiply(  # (a product with 1.0: the same)
            g[lo:hi], rel_arr[lo:hi] if rel_arr.ndim else rel_arr, out=u), out=u)
        np.divide(base_arr[lo:hi] if base_arr.ndim else base_arr, u, out=u)
        jw = np.multiply(block, u, out=jw_all[:, :k])
        hessian += jw @ block.T
        grad += jw @ r[lo:hi]
    return r, g, hessian, grad


class BlockScalarJacobian:
    """The (N, 9) Jacobian of :func:`scalar_linear_residual`, never stored whole.

    For large N: the normal equations ``J^T W J`` and ``J^T W r`` are accumulated block by
    block (:data:`BLOCK` samples), each block's Jacobian evaluated by the same element-wise
    code as :func:`scalar_linear_residual` (so its values are the same) while it is in the
    CPU cache. Memory: one block instead of 9 N numbers.
    """

    def __init__(self, p: NDArray[np.float64], rows: NDArray[np.float64],
                 field: NDArray[np.float64] | float, finite: bool,
                 unit_normal: Optional[tuple] = None) -> None:
        """Hold the parameters, the (3, N) raw rows and the field (scalar or (N,)).

        ``finite``: whether the Jacobian is finite, which the caller knows from the residual
        evaluation at the same point (J holds u d and M^T u: finite with finite
        parameters and raw readings exactly when the gain |M^T u| is). ``unit_normal``:
        ``(J^T U J, J^T U r)`` at unit-noise weights if already accumulated in the residual's
        sweep (:func:`scalar_linear_normal`), which the solver then uses instead of a pass.
        """
        self.m, self.rows = np.asarray(p, dtype=float), rows
        self.field = np.asarray(field, dtype=float)
        self.shape, self.finite, self.unit_normal = (rows.shape[1], 9), bool(finite), unit_normal

    def _blocks(self):
        n = self.shape[0]
        per_sample = self.field.ndim > 0
        jac = np.empty((9, min(BLOCK, n)))
        modulus, g = np.empty(jac.shape[1]), np.empty(jac.shape[1])
        work = np.empty((10, jac.shape[1]))
        for lo in range(0, n, BLOCK):
            hi = min(lo + BLOCK, n)
            k = hi - lo
            _scalar_linear_block(self.m, self.rows[:, lo:hi],
                                 self.field[lo:hi] if per_sample else self.field,
                                 modulus[:k], g[:k], jac[:, :k], work)
            yield lo, hi, jac[:, :k]

    def normal(self, weights: NDArray[np.float64], r: Optional[NDArray[np.float64]] = None):
        """Return ``(J^T W J, J^T W r)`` (the second None without ``r``)."""
        hessian = np.zeros((9, 9))
        grad = None if r is None else np.zeros(9)
        for lo, hi, jac in self._blocks():
            jw = jac * weights[lo:hi]
            hessian += jw @ jac.T
            if grad is not None:
                grad += jw @ r[lo:hi]
        return hessian, grad

    def take_rows(self, mask: NDArray[np.bool_]) -> NDArray[np.float64]:
        """Return the rows of J where ``mask`` is true, as a (k, 9) array.

        Evaluated on the selected samples only (element-wise: the same values as in the
        full Jacobian), so a few selected rows cost a few rows' work.
        """
        index = np.flatnonzero(mask)
        k = index.size
        jac = np.empty((9, k))
        field = self.field[index] if self.field.ndim > 0 else self.field
        for lo in range(0, k, BLOCK):
            hi = min(lo + BLOCK, k)
            _scalar_linear_block(self.m, self.rows[:, index[lo:hi]],
                                 field[lo:hi] if self.field.ndim > 0 else field,
                                 np.empty(hi - lo), np.empty(hi - lo), jac[:, lo:hi])
        return jac.T

    def all_finite(self) -> bool:
        """Return whether every element of J is finite (as told at construction)."""
        return self.finite


def full_linear_scalar_jacobian(matrix: NDArray[np.float64], offset: NDArray[np.float64],
                                raw: NDArray[np.float64]):
    """Jacobian of ``|M (raw - b)|`` with respect to all 12 linear12 parameters, and g."""
    d = raw - offset
    y = d @ matrix.T
    u = y / np.linalg.norm(y, axis=1)[:, None]
    grad_raw = u @ matrix
    jac = np.concatenate([(u[:, :, None] * d[:, None, :]).reshape(-1, 9), -grad_raw], axis=1)
    return jac, np.linalg.norm(grad_raw, axis=1)


def vector_forward_jacobian(matrix: NDArray[np.float64], reference: NDArray[np.float64]
                            ) -> NDArray[np.float64]:
    """Jacobian (N, 3, 12) of the forward model ``raw = M^-1 ref + b`` w.r.t. linear12.

    ``d raw / d M_jk = -A e_j (A ref)_k`` with A = M^-1.
    """
    a = linalg.inv(matrix)
    ar = reference @ a.T
    jac = np.empty((reference.shape[0], 3, 12))
    # d raw_l / d M_jk = -A_lj (A ref)_k
    jac[:, :, :9] = -(a[None, :, :, None] * ar[:, None, None, :]).reshape(-1, 3, 9)
    jac[:, :, 9:] = np.eye(3)
    return jac
