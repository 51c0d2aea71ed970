"""Monte Carlo accuracy: rms parameter errors against the Cramér-Rao bound (seeded).

200 near-uniform directions at 50 uT, 1 nT white noise per raw axis, realistic truths.
"""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from magcal_node.calibration import CalibrationData, cramer_rao_bound, fit
from magcal_node.calibration.models.geometry import nonorthogonality_matrix
from magcal_node.calibration.models.linear12 import UPPER_INDEX
from magcal_node.calibration.models.orsted import (ORSTED_NAMES, orsted_sensitivity_offset,
                                                   OrstedInputs)

FIELD = 50e-6
NOISE = 1e-9
RUNS = 400


def _raw_from_field(field_vectors, matrix, offset):
    return field_vectors @ np.linalg.inv(matrix).T + offset


def _scalar_truth(matrix, offset):
    """Return the upper-triangular (QR gauge) parameters of (M, b)."""
    _, upper = np.linalg.qr(matrix)
    upper = np.sign(np.diag(upper))[:, None] * upper
    return np.concatenate([upper.ravel()[list(UPPER_INDEX)], offset])


def _mc(make_data, truth, runs, rng_seed, **kwargs):
    rng = np.random.default_rng(rng_seed)
    errors, ratios = [], []
    for _ in range(runs):
        result = fit(make_data(rng), **kwargs)
        assert result.success, result.message
        errors.append(result.parameters - truth)
        ratios.append(result.residual_rms / result.noise_floor)
    errors = np.array(errors)
    return np.sqrt(np.mean(errors ** 2, axis=0)), np.mean(errors, axis=0), np.mean(ratios)


class TestVectorLinear12:
    """Closed-form vector fit against reference vectors: efficient at the CRLB."""

    def test_rms_error_within_crlb(self, sphere_directions, linear_truth):
        matrix, offset = linear_truth
        ref = FIELD * sphere_directions
        clean = _raw_from_field(ref, matrix, offset)
        truth = np.concatenate([matrix.ravel(), offset])
        crlb = cramer_rao_bound(CalibrationData(clean, reference_vector=ref), 'linear12',
                                'vector', truth, NOISE)

        def make(rng):
            return CalibrationData(clean + NOISE * rng.standard_normal(clean.shape),
                                   reference_vector=ref)
        rms, _, floor_ratio = _mc(make, truth, RUNS, 1, noise_std=NOISE)
        ratio = rms / crlb
        assert np.all(ratio <= 1.1), ratio
        assert_allclose(floor_ratio, 1.0, atol=0.05)

    def test_robust_with_outliers(self, sphere_directions, linear_truth):
        matrix, offset = linear_truth
        ref = FIELD * sphere_directions
        clean = _raw_from_field(ref, matrix, offset)
        truth = np.concatenate([matrix.ravel(), offset])
        crlb = cramer_rao_bound(CalibrationData(clean, reference_vector=ref), 'linear12',
                                'vector', truth, NOISE)

        def make(rng):
            raw = clean + NOISE * rng.standard_normal(clean.shape)
            bad = rng.choice(len(raw), 4, replace=False)
            kick = rng.standard_normal((4, 3))
            raw[bad] += 200e-9 * kick / np.linalg.norm(kick, axis=1)[:, None]
            return CalibrationData(raw, reference_vector=ref)
        rms, _, _ = _mc(make, truth, 200, 2)
        assert np.all(rms / crlb <= 1.3), rms / crlb

    def test_crlb_matches_jacobian_of_inversion(self, sphere_directions, linear_truth):
        """The public bound equals the forward (A, c) bound mapped through M = A^-1."""
        matrix, offset = linear_truth
        ref = FIELD * sphere_directions
        clean = _raw_from_field(ref, matrix, offset)
        truth = np.concatenate([matrix.ravel(), offset])
        crlb = cramer_rao_bound(CalibrationData(clean, reference_vector=ref), 'linear12',
                                'vector', truth, NOISE)
        result = fit(CalibrationData(clean + 1e-15, reference_vector=ref), noise_std=NOISE)
        assert_allclose(result.crlb_std, crlb, rtol=1e-6)

    def test_bound_at_the_estimated_noise_is_the_crlb_at_that_noise(
            self, sphere_directions, linear_truth):
        """Without noise_std the reported bound is the CRLB at the noise the fit estimated.

        (With unit weights the fit reads it off the covariance; this holds it to the bound.)
        """
        matrix, offset = linear_truth
        ref = FIELD * sphere_directions
        rng = np.random.default_rng(11)
        raw = _raw_from_field(ref, matrix, offset) + NOISE * rng.standard_normal(ref.shape)
        for method, data, field in (
                ('vector', CalibrationData(raw, reference_vector=ref), None),
                ('scalar', CalibrationData(raw), FIELD)):
            result = fit(data, method=method, field=field)
            assert result.success and result.n_rejected == 0, result.message
            bound = cramer_rao_bound(data, 'linear12', method, result.parameters,
                                     result.noise_std, field=field)
            assert_allclose(result.crlb_std, bound, rtol=1e-6, err_msg=method)


