"""Fit in operation: its terms, mounting and figures in the file, the JSON and the summary."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from magcal_node.calibration import format_summary, load_calibration, save_calibration
from magcal_node.calibration.errors import InputDataError
from magcal_node.calibration.files.persistence import calibration_to_dict
from magcal_node.calibration.operation.fit import fit_operation
from magcal_node.calibration.operation.sim import simulate_operation


@pytest.fixture(scope='module')
def fitted():
    data, truth = simulate_operation(6000, rng_seed=21)
    return data, truth, fit_operation(data)


def test_the_file_reads_back_exactly(fitted, tmp_path):
    _, _, result = fitted
    path = tmp_path / 'cal.yaml'
    save_calibration(path, result)
    back = load_calibration(path)
    assert back.method == 'attitude'
    assert back.parameter_names == result.parameter_names
    assert np.array_equal(back.parameters, result.parameters)
    assert np.array_equal(back.covariance, result.covariance)
    assert back.mounting == result.mounting
    assert back.operation == result.operation
    assert [t.to_dict() for t in back.interference] == [
        t.to_dict() for t in result.interference]


def test_a_held_delay_reads_back_as_nan(tmp_path):
    data, _ = simulate_operation(3000, rng_seed=22)
    result = fit_operation(data, estimate_delays=False, blocks=0)
    save_calibration(tmp_path / 'cal.yaml', result)
    (term,) = load_calibration(tmp_path / 'cal.yaml').interference
    assert term.delay_s == 0.0 and math.isnan(term.delay_std_s)


def test_other_fits_write_none_of_the_keys(fitted):
    _, _, result = fitted
    other = type(result)(**{**result.__dict__, 'interference': [], 'mounting': None,
                            'operation': None, 'method': 'vector'})
    doc = calibration_to_dict(other)
    assert not {'interference', 'mounting', 'operation'} & set(doc)
    assert not {'interference', 'mounting', 'operation'} & set(other.to_json_dict())


def test_the_json_carries_them_with_nan_as_null(tmp_path):
    data, _ = simulate_operation(3000, rng_seed=23)
    result = fit_operation(data, estimate_delays=False, blocks=0)
    out = json.loads(json.dumps(result.to_json_dict(), allow_nan=False))
    assert out['interference'][0]['delay_std_s'] is None
    assert out['operation']['heldout_rms_T'] is None
    assert out['mounting']['name'] == 'YAW_45'
    assert out['mounting']['confidence_ratio'] > 2.0


def test_calibrate_subtracts_the_interference(fitted):
    data, truth, result = fitted
    (term,) = result.interference
    u = np.interp(data.time - term.delay_s, data.regressors[0].time, data.regressors[0].value)
    calibrated = result.calibrate(data.raw, regressors=u[:, None])
    expected = (data.raw - result.offset - u[:, None] * term.coefficient) @ result.matrix.T
    assert np.allclose(calibrated, expected, rtol=0, atol=1e-15)
    # with the channel, the field is the body-frame field to the noise; without it, not
    from scipy.spatial.transform import Rotation
    body = Rotation.from_quat(truth.attitude).inv().apply(data.field_world)
    assert np.sqrt(np.mean((calibrated - body) ** 2)) < 2 * truth.noise_std
    missing = result.calibrate(data.raw)
    assert np.allclose(missing, result.calibrate(
        data.raw, regressors=np.full((data.n_samples, 1), term.reference_value)))
    assert np.sqrt(np.mean((missing - body) ** 2)) > 10 * truth.noise_std


def test_calibrate_refuses_regressors_of_another_shape(fitted):
    data, _, result = fitted
    with pytest.raises(InputDataError, match=r'regressors must have shape \(6000, 1\)'):
        result.calibrate(data.raw, regressors=np.zeros((6000, 2)))


def test_the_summary_names_mounting_terms_and_heldout_figures(fitted):
    _, _, result = fitted
    text = format_summary(result)
    assert 'mounting (sensor to body, frd sensor axes): YAW_45 (ArduPilot COMPASS_ORIENT 1, ' \
           'PX4 CAL_MAGn_ROT 1)' in text
    # the truth: 600, -300, 900 nT/A, 120 ms; each to the precision of its 1-sigma
    assert re.search(r'interference battery_current \(/battery_state:current\) \[nT/A\]: '
                     r'x (599|600)\.\d\d ± 0\.\d\d, y -(299|300)\.\d\d ± 0\.\d\d, '
                     r'z (899|900)\.\d\d ± 0\.\d\d; delay 1(19|20)\.\d{3} ± 0\.\d{3} ms',
                     text)
    assert 'held-out residual (5 time blocks): ' in text
    assert 'heading error (rms over the data): ' in text
    assert 'relative to the field model' in text


@pytest.mark.parametrize('name, ardupilot, px4', [
    ('ROLL_180_YAW_135', 11, 11),
    ('ROLL_90_PITCH_68_YAW_293', 29, 38),     # PX4 only: ArduPilot's nearest is far off
    ('PITCH_7', 41, 0),                       # ArduPilot only
])
def test_each_autopilot_gets_its_own_nearest_orientation(name, ardupilot, px4):
    data, _ = simulate_operation(4000, rng_seed=24, mounting_name=name, misalignment_deg=0.5)
    mounting = fit_operation(data, blocks=0).mounting
    assert mounting['name'] == name
    assert (mounting['ardupilot_orient'], mounting['px4_rot']) == (ardupilot, px4)
    assert abs(mounting['angle_off_deg'] - 0.5) < 0.05
    own = min(mounting['ardupilot_angle_off_deg'], mounting['px4_angle_off_deg'])
    assert own == pytest.approx(mounting['angle_off_deg'])
    assert mounting['confidence_ratio'] > 100.0
