"""fit: argument checks, undetermined geometry, dropped terms, priors, thin-shell baseline."""

from __future__ import annotations

import re

import numpy as np
from numpy.testing import assert_allclose
import pytest

from magcal_node.calibration import (
    CalibrationData, cramer_rao_bound, fit, InputDataError, METHODS, MODELS)
from magcal_node.calibration.estimators.thin_shell import EQ1_NAMES
from noisy_design import FIELD, NOISE, noisy_raw


class TestArguments:
    """Bad input raises InputDataError naming the argument."""

    @pytest.mark.parametrize('kwargs, match', [
        ({'model': 'quadratic'}, 'model must be one of'),
        ({'method': 'magic'}, 'method must be one of'),
        ({'noise_std': -1.0}, 'noise_std must be positive'),
        ({'field': 0.0}, 'field must be positive'),
        # sizes whose squares overflow: noise_std once raised OverflowError out of fit()
        ({'noise_std': 1e200}, 'noise_std must be positive and finite, from 1e-50'),
        ({'field': 1e200}, 'field must be positive and finite, from 1e-50'),
        ({'field': '50 furlongs'}, 'unknown unit'),
        ({'method': 'vector'}, "method 'vector' needs reference vectors"),
        ({'prior': {'M_zx': (0.0, 1.0)}}, "prior: 'M_zx' is not a parameter"),
        ({'prior': {'M_xx': (1.0, 0.0)}}, 'std > 0'),
    ])
    def test_bad_arguments(self, sphere_directions, linear_truth, kwargs, match):
        data = CalibrationData(noisy_raw(sphere_directions, linear_truth))
        kwargs.setdefault('field', FIELD)
        with pytest.raises(InputDataError, match=match):
            fit(data, **kwargs)

    @pytest.mark.parametrize('seed', [0, 2])
    def test_an_orsted_fit_of_readings_mostly_noise_fails_without_raising(self, seed):
        # its Gauss-Newton trials reached angles with no sensor axes (sqrt of a negative in
        # P): the triangular solve once raised ValueError out of fit()
        rng = np.random.default_rng(seed)
        d = rng.standard_normal((200, 3))
        d /= np.linalg.norm(d, axis=1)[:, None]
        rng.standard_normal((200, 3))      # (the draw of the case before it in the search)
        raw = FIELD * d + 40e-6 * rng.standard_normal((200, 3))
        temperature = np.full(200, 20.0)
        result = fit(CalibrationData(raw, temperature_sensor=temperature,
                                     temperature_electronics=temperature),
                     field=FIELD, model='orsted')
        assert not result.success and result.message

    def test_no_reference(self, sphere_directions, linear_truth):
        with pytest.raises(InputDataError, match='no reference'):
            fit(CalibrationData(noisy_raw(sphere_directions, linear_truth)))

    def test_too_few_samples(self, sphere_directions, linear_truth):
        data = CalibrationData(noisy_raw(sphere_directions[:9], linear_truth))
        with pytest.raises(InputDataError, match='too few samples: 9'):
            fit(data, field=FIELD)

    def test_public_tables(self):
        assert len(MODELS['linear12']) == 12 and len(MODELS['orsted']) == 24
        assert set(METHODS) >= {'auto', 'vector', 'scalar', 'thin_shell_bisection'}


class TestUndetermined:
    """Poor geometry gives success=False with the undetermined combination named."""

    def test_plane_vector(self, linear_truth):
        phi = np.linspace(0, 2 * np.pi, 60, endpoint=False)
        dirs = np.stack([np.cos(phi), np.sin(phi), 0 * phi], axis=1)
        data = CalibrationData(noisy_raw(dirs, linear_truth), reference_vector=FIELD * dirs)
        result = fit(data)
        assert not result.success
        assert 'response to a field along' in result.message and 'z' in result.message
        assert 'plane normal to' in result.message

    def test_plane_scalar(self, linear_truth):
        phi = np.linspace(0, 2 * np.pi, 60, endpoint=False)
        dirs = np.stack([np.cos(phi), np.sin(phi), 0 * phi], axis=1)
        result = fit(CalibrationData(noisy_raw(dirs, linear_truth)), field=FIELD)
        assert not result.success
        assert 'scale of axis z' in result.unobservable
        assert result.message.startswith('cannot determine')

    @pytest.mark.parametrize('method', ['vector', 'scalar'])
    def test_small_cap(self, fibonacci, linear_truth, method):
        dirs = fibonacci(4000)
        dirs = dirs[dirs[:, 2] > np.cos(np.radians(10))]
        data = CalibrationData(noisy_raw(dirs, linear_truth),
                               reference_vector=FIELD * dirs if method == 'vector' else None)
        result = fit(data, method=method, field=FIELD)
        assert not result.success
        assert re.search(r'cap of half-angle 1[0-2] deg around \+z', result.message)
        assert np.all(np.isnan(result.parameters))

    def test_scalar_names_rotations(self, sphere_directions, linear_truth):
        result = fit(CalibrationData(noisy_raw(sphere_directions, linear_truth)), field=FIELD)
        assert result.success
        assert result.unobservable == ['rotation about x', 'rotation about y',
                                       'rotation about z']

    def test_not_converged(self, sphere_directions, linear_truth):
        result = fit(CalibrationData(noisy_raw(sphere_directions, linear_truth)), field=FIELD,
                     max_iterations=1, tolerance=1e-30)
        assert not result.success and result.status == 0 and not result.converged


