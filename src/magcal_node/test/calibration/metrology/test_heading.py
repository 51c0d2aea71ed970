"""The heading error a calibration leaves (calibration.heading), against its formula and MC."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from magcal_node.calibration import CalibrationData, fit, InputDataError
from magcal_node.calibration.metrology.heading import (fibonacci_sphere, heading_error_deg,
                                                       heading_noise_deg)
from magcal_node.calibration.models.linear12 import linear_parameters

FIELD = 50e-6
OFFSET = np.array([12e-6, -7e-6, 20e-6])
SOFT = np.array([[1.04, 0.02, -0.01], [0.02, 0.97, 0.015], [-0.01, 0.015, 1.01]])
NOISE = 60e-9


def _fit(rng, n=300):
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    field = FIELD * u
    raw = field @ SOFT.T + OFFSET + rng.normal(scale=NOISE, size=field.shape)
    return fit(CalibrationData(raw), method='scalar', field=FIELD)


def _offset_only(result, sigma_b: float):
    """Return the fit made exact (M = I, b = 0) with only an offset variance sigma_b^2."""
    names = list(result.parameter_names)
    cov = np.zeros((len(names), len(names)))
    for name in ('b_x', 'b_y', 'b_z'):
        cov[names.index(name), names.index(name)] = sigma_b ** 2
    return dataclasses.replace(result, matrix=np.eye(3), offset=np.zeros(3),
                               parameters=linear_parameters(np.eye(3), np.zeros(3), names),
                               covariance=cov)


def test_an_isotropic_offset_error_turns_the_heading_by_sigma_over_the_horizontal_field():
    result = _offset_only(_fit(np.random.default_rng(1)), 100e-9)
    for dip in (0.0, 60.0, 75.0):
        expected = math.degrees(100e-9 / (FIELD * math.cos(math.radians(dip))))
        assert heading_error_deg(result, FIELD, dip) == pytest.approx(expected, rel=1e-9)


def test_the_residual_rms_gives_the_scatter_of_one_reading():
    result = dataclasses.replace(_fit(np.random.default_rng(2)), residual_rms=50e-9)
    assert heading_noise_deg(result, FIELD, 60.0) == pytest.approx(
        math.degrees(50e-9 / (FIELD * 0.5)), rel=1e-12)


def test_no_heading_at_a_magnetic_pole():
    result = _fit(np.random.default_rng(3))
    with pytest.raises(InputDataError, match='pole'):
        heading_error_deg(result, FIELD, 90.0)


def _truth_gauge():
    """Return the true inverse model in the fit's gauge: M = Q' SOFT^-1 upper triangular."""
    q, upper = np.linalg.qr(np.linalg.inv(SOFT))
    return upper * np.sign(np.diag(upper))[:, None]


def test_the_predicted_heading_error_is_the_rms_of_the_calibrations_heading_errors():
    """Seeded Monte Carlo: refits of new data; heading errors over attitudes, vs the formula.

    The modulus fit's M is upper triangular (a rotation of the truth that no modulus sees);
    in that gauge the truth calibrates the raw reading of direction u to F u, so a fit's
    error there is e = M (raw - b) - F u. East is drawn uniformly about u (a random attitude
    with that field direction), and e . east / H is the heading error.
    """
    rng = np.random.default_rng(20261216)
    dip = 65.0
    h = FIELD * math.cos(math.radians(dip))
    u = fibonacci_sphere(200)
    raw_true = np.linalg.solve(_truth_gauge(), (FIELD * u).T).T + OFFSET
    ref = np.where(np.abs(u[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    a = np.cross(u, ref)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(u, a)
    errors, predicted = [], []
    for _ in range(80):
        result = _fit(rng)
        predicted.append(heading_error_deg(result, FIELD, dip, directions=200))
        e = result.calibrate(raw_true) - FIELD * u
        phi = rng.uniform(0.0, 2.0 * math.pi, size=(len(u), 1))
        east = np.cos(phi) * a + np.sin(phi) * b
        errors.append(np.degrees(np.einsum('ij,ij->i', e, east) / h))
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert rms == pytest.approx(float(np.sqrt(np.mean(np.square(predicted)))), rel=0.15)
