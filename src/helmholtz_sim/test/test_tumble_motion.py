"""The hand motion of the tumbling robot: smooth, with pauses, off the gap, seeded."""

from __future__ import annotations

import math

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy.spatial.transform import Rotation

from helmholtz_sim.tumble_motion import _turn, TumbleConfig, TumbleMotion, trajectory, UP_NED

RNG_SEEDS = (0, 1, 2)


@pytest.fixture(scope='module')
def runs():
    """Return the default 45 s run of a few rng_seeds."""
    return {rng_seed: trajectory(TumbleConfig(rng_seed=rng_seed)) for rng_seed in RNG_SEEDS}


def acceleration_bound(c: TumbleConfig) -> float:
    """Return the bound on |dw/dt| [rad/s^2] the module docstring states."""
    w = c.max_rate_rad_s
    return 2.0 * w / c.hand_time_s + 1.5 * w / c.ramp_s + 1.5 * w * w / math.radians(
        c.steer_margin_deg)


def test_the_angular_rate_and_acceleration_are_bounded_and_the_robot_turns(runs):
    c = TumbleConfig()
    for run in runs.values():
        rate = np.linalg.norm(run.rates, axis=1)
        acceleration = np.linalg.norm(np.diff(run.rates, axis=0), axis=1) / c.tick_s
        assert rate.max() <= c.max_rate_rad_s + 1e-12
        assert acceleration.max() <= acceleration_bound(c)
        assert rate.mean() > 0.5                    # it is turned, not left lying
        # smooth: no tick's change of rate is a jump of the size of the rate itself
        assert acceleration.max() * c.tick_s < 0.1 * c.max_rate_rad_s


def test_pauses_hold_the_robot_still_and_turning_resumes_after_them(runs):
    c = TumbleConfig()
    for run in runs.values():
        inside = [(a, b) for a, b in run.pauses if b + c.ramp_s + 1.0 < c.duration_s]
        assert len(inside) >= 5
        for start, end in inside:
            held = (run.t_s >= start) & (run.t_s <= end)
            assert held.sum() >= round(c.pause_s[0] / c.tick_s) - 1
            assert_array_equal(run.rates[held], 0.0)
            assert_array_equal(np.diff(run.attitudes[held], axis=0), 0.0)
            after = (run.t_s > end + c.ramp_s) & (run.t_s < end + c.ramp_s + 1.0)
            assert np.linalg.norm(run.rates[after], axis=1).min() > 0.0
        turning = np.linalg.norm(run.rates, axis=1) > 0.0
        assert 0.6 < turning.mean() < 0.95


@pytest.mark.parametrize('gap_deg', [30.0, 60.0])
def test_the_robot_is_never_turned_into_the_gap_but_comes_near_it(gap_deg):
    for rng_seed in range(4):
        c = TumbleConfig(rng_seed=rng_seed, gap_half_angle_deg=gap_deg)
        run = trajectory(c)
        up_axis = np.einsum('nij,j->ni', run.attitudes, np.array(c.gap_axis))
        tilt = np.degrees(np.arccos(np.clip(up_axis @ UP_NED, -1.0, 1.0)))
        assert_allclose(tilt, np.degrees(run.tilt_rad), atol=1e-9)
        assert tilt.max() <= 180.0 - gap_deg + 0.01
        assert tilt.max() > 180.0 - gap_deg - 3.0 * c.steer_margin_deg


def test_another_gap_axis_keeps_that_axis_out_of_the_cap():
    c = TumbleConfig(rng_seed=4, gap_axis=(1.0, 0.0, 0.0), gap_half_angle_deg=45.0)
    run = trajectory(c)
    axis = np.einsum('nij,j->ni', run.attitudes, np.array([1.0, 0.0, 0.0]))
    assert np.degrees(np.arccos(np.clip(axis @ UP_NED, -1, 1))).max() <= 135.01


def test_the_same_rng_seed_gives_the_same_motion_and_another_rng_seed_another(runs):
    again = trajectory(TumbleConfig(rng_seed=1))
    assert_array_equal(again.attitudes, runs[1].attitudes)
    assert_array_equal(again.rates, runs[1].rates)
    assert again.pauses == runs[1].pauses
    assert np.abs(runs[0].attitudes[-1] - runs[1].attitudes[-1]).max() > 0.1


