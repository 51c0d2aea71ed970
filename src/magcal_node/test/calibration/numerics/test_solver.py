"""Tests of the robust Gauss-Newton solver (calibration/numerics/solver.py, seed eq. 9-11)."""

from __future__ import annotations

import numpy as np
import pytest

from magcal_node.calibration.numerics.solver import (NORMAL_BLOCK, pinv_scaled,
                                                     robust_gauss_newton, STATUS_CONVERGED,
                                                     STATUS_MAX_ITERATIONS, STATUS_NOT_FINITE,
                                                     STATUS_SINGULAR, weighted_normal)

NOISE_T = 1e-9


def _linear_problem(rng, n=2000, outliers=0):
    """Return (design (n, 3) [T per unit], truth, data [T]): d = A m + noise, some spiked."""
    design = 50e-6 * rng.standard_normal((n, 3))
    truth = np.array([1.002, -0.003, 0.5])
    data = design @ truth + NOISE_T * rng.standard_normal(n)
    if outliers:
        data[:outliers] += 300 * NOISE_T * rng.choice([-1.0, 1.0], outliers)
    return design, truth, data


def _residual(design, data):
    """Residuals model minus data, the constant Jacobian and unit gains."""
    gain = np.ones(data.size)

    def fun(m, want_jacobian):
        return design @ m - data, (design if want_jacobian else None), gain
    return fun


def test_a_linear_problem_converges_to_least_squares_with_its_covariance():
    rng = np.random.default_rng(3)
    design, _, data = _linear_problem(rng)
    out = robust_gauss_newton(_residual(design, data), np.zeros(3), robust=False,
                              noise_std=NOISE_T)
    assert out.status == STATUS_CONVERGED and out.converged and out.message == 'converged'
    expected = np.linalg.lstsq(design, data, rcond=None)[0]
    np.testing.assert_allclose(out.m, expected, rtol=1e-9, atol=0)
    # sigma: rms of the residuals with 3 degrees of freedom removed, near the true noise.
    resid = design @ out.m - data
    assert out.sigma == pytest.approx(np.sqrt(resid @ resid / (data.size - 3)), rel=1e-9)
    assert out.sigma == pytest.approx(NOISE_T, rel=5 / np.sqrt(2 * data.size))
    # The covariance is sigma^2 (A^T A)^-1 with the estimated sigma.
    np.testing.assert_allclose(out.covariance,
                               out.sigma ** 2 * np.linalg.inv(design.T @ design), rtol=1e-8)
    np.testing.assert_array_equal(out.weights, 1.0)


def test_the_estimate_lies_within_four_sigma_of_the_truth():
    rng = np.random.default_rng(8)
    design, truth, data = _linear_problem(rng)
    out = robust_gauss_newton(_residual(design, data), np.zeros(3))
    sigma = np.sqrt(np.diag(out.covariance))
    assert np.all(np.abs(out.m - truth) < 4 * sigma), (out.m - truth) / sigma


def test_robust_weighting_rejects_spikes_that_pull_a_plain_fit_away():
    rng = np.random.default_rng(11)
    design, truth, data = _linear_problem(rng, outliers=60)
    fun = _residual(design, data)
    robust = robust_gauss_newton(fun, np.zeros(3), robust=True)
    plain = robust_gauss_newton(fun, np.zeros(3), robust=False)
    sigma = np.sqrt(np.diag(robust.covariance))
    assert np.all(np.abs(robust.m - truth) < 4 * sigma)
    assert np.any(np.abs(plain.m - truth) > 10 * sigma)
    # Every spike (300 sigma) is beyond the cut; no clean sample is.
    assert np.all(robust.weights[:60] == 0.0)
    assert np.count_nonzero(robust.weights[60:] == 0.0) == 0
    assert robust.sigma == pytest.approx(NOISE_T, rel=0.1)
    assert robust.scale == pytest.approx(1.0, rel=0.1)


