"""Fit in operation: the attitude slerped at the readings, and bad input refused in one line."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration.errors import InputDataError
from magcal_node.calibration.models.interference import Regressor
from magcal_node.calibration.operation.fit import fit_operation, slerp_attitude
from magcal_node.calibration.operation.sim import simulate_operation


def _attitudes():
    t = np.arange(0.0, 10.0, 0.01)
    rotvec = np.stack([0.3 * np.sin(t), 0.2 * np.cos(0.7 * t), 0.5 * t], axis=1)
    return t, Rotation.from_rotvec(rotvec).as_quat()


def test_slerp_is_exact_on_a_uniform_rotation():
    t = np.array([0.0, 1.0, 2.0])
    q = Rotation.from_rotvec(np.outer(t, [0.0, 0.0, 0.4])).as_quat()
    at = np.array([0.25, 1.5, 2.0])
    got = Rotation.from_quat(slerp_attitude(t, q, at, max_gap_s=2.0))
    want = Rotation.from_rotvec(np.outer(at, [0.0, 0.0, 0.4]))
    assert np.all((got * want.inv()).magnitude() < 1e-12)


def test_slerp_takes_the_short_way_across_a_sign_flip():
    t = np.array([0.0, 1.0])
    q = Rotation.from_rotvec([[0, 0, 0.1], [0, 0, 0.3]]).as_quat()
    q[1] *= -1.0                       # the same attitude, the other hemisphere
    mid = Rotation.from_quat(slerp_attitude(t, q, [0.5], max_gap_s=2.0))
    assert abs(mid.as_rotvec()[0, 2] - 0.2) < 1e-12


def test_slerp_names_a_gap_inside_the_attitude():
    t, q = _attitudes()
    keep = (t < 4.0) | (t > 5.2)
    with pytest.raises(InputDataError, match=r'gap of 1\.2\d* s \(from 3\.99\d* s to 5\.2'):
        slerp_attitude(t[keep], q[keep], np.array([1.0, 4.5, 6.0]))


def test_a_gap_without_readings_in_it_is_no_error():
    t, q = _attitudes()
    keep = (t < 4.0) | (t > 5.2)
    slerp_attitude(t[keep], q[keep], np.array([1.0, 6.0]))


def test_slerp_names_readings_outside_the_attitude():
    t, q = _attitudes()
    with pytest.raises(InputDataError, match=r'does not cover the readings.*gap of 0\.500 s '
                                             r'before and 2\.010 s after'):
        slerp_attitude(t, q, np.array([-0.5, 5.0, 12.0]))


def test_slerp_refuses_a_non_unit_quaternion():
    t, q = _attitudes()
    q[7] *= 1.01
    with pytest.raises(InputDataError, match=r'attitude quaternion 7 is not a unit quaternion '
                                             r'\(norm 1\.01'):
        slerp_attitude(t, q, np.array([1.0]))


def test_slerp_refuses_a_nan_quaternion():
    t, q = _attitudes()
    q[3, 2] = np.nan
    with pytest.raises(InputDataError, match='attitude quaternion 3 is not finite'):
        slerp_attitude(t, q, np.array([1.0]))


def test_slerp_refuses_unordered_stamps():
    t, q = _attitudes()
    t[10] = t[9]
    with pytest.raises(InputDataError, match='attitude stamps are not increasing'):
        slerp_attitude(t, q, np.array([1.0]))


@pytest.fixture(scope='module')
def small():
    data, _ = simulate_operation(2000, rng_seed=3)
    return data


def test_fit_refuses_a_nan_attitude(small):
    attitude = small.attitude.copy()
    attitude[5] = np.nan
    with pytest.raises(InputDataError, match='attitude quaternion 5 is not finite'):
        fit_operation(dataclasses.replace(small, attitude=attitude))


def test_fit_refuses_an_unknown_model_in_one_line(small):
    with pytest.raises(InputDataError, match="model 'quadratic' is not available") as err:
        fit_operation(small, model='quadratic')
    assert '\n' not in str(err.value)


def test_fit_refuses_a_temperature_column_of_another_length(small):
    with pytest.raises(InputDataError, match=r'temperature_sensor must have shape \(2000,\)'):
        fit_operation(dataclasses.replace(small, temperature_sensor=np.zeros(5)),
                      model='orsted')


def test_fit_refuses_a_field_model_outside_its_range(small):
    field = small.field_world.copy()
    field[0] = np.nan
    with pytest.raises(InputDataError, match="outside the field model's range"):
        fit_operation(dataclasses.replace(small, field_world=field))


def test_fit_refuses_a_channel_that_does_not_cover_the_readings(small):
    reg = small.regressors[0]
    half = reg.time < 10.0
    short = Regressor(reg.name, reg.source, reg.unit, reg.time[half], reg.value[half])
    with pytest.raises(InputDataError, match='covered by every regressor channel'):
        fit_operation(dataclasses.replace(small, regressors=[short]))


def test_fit_leaves_out_the_readings_at_a_channel_s_ends(small):
    reg = small.regressors[0]
    part = reg.time < 35.0
    short = Regressor(reg.name, reg.source, reg.unit, reg.time[part], reg.value[part])
    result = fit_operation(dataclasses.replace(small, regressors=[short]), blocks=0)
    assert 'regressor_span' in result.warning_codes
    # a reading outside the channel's span is left out (within a delay of its end the
    # channel's last value is held)
    assert result.n_samples == int(np.count_nonzero(small.time <= short.time[-1]))
    assert result.success


def test_fit_drops_non_finite_readings_and_counts_them(small):
    raw = small.raw.copy()
    raw[[3, 30]] = np.nan
    result = fit_operation(dataclasses.replace(small, raw=raw), blocks=0)
    assert result.success and result.n_dropped == 2
    assert result.n_samples == small.n_samples - 2


@pytest.mark.parametrize('field, value, message', [
    ('attitude_std_rad', -1.0, 'attitude_std_rad must be non-negative'),
    ('noise_std', 0.0, 'noise_std must be positive'),
    ('units', 'gauss', "units must be 'T' or 'counts'"),
    # once an OverflowError out of the fit
    ('noise_std', 1e200, 'noise_std must be positive and finite, from 1e-50 to 1e'),
])
def test_fit_refuses_bad_settings(small, field, value, message):
    with pytest.raises(InputDataError, match=message):
        fit_operation(dataclasses.replace(small, **{field: value}))


@pytest.mark.parametrize('keyword, value, message', [
    ('max_delay_s', 0.0, 'max_delay_s must be positive'),
    ('delay_step_s', -0.1, 'delay_step_s must be positive'),
    ('blocks', -1, 'blocks must be from 0 to 100'),
    # each block is a refit, each delay of the grid a fit: these once ran for hours
    ('blocks', 100000, 'blocks must be from 0 to 100'),
    ('delay_step_s', 1e-9, r'makes a grid of 2e\+09 delays over \+-1 s: at most 10001'),
    ('mounting_convention', 'ned', "mounting_convention must be 'frd' or 'flu'"),
])
def test_fit_refuses_bad_keywords(small, keyword, value, message):
    with pytest.raises(InputDataError, match=message):
        fit_operation(small, **{keyword: value})


def test_fit_refuses_a_wrong_shape(small):
    with pytest.raises(InputDataError, match=r'attitude must have shape \(2000, 4\)'):
        fit_operation(dataclasses.replace(small, attitude=small.attitude[:, :3]))


def test_fit_refuses_more_blocks_than_readings():
    data, _ = simulate_operation(60, rng_seed=3)
    with pytest.raises(InputDataError, match='blocks 80 is more than the 60 readings'):
        fit_operation(data, blocks=80)


def test_fit_refuses_readings_that_never_change(small):
    # a frozen sensor output: the mounting's rotation once raised ValueError (a null frame)
    frozen = np.tile(small.raw[0], (small.raw.shape[0], 1))
    with pytest.raises(InputDataError, match='all 2000 raw readings are the same vector'):
        fit_operation(dataclasses.replace(small, raw=frozen))