class TestOrstedTerms:
    """Terms the data cannot determine are dropped and named."""

    def test_constant_sensor_temperature_drops_ss(self, sphere_directions, linear_truth):
        n = len(sphere_directions)
        rng = np.random.default_rng(1)
        data = CalibrationData(noisy_raw(sphere_directions, linear_truth),
                               temperature_sensor=np.full(n, 25.0),
                               temperature_electronics=20 + 10 * rng.standard_normal(n))
        result = fit(data, model='orsted', field=FIELD)
        assert result.success and result.model == 'orsted'
        assert not any(name.startswith('SS') for name in result.parameter_names)
        assert 'bA_1' in result.parameter_names
        assert ('dropped temperature coefficient of S_2 (SS_2): sensor temperature does not '
                'vary') in result.warnings
        assert 'temperature coefficient of S_2 (SS_2)' in result.unobservable

    def test_no_columns_gives_orsted9(self, sphere_directions, linear_truth):
        result = fit(CalibrationData(noisy_raw(sphere_directions, linear_truth)), model='orsted',
                     field=FIELD)
        assert result.success and result.model == 'orsted9'
        assert len(result.parameter_names) == 9

    def test_auto_with_orsted_and_reference_vectors(self, sphere_directions, linear_truth):
        data = CalibrationData(noisy_raw(sphere_directions, linear_truth),
                               reference_vector=FIELD * sphere_directions)
        result = fit(data, model='orsted9')
        assert result.success and result.method == 'vector'


class TestExactData:
    """Noise-free data is a fit's best case, not a failure: residuals at rounding level."""

    @pytest.mark.parametrize('model,method,robust', [
        ('linear12', 'vector', True), ('linear12', 'vector', False),
        ('linear12', 'scalar', True), ('linear12', 'scalar', False),
        ('orsted9', 'orsted', True), ('orsted', 'orsted', True)])
    def test_exact_data_converges_to_the_truth(self, sphere_directions, linear_truth, model,
                                               method, robust):
        matrix, offset = linear_truth
        n = len(sphere_directions)
        reference = FIELD * sphere_directions
        raw = reference @ np.linalg.inv(matrix).T + offset
        extra = {}
        if model == 'orsted':
            # Temperatures that vary but, with no tempco in the truth, change nothing.
            extra = {'time': np.linspace(0.0, 3600.0, n),
                     'temperature_sensor': 20.0 + 5.0 * np.sin(np.arange(n)),
                     'temperature_electronics': 25.0 + 5.0 * np.cos(0.3 * np.arange(n))}
        if method == 'vector':
            data = CalibrationData(raw, reference_vector=reference)
        else:
            data = CalibrationData(raw, reference_scalar=np.full(n, FIELD), **extra)
        result = fit(data, model=model, method=method, robust=robust)
        assert result.success, result.message
        assert_allclose(result.offset, offset, rtol=0, atol=1e-16)
        calibrated = (raw - result.offset) @ result.matrix.T
        assert_allclose(np.linalg.norm(calibrated, axis=1), FIELD, rtol=1e-12)
        if method == 'vector':
            assert_allclose(result.matrix, matrix, rtol=0, atol=1e-12)


class TestPrior:
    """Eq. 10 with the corrected sign: a tight prior pulls the estimate onto m_p."""

    def test_prior_combines_with_data(self, sphere_directions, linear_truth):
        """A prior as tight as the data moves b_x half-way: the Gaussian posterior mean."""
        data = CalibrationData(noisy_raw(sphere_directions, linear_truth))
        free = fit(data, field=FIELD, noise_std=NOISE, robust=False)
        sigma_data = free.crlb_std[6]
        target = free.parameter('b_x') + 10 * sigma_data
        both = fit(data, field=FIELD, noise_std=NOISE, robust=False,
                   prior={'b_x': (target, sigma_data)})
        assert_allclose(both.parameter('b_x') - free.parameter('b_x'), 5 * sigma_data,
                        rtol=1e-3)
        assert_allclose(both.crlb_std[6], sigma_data / np.sqrt(2), rtol=1e-6)

    def test_weak_prior_changes_nothing(self, sphere_directions, linear_truth):
        data = CalibrationData(noisy_raw(sphere_directions, linear_truth))
        free = fit(data, field=FIELD, noise_std=NOISE)
        weak = fit(data, field=FIELD, noise_std=NOISE, prior={'b_x': (0.0, 1.0)})
        assert_allclose(weak.parameters, free.parameters, rtol=1e-9, atol=1e-15)


