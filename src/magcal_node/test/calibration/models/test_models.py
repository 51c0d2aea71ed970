"""Model Jacobians against finite differences, and the model conversions."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from magcal_node.calibration.models.geometry import nonorthogonality_matrix
from magcal_node.calibration.models.linear12 import (linear_parameters, SCALAR_LINEAR_NAMES,
                                                     scalar_linear_residual,
                                                     vector_forward_jacobian)
from magcal_node.calibration.models.orsted import (nonorthogonality_inverse, orsted_calibrate,
                                                   orsted_from_matrix,
                                                   orsted_full, orsted_matrix, ORSTED_NAMES,
                                                   orsted_scalar_residual,
                                                   orsted_sensitivity_offset,
                                                   orsted_vector_residual, OrstedInputs)

M24 = np.concatenate([[3e-7, -2e-7, 1.5e-7], [1.001, 0.998, 1.0005], [1e-3, -2e-3, 1.5e-3],
                      [5e-10, -3e-10, 2e-10], [1e-12, -2e-12, 5e-13], [2e-5, -1e-5, 1.5e-5],
                      [3e-5, 2.5e-5, -2e-5], [1e-9, -1e-9, 2e-9]])


def _inputs(n, rng):
    return OrstedInputs.from_columns(20 + 10 * rng.standard_normal(n),
                                     20 + 10 * rng.standard_normal(n),
                                     rng.uniform(0, 3600, n), 20.0, 20.0, 0.0)


def _numeric(func, x):
    """Central differences (second order) with a step of 1e-6 of each parameter."""
    step = np.maximum(np.abs(x), 1e-9) * 1e-6
    eye = np.eye(x.size)
    return np.stack([(func(x + step[k] * eye[k]) - func(x - step[k] * eye[k])) / (2 * step[k])
                     for k in range(x.size)], axis=-1)


class TestJacobians:
    """Analytic derivatives match central finite differences (1e-4 of each column's size)."""

    def test_scalar_linear(self, sphere_directions):
        raw = 50e-6 * sphere_directions[:20] + 1e-7
        p = linear_parameters(np.eye(3) + 1e-3 * np.triu(np.ones((3, 3))),
                              np.array([1e-7, -2e-7, 3e-7]), SCALAR_LINEAR_NAMES)
        _, jac, _ = scalar_linear_residual(p, raw, 50e-6)
        num = _numeric(lambda q: scalar_linear_residual(q, raw, 50e-6, False)[0], p)
        assert_allclose(jac, num, rtol=1e-4, atol=1e-4 * np.abs(jac).max())

    def test_orsted_scalar_and_vector(self, sphere_directions):
        rng = np.random.default_rng(3)
        field = 50e-6 * sphere_directions[:20]
        inputs = _inputs(20, rng)
        sens, off = orsted_sensitivity_offset(M24, inputs)
        raw = sens * (field @ nonorthogonality_matrix(M24[6:9]).T) + off
        names = list(ORSTED_NAMES)
        _, jac, _ = orsted_scalar_residual(M24, names, raw, 50e-6, inputs)
        num = _numeric(lambda q: orsted_scalar_residual(q, names, raw, 50e-6, inputs,
                                                        False)[0], M24)
        scale = np.abs(jac).max(axis=0)
        assert_allclose(jac / scale, num / scale, atol=1e-4)
        _, jac_v = orsted_vector_residual(M24, names, raw, field, inputs)
        num_v = _numeric(lambda q: orsted_vector_residual(q, names, raw, field, inputs,
                                                          False)[0].ravel(), M24)
        jac_v = jac_v.reshape(-1, 24)
        scale = np.abs(jac_v).max(axis=0)
        assert_allclose(jac_v / scale, num_v / scale, atol=1e-4)

    def test_vector_forward(self, sphere_directions):
        ref = 50e-6 * sphere_directions[:10]
        matrix = np.eye(3) + 1e-3 * np.arange(9).reshape(3, 3)
        jac = vector_forward_jacobian(matrix, ref).reshape(-1, 12)

        def forward(p):
            return (ref @ np.linalg.inv(p[:9].reshape(3, 3)).T + p[9:]).ravel()
        num = _numeric(forward, np.concatenate([matrix.ravel(), np.zeros(3)]))
        assert_allclose(jac, num, rtol=1e-4, atol=1e-6 * np.abs(jac).max())


class TestConversions:
    """Ørsted forward/inverse consistency and the gauge conversion of a linear fit."""

    def test_orsted_inverse_recovers_field(self, sphere_directions):
        rng = np.random.default_rng(4)
        field = 50e-6 * sphere_directions
        inputs = _inputs(len(field), rng)
        sens, off = orsted_sensitivity_offset(M24, inputs)
        raw = sens * (field @ nonorthogonality_matrix(M24[6:9]).T) + off
        assert_allclose(orsted_calibrate(M24, raw, inputs), field, atol=1e-18)

    def test_orsted_from_matrix_keeps_the_metric(self):
        static = orsted_full(M24[:9], ORSTED_NAMES[:9])
        matrix, offset = orsted_matrix(static)
        rotation = np.linalg.qr(np.random.default_rng(5).standard_normal((3, 3)))[0]
        back = orsted_from_matrix(rotation @ matrix, offset)
        assert_allclose(back, M24[:9], rtol=1e-10, atol=1e-15)


def test_the_nonorthogonality_inverse_is_nan_outside_the_models_domain():
    # inside: P^-1 itself; outside (sin^2 u2 + sin^2 u3 > 1, or = 1: a zero on P's diagonal,
    # or angles that are not numbers) no sensor has such axes, and the NaNs make a solver's
    # trial there non-finite instead of raising
    u = np.array([1e-3, -2e-3, 1.5e-3])
    assert_allclose(nonorthogonality_inverse(u) @ nonorthogonality_matrix(u), np.eye(3),
                    atol=1e-15)
    for outside in ([0.0, 1.0, 1.0], [0.0, np.pi / 2, 0.0], [np.nan, 0.0, 0.0]):
        assert np.isnan(nonorthogonality_inverse(np.array(outside))).all()


def test_the_orsted_residual_at_angles_outside_the_domain_is_not_finite():
    # a Gauss-Newton trial point there: its cost is refused, the fit does not raise
    rng = np.random.default_rng(2)
    raw = rng.standard_normal((20, 3)) * 5e-5
    inputs = _inputs(20, rng)
    m24 = M24.copy()
    m24[7:9] = 1.0
    r, _, g = orsted_scalar_residual(m24, ORSTED_NAMES, raw, 5e-5, inputs, jacobian=False)
    assert np.isnan(r).all() and np.isnan(g).all()
