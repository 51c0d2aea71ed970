"""Fit in operation: the estimates against the truth of a simulated vehicle, at the bound."""

from __future__ import annotations

import numpy as np
import pytest

from magcal_node.calibration.models.interference import Regressor
from magcal_node.calibration.operation.fit import fit_operation
from magcal_node.calibration.operation.sim import simulate_operation

NOISE = 100e-9
ATTITUDE = 0.003


def _truth_vector(truth) -> np.ndarray:
    return np.concatenate([truth.linear12, truth.coupling, [truth.delay_s]])


@pytest.fixture(scope='module')
def drone():
    """One hard-iron MEMS-like sensor on a turning vehicle with one current channel."""
    data, truth = simulate_operation(20000, rate_hz=50.0, rng_seed=11, noise_std=NOISE,
                                     attitude_std_rad=ATTITUDE, mounting_name='YAW_135',
                                     misalignment_deg=2.0)
    return data, truth, fit_operation(data)


def test_the_parameters_are_named_and_ordered(drone):
    _, _, result = drone
    assert result.method == 'attitude'
    assert result.parameter_names[:12] == ['M_xx', 'M_xy', 'M_xz', 'M_yx', 'M_yy', 'M_yz',
                                           'M_zx', 'M_zy', 'M_zz', 'b_x', 'b_y', 'b_z']
    assert result.parameter_names[12:] == ['c_battery_current_x', 'c_battery_current_y',
                                           'c_battery_current_z', 'tau_battery_current']
    assert result.parameter_units[12:] == ['T/A', 'T/A', 'T/A', 's']
    assert result.covariance.shape == (16, 16)


def test_every_parameter_is_within_4_sigma_of_the_truth(drone):
    _, truth, result = drone
    assert result.success, result.message
    z = (result.parameters - _truth_vector(truth)) / result.std
    assert np.all(np.abs(z) < 4.0), dict(zip(result.parameter_names, z.round(2)))


def test_each_sigma_is_within_1_5_times_its_bound(drone):
    _, _, result = drone
    ratio = result.std / result.crlb_std
    assert np.all((ratio < 1.5) & (ratio > 1 / 1.5)), ratio


def test_the_interference_term_carries_coupling_and_delay(drone):
    data, truth, result = drone
    (term,) = result.interference
    assert term.name == 'battery_current' and term.unit == 'A'
    assert term.source == data.regressors[0].source
    assert np.all(np.abs(term.coefficient - truth.coupling) < 4 * term.coefficient_std)
    assert abs(term.delay_s - truth.delay_s) < 4 * term.delay_std_s
    assert np.array_equal(term.coefficient_std, result.std[12:15])
    assert 2.0 < term.reference_value < 35.0 and term.value_std > 1.0


def test_the_mounting_is_named_with_its_confidence(drone):
    _, truth, result = drone
    mounting = result.mounting
    assert mounting['name'] == 'YAW_135'
    assert mounting['ardupilot_orient'] == 3 and mounting['px4_rot'] == 3
    assert abs(mounting['angle_off_deg'] - 2.0) < 0.1
    assert mounting['confidence_ratio'] > 100.0
    rotation = np.asarray(mounting['rotation'])
    assert np.allclose(rotation, truth.mounting, atol=1e-3)
    assert 'mounting_ambiguous' not in result.warning_codes


def test_the_heldout_residual_needs_the_interference_terms(drone):
    _, _, result = drone
    op = result.operation
    share = np.hypot(op['noise_share_T'], op['attitude_share_T'])
    # with the terms: the noise plus the attitude's share; without: several times the noise
    assert share < op['heldout_rms_T'] < 1.05 * share
    assert op['heldout_rms_without_interference_T'] > 5.0 * op['heldout_rms_T']
    assert abs(op['noise_share_T'] / NOISE - 1.0) < 0.1
    assert op['attitude_share_T'] == pytest.approx(
        ATTITUDE * np.sqrt(2.0 / 3.0) * np.linalg.norm([0.3e-6, 20.3e-6, -43.5e-6]))


def test_calibration_brings_the_heading_error_to_the_attitude_noise(drone):
    _, _, result = drone
    op = result.operation
    assert op['heading_error_before_deg'] > 20.0
    # the residual heading error is that of the attitude noise (a few mrad) and the noise
    assert op['heading_error_after_deg'] < 4 * np.degrees(ATTITUDE)


def test_the_bound_matches_the_scatter_of_repeated_fits():
    """Monte Carlo: the weights include the attitude error, so the fit is at its bound."""
    estimates, bounds = [], []
    for seed in range(24):
        data, _ = simulate_operation(3000, rng_seed=seed, noise_std=NOISE,
                                     attitude_std_rad=ATTITUDE)
        data.noise_std = NOISE
        result = fit_operation(data, blocks=0)
        estimates.append(result.parameters)
        bounds.append(result.crlb_std)
    ratio = np.std(estimates, axis=0) / np.mean(bounds, axis=0)
    assert np.all((ratio > 0.6) & (ratio < 1.4)), ratio
    assert 0.85 < float(np.sqrt(np.mean(ratio ** 2))) < 1.15