class TestThinShell:
    """The seed's F'SATI bisection reaches the Gauss-Newton optimum of eq. 2."""

    def test_sigma_within_one_percent_of_gauss_newton(self, sphere_directions, linear_truth):
        data = CalibrationData(noisy_raw(sphere_directions, linear_truth, rng_seed=11))
        gn = fit(data, field=FIELD)
        ts = fit(data, field=FIELD, method='thin_shell_bisection')
        assert ts.success, ts.message
        assert ts.sigma_eq2 <= 1.01 * gn.sigma_eq2
        assert ts.sigma_eq2 >= 0.99 * gn.sigma_eq2
        assert_allclose(np.linalg.norm(ts.calibrate(data.raw), axis=1),
                        np.linalg.norm(gn.calibrate(data.raw), axis=1), rtol=1e-5)
        assert ts.evaluations == 1 + ts.iterations * (12 * 32 * 3 + 1)
        assert 'rotation about z' in ts.unobservable

    def test_intervals_checked_and_escape_warned(self, sphere_directions, linear_truth):
        data = CalibrationData(noisy_raw(sphere_directions, linear_truth))
        with pytest.raises(InputDataError, match='unknown parameters'):
            fit(data, field=FIELD, method='thin_shell_bisection', intervals={'B_q': (0, 1)})
        narrow = {'A_x': (0.0, 1e-9)}
        result = fit(data, field=FIELD, method='thin_shell_bisection', intervals=narrow)
        assert any('outside the initial interval of A_x' in w for w in result.warnings)
        assert EQ1_NAMES[9] == 'A_x'


class TestUnits:
    """Tesla readings that look like microtesla get a warning."""

    def test_microtesla_read_as_tesla(self, sphere_directions, linear_truth):
        raw = noisy_raw(sphere_directions, linear_truth) * 1e6
        result = fit(CalibrationData(raw), field=FIELD)
        assert any('looks like uT' in w for w in result.warnings)
        assert_allclose(np.linalg.norm(result.calibrate(raw), axis=1), FIELD, rtol=1e-3)


class TestRoughEdges:
    """Reported and fixed: each test failed before its fix."""

    @staticmethod
    def _clean(rng_seed=11, n=300):
        rng = np.random.default_rng(rng_seed)
        ref = rng.normal(size=(n, 3))
        ref *= FIELD / np.linalg.norm(ref, axis=1)[:, None]
        forward = np.array([[1.01, 0.002, 0.0], [0.0, 0.99, -0.003], [0.001, 0.0, 1.02]])
        raw = ref @ forward.T + [1e-6, -2e-6, 5e-7] + rng.normal(scale=2e-9, size=ref.shape)
        return CalibrationData(raw, reference_vector=ref)

    @pytest.mark.parametrize('method', ['vector', 'scalar', 'orsted'])
    def test_on_clean_data_the_robust_fit_is_the_plain_fit(self, method):
        # Huber weights on the Gaussian tails moved the estimates by 0.09-0.16 sigma
        data = self._clean()
        robust, plain = fit(data, method=method), fit(data, method=method, robust=False)
        assert robust.success and plain.success and robust.n_rejected == 0
        assert np.all(np.abs(robust.parameters - plain.parameters) <= 1e-3 * plain.std)
        assert_allclose(robust.std, plain.std, rtol=1e-3)

    def test_the_bound_of_method_orsted_is_the_bound_of_the_model_fitted(self):
        data = self._clean()
        result = fit(data, method='orsted', noise_std=2e-9)
        assert result.model == 'orsted9'
        bound = cramer_rao_bound(data, 'linear12', 'orsted', result.parameters, 2e-9,
                                 parameter_names=result.parameter_names)
        assert_allclose(bound, result.crlb_std, rtol=1e-6)
        same = cramer_rao_bound(data, 'orsted', 'scalar', result.parameters, 2e-9,
                                parameter_names=result.parameter_names)
        assert_allclose(bound, same, rtol=0)

    def test_thin_shell_on_a_half_sphere_names_what_walked_away(self, fibonacci):
        rng = np.random.default_rng(1)
        directions = fibonacci(200)
        directions[:, 2] = np.abs(directions[:, 2])
        forward = np.diag([4.2, 0.78, 0.55]) @ np.array(
            [[0.6, 0.8, 0.0], [-0.8, 0.6, 0.0], [0.0, 0.0, 1.0]])
        raw = FIELD * directions @ forward.T + [3e-6, 135e-6, -107e-6]
        raw += rng.normal(scale=5e-12, size=raw.shape)
        result = fit(CalibrationData(raw), field=FIELD, method='thin_shell_bisection')
        assert not result.success
        match = re.search(r'sigma still falling after 100 passes: (.+?) (walked out of their '
                          r'initial intervals and were|were) still moving', result.message)
        assert match, result.message
        named = match.group(1).split(', ')
        assert named and set(named) <= set(EQ1_NAMES)
