"""Wrong references found after the fit (calibration/metrology/screening.py through fit()).

Each case uses a hard-iron sensor (offsets of tens of uT, gains far from one): the check on
the uncalibrated ``|raw|`` that screening replaced refused these sensors outright.
"""

from __future__ import annotations

import numpy as np
import pytest

from magcal_node.calibration import CalibrationData, fit, InputDataError
from magcal_node.calibration.models.linear12 import linear_parameters

FIELD = 50e-6
NOISE = 5e-9
#: A MEMS compass on a robot: offsets of tens of uT, 2-8 % scale errors, a degree of skew.
FORWARD = np.array([[1.05, 0.012, -0.017], [0.0, 0.93, 0.015], [0.0, 0.0, 1.08]])
OFFSET = np.array([32e-6, -24e-6, 38e-6])


def _session(n=200, rng_seed=0, forward=FORWARD, offset=OFFSET):
    rng = np.random.default_rng(rng_seed)
    ref = rng.normal(size=(n, 3))
    ref *= FIELD / np.linalg.norm(ref, axis=1)[:, None]
    raw = ref @ forward.T + offset + rng.normal(scale=NOISE, size=ref.shape)
    return ref, raw


def _truth(forward=FORWARD, offset=OFFSET):
    return linear_parameters(np.linalg.inv(forward), offset)


def _assert_at_truth(result, truth=None):
    truth = _truth() if truth is None else truth
    assert result.success, result.message
    assert np.all(np.abs(result.parameters - truth) <= 4.0 * result.std), (
        (result.parameters - truth) / result.std)


@pytest.mark.parametrize('robust', [True, False])
@pytest.mark.parametrize('method', ['vector', 'scalar', 'orsted', 'thin_shell_bisection'])
def test_a_hard_iron_sensor_calibrates_with_every_estimator(method, robust):
    ref, raw = _session()
    result = fit(CalibrationData(raw, reference_vector=ref), method=method, robust=robust)
    assert result.success, result.message
    assert result.n_samples == 200
    assert not [w for w in result.warnings if 'left out' in w], result.warnings
    assert np.all(np.abs(result.offset - OFFSET) < 5e-9), result.offset - OFFSET
    if method == 'vector':
        _assert_at_truth(result)


def test_half_gain_and_a_40_microtesla_offset_calibrate():
    forward, offset = np.diag([0.5, 0.55, 0.45]), np.array([40e-6, -40e-6, 40e-6])
    ref, raw = _session(forward=forward, offset=offset)
    result = fit(CalibrationData(raw, reference_vector=ref), method='vector')
    _assert_at_truth(result, _truth(forward, offset))


@pytest.mark.parametrize('robust', [True, False])
@pytest.mark.parametrize('factor', [0.1, 10.0])
def test_a_step_commanded_as_5_or_500_microtesla_is_left_out_and_named(factor, robust):
    ref, raw = _session()
    commanded = ref.copy()
    commanded[17] *= factor              # the coil made 50 uT; the command says 5 or 500 uT
    result = fit(CalibrationData(raw, reference_vector=commanded), method='vector',
                 robust=robust)
    assert result.n_samples == 199
    assert any('reference modulus contradicts the measured one (sample 17' in w
               for w in result.warnings), result.warnings
    _assert_at_truth(result)


def test_steps_with_one_coil_axis_sign_swapped_are_left_out_and_named():
    ref, raw = _session()
    commanded = ref.copy()
    swapped = [3, 50, 120]
    commanded[swapped, 1] *= -1.0       # the y coil driven with its sign swapped
    for i in swapped:                   # make the y component large enough to matter
        assert abs(ref[i, 1]) > 0.05 * FIELD
    result = fit(CalibrationData(raw, reference_vector=commanded), method='vector')
    assert result.n_samples == 197
    text = [w for w in result.warnings if 'wrong sign' in w]
    assert text and text[0].startswith('3 samples left out') and 'the y component' in text[0]
    _assert_at_truth(result)


def test_a_coil_that_made_another_field_is_left_out_and_named():
    ref, raw = _session()
    commanded = ref.copy()
    commanded[[40, 41]] = ref[[90, 91]]  # announced one field, made another (same modulus)
    result = fit(CalibrationData(raw, reference_vector=commanded), method='vector')
    assert result.n_samples == 198
    assert any(w.startswith('2 samples left out: the field measured is not the reference')
               for w in result.warnings), result.warnings
    _assert_at_truth(result)


@pytest.mark.parametrize('method', ['scalar', 'orsted', 'thin_shell_bisection'])
def test_the_scalar_estimators_leave_out_a_wrong_modulus(method):
    ref, raw = _session()
    commanded = ref.copy()
    commanded[[8, 99]] *= [[0.1], [10.0]]
    result = fit(CalibrationData(raw, reference_vector=commanded), method=method)
    assert result.success and result.n_samples == 198, result.message
    assert any(w.startswith('2 samples left out: their reference modulus contradicts')
               for w in result.warnings), result.warnings
    assert np.all(np.abs(result.offset - OFFSET) < 5e-9), result.offset - OFFSET


@pytest.mark.parametrize('method', ['vector', 'scalar'])
def test_references_wrong_as_a_whole_are_refused(method):
    ref, raw = _session()
    commanded = ref.copy()
    commanded[:40] *= 10.0
    with pytest.raises(InputDataError, match='40 of 200 samples have a reference that '
                       'contradicts the fitted model.*the reference fields are wrong'):
        fit(CalibrationData(raw, reference_vector=commanded), method=method)


def test_a_constant_field_is_not_screened():
    ref, raw = _session()
    result = fit(CalibrationData(raw), field=FIELD, method='scalar')
    assert result.success and result.n_samples == 200


def test_leaving_out_keeps_every_column():
    ref, raw = _session()
    raw[5] = np.nan                                       # dropped on construction
    commanded = ref.copy()
    commanded[17] *= 10.0
    times = np.arange(200.0)
    data = CalibrationData(raw, reference_vector=commanded, time=times,
                           raw_std=np.full(200, NOISE))
    result = fit(data, method='vector')
    assert data.n_dropped == 1 and result.n_dropped == 1
    assert result.n_samples == 198
    assert result.time_span == (0.0, 199.0)