@pytest.mark.parametrize('estimate', [False, True])
def test_weights_that_pretend_the_attitude_exact_understate_the_bound(estimate):
    """The Monte Carlo with attitude_std 0 given: the bound too small, unless estimated.

    With ``estimate_attitude_std`` the fit takes the attitude error its residual shows.
    """
    estimates, bounds, codes = [], [], []
    for seed in range(24):
        data, _ = simulate_operation(3000, rng_seed=seed, noise_std=NOISE,
                                     attitude_std_rad=ATTITUDE)
        data.noise_std = NOISE
        data.attitude_std_rad = 0.0
        result = fit_operation(data, blocks=0, estimate_attitude_std=estimate)
        estimates.append(result.parameters)
        bounds.append(result.crlb_std)
        codes.append('attitude_std_estimated' in result.warning_codes)
    ratio = float(np.sqrt(np.mean((np.std(estimates, axis=0)
                                   / np.mean(bounds, axis=0)) ** 2)))
    if estimate:
        assert all(codes) and 0.85 < ratio < 1.15
    else:
        assert not any(codes) and ratio > 1.3


def test_the_noise_is_estimated_when_not_given(drone):
    _, _, result = drone
    assert abs(result.noise_std / NOISE - 1.0) < 0.05


def test_without_delay_estimation_the_delay_is_held(drone):
    data, truth, _ = drone
    result = fit_operation(data, estimate_delays=False, blocks=0)
    assert 'tau_battery_current' not in result.parameter_names
    (term,) = result.interference
    assert term.delay_s == 0.0 and np.isnan(term.delay_std_s)


def test_without_interference_there_is_no_term(drone):
    data, _, _ = drone
    result = fit_operation(data, interference=False, blocks=0)
    assert result.parameter_names == result.parameter_names[:12]
    assert result.interference == []
    assert result.residual_rms > 10 * NOISE


def test_two_channels_are_separated():
    data, truth = simulate_operation(12000, rng_seed=4, noise_std=NOISE,
                                     attitude_std_rad=ATTITUDE)
    rng = np.random.default_rng(9)
    battery = data.regressors[0]
    throttle = np.clip(0.5 + 0.3 * np.sin(battery.time / 7.0)
                       + rng.normal(0, 0.05, battery.time.size), 0, 1)
    coupling = np.array([-2e-6, 1e-6, 0.5e-6])
    data.raw = data.raw + coupling * np.interp(data.time, battery.time, throttle)[:, None]
    data.regressors = [battery, Regressor('throttle', '/throttle:data', '1', battery.time,
                                          throttle)]
    result = fit_operation(data, blocks=0)
    names = result.parameter_names
    assert names[16:] == ['c_throttle_x', 'c_throttle_y', 'c_throttle_z', 'tau_throttle']
    assert result.parameter_units[16] == 'T'
    z_c = (result.parameters[16:19] - coupling) / result.std[16:19]
    assert np.all(np.abs(z_c) < 4)
    assert abs(result.parameters[19]) < 4 * result.std[19]
    assert np.all(np.abs(result.parameters[12:15] - truth.coupling) < 4 * result.std[12:15])


def test_the_mounting_sigma_matches_the_scatter_of_repeated_fits():
    from scipy.spatial.transform import Rotation

    from magcal_node.calibration.models.frames import polar_split

    turns, sigmas = [], []
    for seed in range(24):
        data, truth = simulate_operation(3000, rng_seed=100 + seed, noise_std=NOISE,
                                         attitude_std_rad=ATTITUDE)
        result = fit_operation(data, blocks=0)
        rotation = np.asarray(result.mounting['rotation'])
        true = polar_split(truth.matrix).rotation
        # the error as a small turn about the body axes
        turns.append(true @ Rotation.from_matrix(true.T @ rotation).as_rotvec())
        sigmas.append(result.mounting['rotation_std_deg'])
    ratio = np.degrees(np.std(turns, axis=0)) / np.mean(sigmas, axis=0)
    assert np.all((ratio > 0.6) & (ratio < 1.4)), ratio


def test_the_residual_shows_the_attitude_error(drone):
    _, _, result = drone
    seen = result.operation['attitude_std_from_residual_rad']
    assert abs(seen / ATTITUDE - 1.0) < 0.1
    exact, _ = simulate_operation(20000, rng_seed=11, attitude_std_rad=0.0)
    assert fit_operation(exact, blocks=0).operation['attitude_std_from_residual_rad'] < 3e-4
