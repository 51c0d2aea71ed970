"""The speed-ups of issue 30's second round give the values of the code they replace.

Scratch buffers reused across blocks, a trial point evaluated with its Jacobian, blocked
residual figures and the solver's lean cost: each is checked against the plain computation
(bit for bit where the operations are the same, to rounding where only sums regroup).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.testing import assert_allclose

from magcal_node.calibration import fitting
from magcal_node.calibration.models.linear12 import (_scalar_linear_block, BlockScalarJacobian,
                                                     scalar_linear_normal, scalar_linear_residual)
from magcal_node.calibration.numerics import robust
from magcal_node.calibration.numerics.solver import robust_gauss_newton

FIELD = 50e-6
M0 = np.array([1.001, 0.0008, -0.0005, 0.9991, 0.0013, 1.0004, 320e-9, -180e-9, 95e-9])


def _rows(n: int, seed: int = 5) -> np.ndarray:
    """Return (3, n) raw rows [T] of n random directions at 50 uT with 1 nT noise."""
    rng = np.random.default_rng(seed)
    dirs = rng.standard_normal((n, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    raw = FIELD * dirs + M0[6:9] + 1e-9 * rng.standard_normal((n, 3))
    return np.ascontiguousarray(raw.T)


def test_block_in_scratch_equals_fresh_temporaries():
    rows = _rows(700)
    fresh = [np.empty(700), np.empty(700), np.empty((9, 700))]
    _scalar_linear_block(M0, rows, FIELD, *fresh)
    reused = [np.empty(700), np.empty(700), np.empty((9, 700))]
    work = np.full((10, 1024), np.nan)     # wider than the block, stale contents
    _scalar_linear_block(M0, rows, FIELD, *reused, work)
    for a, b in zip(fresh, reused):
        assert np.array_equal(a, b)


def test_residual_without_jacobian_has_the_jacobians_values():
    # a trial point is evaluated with its Jacobian: r and g must be those of a bare residual
    rows = _rows(5000)
    r0, _, g0 = scalar_linear_residual(M0, rows, FIELD, False, transposed=True)
    r1, jac, g1 = scalar_linear_residual(M0, rows, FIELD, True, transposed=True)
    assert np.array_equal(r0, r1) and np.array_equal(g0, g1)
    assert jac.shape == (5000, 9)


def test_sweep_equals_residual_and_block_normal():
    rows = _rows(40_000)
    r, g, hessian, grad = scalar_linear_normal(M0, rows, FIELD)
    r1, _, g1 = scalar_linear_residual(M0, rows, FIELD, False, transposed=True)
    assert np.array_equal(r, r1) and np.array_equal(g, g1)
    h2, v2 = BlockScalarJacobian(M0, rows, FIELD, True).normal(1.0 / g1 ** 2, r1)
    assert_allclose(hessian, h2, rtol=1e-12, atol=1e-12 * np.abs(h2).max())
    assert_allclose(grad, v2, rtol=1e-12, atol=1e-12 * np.abs(v2).max())


def _reference_cells(d: np.ndarray) -> np.ndarray:
    """Return the equal-area cells written out plainly (the definition, one expression)."""
    c = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    c = np.where(c == 0.0, 1.0, c)
    band = np.minimum(((np.clip(d[:, 2] / c, -1.0, 1.0) + 1.0) * 3.0).astype(np.intp), 5)
    sector = np.minimum(((np.arctan2(d[:, 1], d[:, 0]) + np.pi) * (4.0 / np.pi)).astype(
        np.intp), 7)
    return band * 8 + sector


def test_direction_cells_in_blocks_equal_the_definition():
    rng = np.random.default_rng(8)
    n = robust.CELL_BLOCK + 1000          # two blocks, the second partial
    d = rng.standard_normal((n, 3))
    d[:6] = [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [-1.0, -0.0, 0.0], [-1.0, 0.0, 1.0],
             [0.0, 0.0, -2.0], [0.0, -1.0, 0.0]]
    for layout in (d, np.ascontiguousarray(d.T).T):
        expected = _reference_cells(layout)
        assert np.array_equal(robust.direction_cells(layout), expected)
        modulus = np.sqrt(layout[:, 0] ** 2 + layout[:, 1] ** 2 + layout[:, 2] ** 2)
        assert np.array_equal(robust.direction_cells_of(layout, modulus), expected)
    assert robust.direction_cells(np.empty((0, 3))).shape == (0,)


def test_blocked_residual_figures_equal_the_whole_array_ones():
    cal = _rows(3 * fitting.FIGURE_BLOCK + 17).T * 1.0001
    f = np.full(cal.shape[0], FIELD)
    (r_all, e_all), cells_all = fitting._modulus_figures(cal, f, True)
    (r_blk, e_blk), cells_blk = fitting._modulus_sums(cal, f, True)
    assert np.array_equal(cells_all, cells_blk)
    assert math.isclose(r_all, r_blk, rel_tol=1e-13)
    assert math.isclose(e_all, e_blk, rel_tol=1e-13)


def test_lean_cost_gives_the_weighted_solution():
    # the fused sweep's path (cost sum z^2 / sigma^2, no weight array) against the same
    # normal equations through weights: the same iterations and parameters to rounding
    rows = _rows(50_000, seed=9)
    start = M0 * (1.0 + 2e-4)

    def fused(m, jac):
        r, g, hessian, grad = scalar_linear_normal(m, rows, FIELD)
        return r, BlockScalarJacobian(m, rows, FIELD, True, (hessian, grad)) if jac else None, g

    def weighted(m, jac):
        r, _, g = scalar_linear_residual(m, rows, FIELD, False, transposed=True)
        return r, BlockScalarJacobian(m, rows, FIELD, True) if jac else None, g

    lean = robust_gauss_newton(fused, start, robust=False)
    plain = robust_gauss_newton(weighted, start, robust=False)
    assert lean.converged and plain.converged and lean.unit_weights
    assert lean.iterations == plain.iterations
    assert_allclose(lean.m, plain.m, rtol=1e-12, atol=1e-12 * np.abs(plain.m).max())
    assert math.isclose(lean.sigma, plain.sigma, rel_tol=1e-12)