def test_the_prior_pulls_towards_its_mean_as_the_cost_minimizer_does():
    # The minimizer of |A m - d|^2 / s^2 + (m - m_p)^T W_p (m - m_p) in closed form: the
    # sign of eq. 10's prior term is the minimizer's (not the seed's printed plus).
    rng = np.random.default_rng(13)
    design, _, data = _linear_problem(rng, n=50)
    prior_mean = np.array([1.0, 0.0, 0.49])
    prior_weight = np.array([0.0, 1e6, 1e8]) / NOISE_T ** 2 * 1e-12
    out = robust_gauss_newton(_residual(design, data), np.zeros(3), robust=False,
                              noise_std=NOISE_T, prior_mean=prior_mean,
                              prior_weight=prior_weight, tolerance=1e-9)
    normal = design.T @ design / NOISE_T ** 2 + np.diag(prior_weight)
    expected = np.linalg.solve(normal, design.T @ data / NOISE_T ** 2
                               + prior_weight * prior_mean)
    np.testing.assert_allclose(out.m, expected, rtol=1e-9, atol=1e-15)
    free = robust_gauss_newton(_residual(design, data), np.zeros(3), robust=False,
                               noise_std=NOISE_T)
    assert abs(out.m[2] - prior_mean[2]) < abs(free.m[2] - prior_mean[2])


def test_a_nonlinear_model_converges_from_a_rough_start():
    # d = a exp(-t / tau): a field decaying with a time constant [T, s].
    rng = np.random.default_rng(21)
    t = np.linspace(0.0, 10.0, 400)
    truth = np.array([40e-6, 3.0])
    data = truth[0] * np.exp(-t / truth[1]) + 2e-9 * rng.standard_normal(t.size)
    gain = np.ones(t.size)

    def fun(m, want_jacobian):
        e = np.exp(-t / m[1])
        jac = np.stack([e, m[0] * e * t / m[1] ** 2], axis=1) if want_jacobian else None
        return m[0] * e - data, jac, gain

    out = robust_gauss_newton(fun, np.array([30e-6, 2.0]), noise_std=2e-9)
    assert out.converged and out.iterations > 1
    sigma = np.sqrt(np.diag(out.covariance))
    assert np.all(np.abs(out.m - truth) < 4 * sigma)
    one_step = robust_gauss_newton(fun, np.array([30e-6, 2.0]), noise_std=2e-9,
                                   max_iterations=1)
    assert one_step.status == STATUS_MAX_ITERATIONS and not one_step.converged
    assert one_step.covariance is None


def test_a_parameter_the_residuals_ignore_is_singular_without_covariance():
    rng = np.random.default_rng(2)
    design, _, data = _linear_problem(rng, n=100)
    design[:, 1] = 0.0
    out = robust_gauss_newton(_residual(design, data), np.zeros(3))
    assert out.status == STATUS_SINGULAR and not out.converged
    assert out.message == 'normal equations are singular'
    assert out.covariance is None


def test_non_finite_residuals_stop_the_iteration():
    rng = np.random.default_rng(4)
    design, _, data = _linear_problem(rng, n=100)
    data[7] = np.nan
    out = robust_gauss_newton(_residual(design, data), np.zeros(3))
    assert out.status == STATUS_NOT_FINITE
    assert out.message == 'residuals became non-finite'
    assert out.covariance is None


def test_weighted_normal_in_blocks_equals_one_product():
    rng = np.random.default_rng(6)
    n = 2 * NORMAL_BLOCK + 17
    jac = rng.standard_normal((n, 4))
    w = rng.uniform(0.0, 2.0, n)
    r = rng.standard_normal(n)
    hessian, grad = weighted_normal(jac, w, r)
    np.testing.assert_allclose(hessian, (jac * w[:, None]).T @ jac, rtol=1e-12)
    np.testing.assert_allclose(grad, (jac * w[:, None]).T @ r, rtol=1e-10)
    small_h, small_g = weighted_normal(jac[:100], w[:100])
    np.testing.assert_allclose(small_h, (jac[:100] * w[:100, None]).T @ jac[:100], rtol=1e-14)
    assert small_g is None


def test_pinv_scaled_inverts_a_badly_scaled_matrix():
    # Parameters in tesla beside dimensionless ones: diagonal entries 1e18 apart.
    rng = np.random.default_rng(9)
    a = rng.standard_normal((3, 3))
    scale = np.diag([1e9, 1.0, 1e-9])
    matrix = scale @ (a @ a.T + 3 * np.eye(3)) @ scale
    inv = pinv_scaled(matrix)
    np.testing.assert_allclose(scale @ inv @ scale, np.linalg.inv(a @ a.T + 3 * np.eye(3)),
                               rtol=1e-10)


@pytest.mark.parametrize('matrix', [
    np.array([[1.0, 1.0], [1.0, 1.0]]),      # rank one
    np.array([[1.0, 0.0], [0.0, 0.0]]),      # a parameter without information
    np.array([[1.0, 0.0], [0.0, -2.0]]),     # not positive
])
def test_pinv_scaled_of_a_singular_matrix_is_none(matrix):
    assert pinv_scaled(matrix) is None