class TestScalarLinear12:
    """Gauss-Newton on the modulus: the 9 parameters of the QR gauge at their CRLB."""

    def test_rms_error_within_crlb(self, sphere_directions, linear_truth):
        matrix, offset = linear_truth
        clean = _raw_from_field(FIELD * sphere_directions, matrix, offset)
        truth = _scalar_truth(matrix, offset)
        crlb = cramer_rao_bound(CalibrationData(clean), 'linear12', 'scalar', truth, NOISE,
                                field=FIELD)

        def make(rng):
            return CalibrationData(clean + NOISE * rng.standard_normal(clean.shape))
        rms, _, floor_ratio = _mc(make, truth, RUNS, 3, field=FIELD, noise_std=NOISE)
        ratio = rms / crlb
        assert np.all(ratio <= 1.1), ratio
        assert_allclose(floor_ratio, 1.0, atol=0.05)

    def test_robust_with_outliers(self, sphere_directions, linear_truth):
        matrix, offset = linear_truth
        clean = _raw_from_field(FIELD * sphere_directions, matrix, offset)
        truth = _scalar_truth(matrix, offset)
        crlb = cramer_rao_bound(CalibrationData(clean), 'linear12', 'scalar', truth, NOISE,
                                field=FIELD)

        def make(rng):
            raw = clean + NOISE * rng.standard_normal(clean.shape)
            bad = rng.choice(len(raw), 4, replace=False)
            kick = rng.standard_normal((4, 3))
            raw[bad] += 200e-9 * kick / np.linalg.norm(kick, axis=1)[:, None]
            return CalibrationData(raw)
        rms, _, _ = _mc(make, truth, 200, 4, field=FIELD)
        assert np.all(rms / crlb <= 1.3), rms / crlb


class TestScalarReferenceNoise:
    """A noisy scalar reference of stated std is weighed in and bounds the parameters."""

    def test_reported_bound_includes_the_reference_noise(self, sphere_directions,
                                                         linear_truth):
        matrix, offset = linear_truth
        clean = _raw_from_field(FIELD * sphere_directions, matrix, offset)
        truth = _scalar_truth(matrix, offset)
        n = len(clean)
        reference_noise = 3.0 * NOISE
        # A modulus residual carries both noises with gain ~1: its std is their quadrature.
        crlb = cramer_rao_bound(CalibrationData(clean), 'linear12', 'scalar', truth,
                                np.hypot(NOISE, reference_noise), field=FIELD)
        rng = np.random.default_rng(5)
        errors, bounds = [], []
        for _ in range(RUNS):
            data = CalibrationData(
                clean + NOISE * rng.standard_normal(clean.shape),
                reference_scalar=FIELD + reference_noise * rng.standard_normal(n),
                raw_std=np.full(n, NOISE), reference_std=np.full(n, reference_noise))
            result = fit(data, model='linear12', method='scalar')
            assert result.success, result.message
            errors.append(result.parameters - truth)
            bounds.append(result.crlb_std)
        rms = np.sqrt(np.mean(np.square(errors), axis=0))
        assert np.all(rms / crlb <= 1.1), rms / crlb
        assert_allclose(np.mean(bounds, axis=0), crlb, rtol=0.01)


class TestOrsted:
    """The 24-parameter Ørsted model with temperatures and time varying independently."""

    TRUTH = np.concatenate([
        [300e-9, -200e-9, 150e-9],            # b0 [T]
        [1 + 1e-3, 1 - 2e-3, 1 + 0.5e-3],     # S0
        [1e-3, -2e-3, 1.5e-3],                # u [rad]
        [0.5e-9, -0.3e-9, 0.2e-9],            # bA [T/degC]
        [1e-12, -2e-12, 0.5e-12],             # bt [T/s]
        [20e-6, -10e-6, 15e-6],               # SA [1/degC]
        [30e-6, 25e-6, -20e-6],               # SS [1/degC]
        [1e-9, -1e-9, 2e-9],                  # St [1/s]
    ])

    def _setup(self, directions):
        rng = np.random.default_rng(77)
        n = directions.shape[0]
        columns = dict(temperature_electronics=20 + 15 * rng.uniform(-1, 1, n),
                       temperature_sensor=20 + 15 * rng.uniform(-1, 1, n),
                       time=np.sort(rng.uniform(0, 3600, n)))
        inputs = OrstedInputs.from_columns(columns['temperature_electronics'],
                                           columns['temperature_sensor'], columns['time'],
                                           20.0, 20.0, columns['time'][0])
        sens, off = orsted_sensitivity_offset(self.TRUTH, inputs)
        field = FIELD * directions
        clean = sens * (field @ nonorthogonality_matrix(self.TRUTH[6:9]).T) + off
        return clean, field, columns

    def test_scalar_rms_error_within_crlb(self, sphere_directions):
        clean, _, columns = self._setup(sphere_directions)
        crlb = cramer_rao_bound(CalibrationData(clean, **columns), 'orsted', 'orsted',
                                self.TRUTH, NOISE, field=FIELD)

        def make(rng):
            return CalibrationData(clean + NOISE * rng.standard_normal(clean.shape),
                                   **columns)
        rms, _, floor_ratio = _mc(make, self.TRUTH, 300, 5, model='orsted', field=FIELD,
                                  noise_std=NOISE)
        ratio = rms / crlb
        assert np.all(ratio <= 1.2), dict(zip(ORSTED_NAMES, ratio))
        assert_allclose(floor_ratio, 1.0, atol=0.05)

    def test_vector_rms_error_within_crlb(self, sphere_directions):
        clean, field, columns = self._setup(sphere_directions)
        crlb = cramer_rao_bound(CalibrationData(clean, reference_vector=field, **columns),
                                'orsted', 'vector', self.TRUTH, NOISE)

        def make(rng):
            return CalibrationData(clean + NOISE * rng.standard_normal(clean.shape),
                                   reference_vector=field, **columns)
        rms, _, floor_ratio = _mc(make, self.TRUTH, 200, 6, model='orsted', noise_std=NOISE)
        ratio = rms / crlb
        assert np.all(ratio <= 1.2), dict(zip(ORSTED_NAMES, ratio))
        assert_allclose(floor_ratio, 1.0, atol=0.05)
