"""Fit in operation with the Ørsted model: temperature and time terms against an attitude."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration import load_calibration, save_calibration
from magcal_node.calibration.models.orsted import ORSTED_NAMES
from magcal_node.calibration.operation.fit import fit_operation
from magcal_node.calibration.operation.sim import simulate_operation

THERMAL = {'bA': np.array([20e-9, -15e-9, 10e-9]), 'bt': np.array([1e-10, 0.0, -2e-10]),
           'SA': np.array([1e-4, -2e-4, 5e-5]), 'SS': np.array([3e-4, 1e-4, -2e-4]),
           'St': np.array([1e-7, 0.0, 0.0])}


@pytest.fixture(scope='module')
def thermal():
    data, truth = simulate_operation(20000, rng_seed=41, thermal=THERMAL)
    return data, truth, fit_operation(data, model='orsted')


def _expected(result, truth):
    orsted = dict(zip(ORSTED_NAMES, truth.orsted))
    n = len([name for name in result.parameter_names if name in orsted])
    return np.concatenate([[orsted[name] for name in result.parameter_names[:n]],
                           truth.coupling, [truth.delay_s]])


def test_the_orsted_parameters_come_in_their_own_names(thermal):
    _, _, result = thermal
    assert result.model == 'orsted' and result.method == 'attitude'
    assert result.parameter_names[:24] == list(ORSTED_NAMES)
    assert result.parameter_names[24:] == ['c_battery_current_x', 'c_battery_current_y',
                                           'c_battery_current_z', 'tau_battery_current']
    assert result.parameter_units[9:12] == ['T/degC'] * 3


def test_every_term_is_within_4_sigma_at_the_bound(thermal):
    _, truth, result = thermal
    assert result.success, result.message
    z = (result.parameters - _expected(result, truth)) / result.std
    assert np.all(np.abs(z) < 4.0), dict(zip(result.parameter_names, z.round(2)))
    ratio = result.std / result.crlb_std
    assert np.all((ratio < 1.5) & (ratio > 1 / 1.5))


def test_calibrate_with_the_temperatures_and_the_mounting_gives_the_body_field(thermal):
    data, truth, result = thermal
    (term,) = result.interference
    channel = data.regressors[0]
    u = np.interp(data.time - term.delay_s, channel.time, channel.value)
    sensor = result.calibrate(data.raw, data.time, data.temperature_sensor,
                              data.temperature_electronics, regressors=u[:, None])
    body = sensor @ np.asarray(result.mounting['rotation']).T
    truth_body = Rotation.from_quat(truth.attitude).inv().apply(data.field_world)
    assert np.sqrt(np.mean((body - truth_body) ** 2)) < 1.2 * truth.noise_std
    assert result.reference_frame_id == data.frame_id
    assert result.mounting['name'] == 'YAW_45'
    assert all(0.0 < s < 0.01 for s in result.mounting['rotation_std_deg'])


def test_the_linear_model_leaves_the_temperature_effect_in_the_residual(thermal):
    data, _, result = thermal
    linear = fit_operation(data, blocks=0)
    assert linear.residual_rms > 1.3 * result.residual_rms
    assert result.residual_rms < 1.05 * result.noise_floor


def test_a_missing_temperature_drops_its_terms_by_name(thermal):
    data, _, _ = thermal
    result = fit_operation(dataclasses.replace(data, temperature_sensor=None), model='orsted',
                           blocks=0)
    assert not any(name.startswith('SS_') for name in result.parameter_names)
    coded = dict(zip(result.warning_codes, result.warnings))
    assert coded['variable_absent'] == 'no sensor temperature in the data: dropped SS_1, ' \
                                       'SS_2, SS_3'
    # the sensor temperature's effect is left in the residual, correlated in time
    assert 'correlated_residual' in result.warning_codes


def test_a_constant_temperature_is_named_undetermined(thermal):
    data, _, _ = thermal
    flat = np.full(data.n_samples, 25.0)
    result = fit_operation(dataclasses.replace(data, temperature_electronics=flat),
                           model='orsted', blocks=0)
    assert not any(name.split('_')[0] in ('bA', 'SA') for name in result.parameter_names)
    dropped = [t for t, c in zip(result.warnings, result.warning_codes) if c == 'term_dropped']
    assert any('electronics temperature does not vary' in t for t in dropped)
    assert any('electronics-temperature coefficient of b_1' in u for u in result.unobservable)


def test_orsted9_is_the_static_model_with_the_mounting():
    data, truth = simulate_operation(6000, rng_seed=42)
    result = fit_operation(data, model='orsted9', blocks=0)
    assert result.model == 'orsted9'
    assert result.parameter_names[:9] == list(ORSTED_NAMES[:9])
    linear = fit_operation(data, blocks=0)
    assert result.residual_rms == pytest.approx(linear.residual_rms, rel=1e-6)
    assert np.allclose(result.mounting['rotation'], truth.mounting, atol=0.05)


def test_the_orsted_file_reads_back_exactly(thermal, tmp_path):
    _, _, result = thermal
    save_calibration(tmp_path / 'cal.yaml', result)
    back = load_calibration(tmp_path / 'cal.yaml')
    assert back.model == 'orsted'
    assert np.array_equal(back.parameters, result.parameters)
    assert back.mounting == result.mounting
    assert back.reference_time == result.reference_time


def test_the_orsted_bound_matches_the_scatter_of_repeated_fits():
    """Monte Carlo: the 24 terms, coupling and delay, converted, are at their bound."""
    estimates, bounds = [], []
    for seed in range(40):
        data, _ = simulate_operation(3000, rng_seed=300 + seed, thermal=THERMAL)
        data.noise_std = 100e-9
        result = fit_operation(data, model='orsted', blocks=0)
        assert len(result.parameter_names) == 28
        estimates.append(result.parameters)
        bounds.append(result.crlb_std)
    ratio = np.std(estimates, axis=0) / np.mean(bounds, axis=0)
    assert np.all((ratio > 0.6) & (ratio < 1.45)), ratio
    assert 0.85 < float(np.sqrt(np.mean(ratio ** 2))) < 1.15


def test_the_orsted_heldout_residual_is_at_the_noise_plus_attitude_share(thermal):
    data, _, result = thermal
    op = result.operation
    share = np.hypot(op['noise_share_T'], op['attitude_share_T'])
    assert share < op['heldout_rms_T'] < 1.05 * share
    assert op['heldout_rms_without_interference_T'] > 5.0 * op['heldout_rms_T']
    # the linear model's held-out residual keeps the temperature effect
    linear = fit_operation(data)
    assert linear.operation['heldout_rms_T'] > 1.3 * op['heldout_rms_T']