def test_the_attitudes_stay_rotations_and_start_level(runs):
    run = runs[0]
    eye = np.broadcast_to(np.eye(3), run.attitudes.shape)
    assert_allclose(np.einsum('nji,njk->nik', run.attitudes, run.attitudes), eye, atol=1e-9)
    assert_allclose(np.linalg.det(run.attitudes), 1.0, atol=1e-9)
    assert_allclose(run.attitudes[0] @ np.array([0.0, 0.0, 1.0]), UP_NED, atol=1e-12)


def test_the_turn_of_a_tick_is_scipys_rotation():
    rng = np.random.default_rng(5)
    for rotvec in [np.zeros(3), *rng.normal(0.0, 0.05, (20, 3)), np.array([0.0, 0.0, 3.0])]:
        assert_allclose(_turn(rotvec), Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-14)


@pytest.mark.parametrize('values, words', [
    ({'tick_s': 0.0}, 'tick_s must be positive'),
    ({'pause_s': (2.0, 1.0)}, 'pause_s must be a range'),
    ({'gap_half_angle_deg': 95.0}, 'gap_half_angle_deg must be in 0..90'),
    ({'gap_half_angle_deg': 80.0, 'steer_margin_deg': 40.0}, 'leave less than 30 deg'),
    ({'gap_axis': (0.0, 0.0, 0.0)}, 'gap_axis must be a non-zero'),
    ({'duration_s': float('nan')}, 'must be finite'),
])
def test_a_bad_config_is_refused_naming_the_value(values, words):
    with pytest.raises(ValueError, match=words):
        TumbleConfig(**values)


def test_the_motion_steps_like_the_trajectory():
    c = TumbleConfig(duration_s=2.0, rng_seed=9)
    motion = TumbleMotion(c)
    stepped = np.array([motion.advance() for _ in range(c.ticks)])
    assert_array_equal(stepped, trajectory(c).attitudes)


def test_a_tumble_of_a_hard_iron_sensor_determines_its_offsets_against_igrf():
    """The issue's criterion for the robot, offline: offsets within 4 sigma, noise at the noise.

    The MEMS compass of tens of uT hard iron, turned for the default 45 s at 100 Hz at
    Brorfelde, fitted (scalar, 9 parameters) against IGRF's modulus alone, though the robot's
    field has the crustal field and the diurnal variation too (as a user's would).
    """
    import datetime
    import pathlib

    from helmholtz_sim.geomagnetic import AmbientField
    from magcal_node.field.geomagnetic import DEFAULT_SITE, igrf_ned
    from magcal_node.calibration import CalibrationData, fit
    from magcal_node.sensor.model import calibration_truth, load_sensor_config, SensorModel

    config = load_sensor_config(pathlib.Path(__file__).resolve().parents[2] / 'magcal_node'
                                / 'config' / 'sensor_mems_hard_iron.yaml')
    main = igrf_ned(DEFAULT_SITE, datetime.date(2026, 12, 14))
    ambient = AmbientField(tuple(main), (120e-9, -40e-9, 230e-9), (20e-9, 8e-9, -12e-9),
                           86400.0, 36000.0)
    run = trajectory(TumbleConfig(rng_seed=0))
    sensor = SensorModel(config)
    raw = np.array([sensor.raw(r.T @ ambient.at(t), t) for r, t in zip(run.attitudes, run.t_s)])
    result = fit(CalibrationData(raw=raw, time=run.t_s), method='scalar',
                 field=float(np.linalg.norm(main)))
    assert result.success, result.message
    names = list(result.parameter_names)
    std = np.array([result.std[names.index(f'b_{a}')] for a in 'xyz'])
    error = result.offset - calibration_truth(config).offset
    assert np.all(np.abs(error) < 4.0 * std), (error, std)
    assert np.all(std < 30e-9)                       # tens of nT out of tens of uT
    assert abs(result.noise_std / config.noise_T - 1.0) < 0.05
    assert abs(result.noise_floor / config.noise_T - 1.0) < 0.05
