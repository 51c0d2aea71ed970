"""The correction shared by the corrector, the calibration node and ``magcal apply``.

The covariance it reports is checked against seeded Monte Carlo runs that push drawn
parameters, readings and temperatures through the models written out (``M (raw - b)``, eq. 6-7
of the seed) and a batched SVD for the polar rotation, not through the correction's
Jacobians; the field itself against the library's ``CalibrationResult.calibrate``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration import CalibrationData, fit
from magcal_node.calibration.models.frames import polar_split
from magcal_node.deploy.correction import Correction, CorrectionError

FIELD_T = 50e-6
DRAWS = 20000


def _directions(n: int, rng_seed: int) -> np.ndarray:
    v = np.random.default_rng(rng_seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def vector_fit(mount_deg: float = 0.0, rng_seed: int = 7, noise_T: float = 2e-9):
    """Return a vector fit of a simulated sensor turned ``mount_deg`` about z in the coil."""
    rng = np.random.default_rng(rng_seed)
    soft = np.array([[1.002, 0.0007, -0.0004], [0.0007, 0.9985, 0.0011],
                     [-0.0004, 0.0011, 1.0009]])
    mount = Rotation.from_euler('z', mount_deg, degrees=True).as_matrix()
    matrix = mount @ soft                     # raw (sensor) -> coil: M = R K
    offset = np.array([310e-9, -170e-9, 90e-9])
    reference = FIELD_T * _directions(200, rng_seed)
    raw = np.linalg.solve(matrix, reference.T).T + offset
    raw += rng.normal(scale=noise_T, size=raw.shape)
    result = fit(CalibrationData(raw=raw, reference_vector=reference, frame_id='mag0'),
                 model='linear12', method='vector')
    assert result.success, result.message
    return dataclasses.replace(result, reference_frame_id='coil'), matrix, offset


def _rotations(matrices: np.ndarray) -> np.ndarray:
    """Return the polar rotation factor U V^T of each (3, 3) matrix (its SVD, batched)."""
    u, _, vt = np.linalg.svd(matrices)
    return u @ vt


def _orsted_sensor_frame(draws, raw, d_time, d_sensor, d_electronics) -> np.ndarray:
    """Return R0^T B of each parameter draw (rows of ``draws``), from eq. 6-7 written out.

    B = P^-1 S^-1 (E - b) with eq. 7's S and b at the given deviations (degC, degC, s), and
    R0 the polar rotation of the reference-conditions matrix P^-1 S0^-1 (eq. 8's inverse).
    """
    b0, s0, u, b_a, b_t, s_a, s_s, s_t = np.moveaxis(draws.reshape(-1, 8, 3), 1, 0)
    sens = s0 + s_a * d_electronics[:, None] + s_s * d_sensor[:, None] + s_t * d_time
    offset = b0 + b_a * d_electronics[:, None] + b_t * d_time
    p_mat = np.zeros((len(draws), 3, 3))
    p_mat[:, 0, 0] = 1.0
    p_mat[:, 1, 0], p_mat[:, 1, 1] = -np.sin(u[:, 0]), np.cos(u[:, 0])
    p_mat[:, 2, 0], p_mat[:, 2, 1] = np.sin(u[:, 1]), np.sin(u[:, 2])
    p_mat[:, 2, 2] = np.sqrt(1.0 - np.sin(u[:, 1]) ** 2 - np.sin(u[:, 2]) ** 2)
    field = np.linalg.solve(p_mat, ((raw - offset) / sens)[:, :, None])[:, :, 0]
    p_inv = np.linalg.inv(p_mat)
    rotations = _rotations(p_inv / s0[:, None, :])
    return np.einsum('nba,nb->na', rotations, field)


def _sample_cov(y: np.ndarray) -> np.ndarray:
    d = y - y.mean(axis=0)
    return d.T @ d / (len(y) - 1)


def assert_cov_close(predicted: np.ndarray, sampled: np.ndarray, rtol: float = 0.1):
    """Each variance within rtol, and the whole matrix within rtol of its largest variance."""
    assert_allclose(np.diag(predicted), np.diag(sampled), rtol=rtol)
    scale = np.max(np.diag(sampled))
    assert np.max(np.abs(predicted - sampled)) <= rtol * scale


def test_reference_frame_is_the_fit_and_sensor_frame_is_k():
    result, _, _ = vector_fit(mount_deg=90.0)
    raw = 40e-6 * _directions(5, 3)
    reference = Correction(result, 'reference').correct(raw).field
    assert_allclose(reference, result.calibrate(raw), rtol=0, atol=1e-20)
    split = polar_split(result.matrix)
    sensor = Correction(result, 'sensor').correct(raw).field
    assert_allclose(sensor, (raw - result.offset) @ split.soft_iron.T, rtol=0, atol=1e-18)


def test_mounted_90_deg_about_z_sensor_keeps_its_axes_reference_gives_the_coil_field():
    result, _, offset = vector_fit(mount_deg=90.0)
    # The coil's field along its +x: the sensor, turned +90 deg about z, sees it along -y.
    raw = np.array([[0.0, -FIELD_T, 0.0]]) + offset
    sensor = Correction(result, 'sensor')
    reference = Correction(result, 'reference')
    assert sensor.frame_id == '' and reference.frame_id == 'coil'
    assert_allclose(sensor.correct(raw).field[0], [0.0, -FIELD_T, 0.0], atol=FIELD_T * 3e-3)
    assert_allclose(reference.correct(raw).field[0], [FIELD_T, 0.0, 0.0], atol=FIELD_T * 3e-3)


@pytest.mark.parametrize('frame', ['sensor', 'reference'])
def test_linear12_covariance_matches_a_monte_carlo_of_parameters_and_noise(frame):
    result, _, _ = vector_fit(mount_deg=30.0)
    raw = np.array([[31e-6, -22e-6, 29e-6]])
    sigma = np.diag([4e-21, 9e-21, 1e-21]) + 1e-21
    got = Correction(result, frame).correct(raw, sigma)
    rng = np.random.default_rng(5)
    draws = rng.multivariate_normal(result.parameters, result.covariance, size=DRAWS)
    noisy = rng.multivariate_normal(raw[0], sigma, size=DRAWS)
    matrices = draws[:, :9].reshape(-1, 3, 3)
    out = np.einsum('nab,nb->na', matrices, noisy - draws[:, 9:])
    if frame == 'sensor':
        out = np.einsum('nba,nb->na', _rotations(matrices), out)
    assert_cov_close(got.covariance[0], _sample_cov(out))
    # The parameter term alone is most of it here: a test of J P J^T, not only of M S M^T.
    alone = Correction(result, frame).correct(raw).covariance[0]
    assert np.trace(alone) > 0.3 * np.trace(got.covariance[0])


def test_scalar_fit_sensor_frame_applies_k_and_refuses_reference():
    rng = np.random.default_rng(3)
    _, matrix, offset = vector_fit()
    reference = FIELD_T * _directions(300, 9)
    noise = rng.normal(scale=2e-9, size=(300, 3))
    raw = np.linalg.solve(matrix, reference.T).T + offset + noise
    result = fit(CalibrationData(raw=raw, frame_id='mag0'), model='linear12',
                 method='scalar', field=FIELD_T)
    assert result.success, result.message
    with pytest.raises(CorrectionError, match='needs a vector fit'):
        Correction(dataclasses.replace(result, reference_frame_id='coil'), 'reference')
    got = Correction(result, 'sensor').correct(raw[:3]).field
    assert_allclose(got, (raw[:3] - result.offset) @ polar_split(result.matrix).soft_iron.T,
                    rtol=0, atol=1e-18)
    # The soft iron is the fit's, whatever the gauge: the same K as the vector fit's.
    assert_allclose(polar_split(result.matrix).soft_iron, polar_split(matrix).soft_iron,
                    atol=2e-4)


def test_orsted_applies_temperature_and_time_terms_like_the_library(orsted_calibration):
    result = orsted_calibration
    raw = np.array([[20e-6, -35e-6, 30e-6], [-40e-6, 10e-6, 25e-6]])
    time, t_s, t_a = np.array([4000.0, 9000.0]), np.array([31.0, 5.0]), np.array([40.0, 12.0])
    got = Correction(result, 'sensor').correct(raw, time_s=time, temperature_sensor_C=t_s,
                                               temperature_electronics_C=t_a).field
    rotation = polar_split(result.matrix).rotation
    want = result.calibrate(raw, time, t_s, t_a) @ rotation
    assert_allclose(got, want, rtol=0, atol=1e-18)


@pytest.mark.parametrize('missing', [(), ('sensor',), ('sensor', 'electronics')])
def test_orsted_covariance_matches_a_monte_carlo_with_missing_temperatures(
        missing, orsted_calibration):
    result = orsted_calibration
    raw = np.array([[20e-6, -35e-6, 30e-6]])
    time, temps = 5000.0, {'sensor': 32.0, 'electronics': 41.0}
    refs = {'sensor': result.reference_temperature_sensor,
            'electronics': result.reference_temperature_electronics}
    correction = Correction(result, 'sensor', temperature_std_C=8.0)
    given = {w: None if w in missing else temps[w] for w in temps}
    got = correction.correct(raw, time_s=time, temperature_sensor_C=given['sensor'],
                             temperature_electronics_C=given['electronics'])
    # A missing temperature is taken at its reference value...
    used = {w: refs[w] if w in missing else temps[w] for w in temps}
    rotation = polar_split(result.matrix).rotation
    assert_allclose(got.field[0], result.calibrate(raw, [time], [used['sensor']],
                                                   [used['electronics']])[0] @ rotation,
                    rtol=0, atol=1e-18)
    # ... and the covariance is what drawing the parameters and that temperature gives.
    rng = np.random.default_rng(17)
    draws = rng.multivariate_normal(result.parameters, result.covariance, size=DRAWS)
    drawn_t = {w: (refs[w] + 8.0 * rng.normal(size=DRAWS)) if w in missing
               else np.full(DRAWS, temps[w]) for w in temps}
    out = _orsted_sensor_frame(draws, raw[0], time - result.reference_time,
                               drawn_t['sensor'] - refs['sensor'],
                               drawn_t['electronics'] - refs['electronics'])
    sampled = _sample_cov(out)
    assert_cov_close(got.covariance[0], sampled)
    if missing:
        full = correction.correct(raw, time_s=time, temperature_sensor_C=temps['sensor'],
                                  temperature_electronics_C=temps['electronics'])
        assert np.trace(got.covariance[0]) > 1.5 * np.trace(full.covariance[0])


@pytest.mark.parametrize('change, frame, fragment', [
    ({'success': False, 'message': 'too few samples'}, 'sensor', 'failed fit'),
    ({'units': 'counts'}, 'sensor', 'fitted from counts'),
    ({'covariance': None}, 'sensor', 'no finite parameter covariance'),
    ({'reference_frame_id': ''}, 'reference', 'has none (reference_frame_id)'),
    ({}, 'coil', 'output_frame must be one of sensor, reference'),
])
def test_unusable_calibrations_are_refused_saying_why(change, frame, fragment):
    result, _, _ = vector_fit()
    with pytest.raises(CorrectionError) as info:
        Correction(dataclasses.replace(result, **change), frame)
    assert fragment in str(info.value)


def test_a_stream_batch_is_corrected_as_each_reading_with_its_fresh_temperatures(
        orsted_calibration):
    from magcal_node.deploy.correction import correct_stream, LatestTemperatures

    correction = Correction(orsted_calibration, 'sensor')
    rng = np.random.default_rng(3)
    raw = rng.uniform(-40e-6, 40e-6, (6, 3))
    covariance = np.broadcast_to(np.eye(3) * 1e-18, (6, 3, 3))
    stamps = 4000.0 + np.array([0.0, 0.5, 1.0, 1.5, 9.0, 9.5])
    temperatures = LatestTemperatures(timeout_s=5.0)
    temperatures.update('sensor', 4008.5, 31.0)
    temperatures.update('electronics', 4005.0, 12.0)
    out, substituted = correct_stream(correction, raw, covariance, stamps, temperatures)
    for i, stamp in enumerate(stamps):
        fresh = {w: temperatures.fresh(w, stamp) for w in ('sensor', 'electronics')}
        one = correction.correct(raw[i], covariance[i], time_s=stamp,
                                 temperature_sensor_C=fresh['sensor'],
                                 temperature_electronics_C=fresh['electronics'])
        assert_allclose(out.field[i], one.field[0], rtol=0, atol=1e-18)
        assert_allclose(out.covariance[i], one.covariance[0], rtol=1e-12, atol=0)
        assert substituted[i] == (None in fresh.values())
    # the electronics temperature is fresh for every reading, the sensor's for the last two
    assert substituted.tolist() == [True] * 4 + [False] * 2


def test_an_orsted_calibration_whose_angles_give_no_axes_is_refused(orsted_calibration):
    # sin^2 u2 + sin^2 u3 > 1: no sensor has such axes (P's square root of a negative)
    names = list(orsted_calibration.parameter_names)
    parameters = np.array(orsted_calibration.parameters, dtype=float)
    parameters[names.index('u_2')] = parameters[names.index('u_3')] = 1.0
    with pytest.raises(CorrectionError, match='give no sensor axes'):
        Correction(dataclasses.replace(orsted_calibration, parameters=parameters), 'sensor')
