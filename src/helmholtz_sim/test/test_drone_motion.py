"""The drone's flight, load, stray field, AHRS error and truth: seeded, varied, as stated."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy.spatial.transform import Rotation

from helmholtz_sim.drone_motion import (DroneConfig, drone_truth, flight, FLU_TO_FRD, geodetic,
                                        MANOEUVRES, ned_to_enu)
from magcal_node.calibration.models.frames import polar_split
from magcal_node.sensor.model import SensorConfig, SensorModel

RNG_SEEDS = (0, 1, 2)
#: A site field (ENU) [T] of 50 uT inclined 70 deg down, as at the default site.
FIELD_ENU = 50e-6 * np.array([0.0, math.cos(math.radians(70.0)), -math.sin(math.radians(70.0))])


@pytest.fixture(scope='module')
def runs():
    """Return the default 90 s flight of a few rng_seeds."""
    return {rng_seed: flight(DroneConfig(rng_seed=rng_seed)) for rng_seed in RNG_SEEDS}


def _euler(attitudes):
    """Return yaw, pitch (nose up), roll [rad] of body (FLU) to ENU attitudes."""
    yaw, minus_pitch, roll = Rotation.from_matrix(attitudes).as_euler('ZYX').T
    return yaw, -minus_pitch, roll


def test_a_flight_is_its_rng_seed_and_rng_seeds_differ(runs):
    again = flight(DroneConfig(rng_seed=1))
    for name in ('attitudes', 'ahrs_xyzw', 'positions_m', 'current_A', 'stray_T'):
        assert_array_equal(getattr(again, name), getattr(runs[1], name))
    assert [s.kind for s in again.segments] == [s.kind for s in runs[1].segments]
    assert not np.allclose(runs[0].attitudes, runs[1].attitudes)
    assert not np.allclose(runs[0].current_A, runs[1].current_A)


def test_the_flight_turns_banks_pitches_and_rolls_so_the_field_fills_the_sphere(runs):
    c = DroneConfig()
    for run in runs.values():
        kinds = {s.kind for s in run.segments}
        assert kinds <= set(MANOEUVRES) and {'turn', 'roll'} <= kinds
        assert kinds & {'climb', 'dive'}
        yaw, pitch, roll = _euler(run.attitudes)
        # headings all round, pitch and bank of tens of degrees, a roll through upside down
        assert np.ptp(np.unwrap(yaw)) > 2.0 * math.pi or np.histogram(
            yaw, bins=8, range=(-math.pi, math.pi))[0].min() > 0
        assert np.degrees(np.abs(pitch)).max() > c.pitch_deg[0]
        assert np.degrees(np.abs(pitch)).max() < c.pitch_deg[1] + 1.0
        assert np.degrees(np.abs(roll)).max() > 170.0
        # the body-frame field direction: spread in every direction (a level yaw-only flight
        # keeps its vertical component fixed; uniform on the sphere gives 1/3 per axis)
        body = np.einsum('nji,j->ni', run.attitudes, FIELD_ENU) / np.linalg.norm(FIELD_ENU)
        assert np.linalg.eigvalsh(np.cov(body.T)).min() > 0.08
        assert body.min(axis=0).max() < -0.4 and body.max(axis=0).min() > 0.6


def test_the_attitude_moves_smoothly(runs):
    c = DroneConfig()
    for run in runs.values():
        steps = Rotation.from_matrix(run.attitudes[1:]) * Rotation.from_matrix(
            run.attitudes[:-1]).inv()
        rate = steps.magnitude() / c.tick_s
        # a 360 deg roll over the shortest segment (smoothstep peak 1.5x the mean) plus the
        # fastest coordinated turn
        turn = 9.80665 * math.tan(math.radians(c.bank_deg[1])) / c.speed_m_s
        assert rate.max() < 1.5 * 2.0 * math.pi / c.segment_s[0] + turn + 0.5
        acceleration = np.abs(np.diff(rate)) / c.tick_s
        assert acceleration.max() < 40.0               # rad/s^2: no jump between ticks


def test_the_vehicle_flies_near_home_at_its_altitude_and_gps_converts_it(runs):
    c = DroneConfig()
    for run in runs.values():
        speed = np.linalg.norm(np.diff(run.positions_m, axis=0), axis=1) / c.tick_s
        assert_allclose(speed, c.speed_m_s, rtol=1e-9)
        assert np.abs(run.positions_m[:, 2] - c.altitude_m).max() < 25.0
        assert np.linalg.norm(run.positions_m[:, :2], axis=1).max() < c.duration_s * c.speed_m_s
    lat, lon, alt = geodetic(np.array([1000.0, 2000.0, 30.0]), 55.0, 11.0, 80.0)
    assert_allclose([(lat - 55.0) * 111195.0, (lon - 11.0) * 111195.0 * math.cos(
        math.radians(55.0)), alt], [2000.0, 1000.0, 110.0], rtol=1e-4)


def test_the_current_goes_up_and_down_and_not_with_the_attitude(runs):
    c = DroneConfig()
    for run in runs.values():
        assert c.idle_current_A <= run.current_A.min() and \
            run.current_A.max() <= c.idle_current_A + c.max_current_A + 1e-9
        assert np.ptp(run.current_A) > 30.0 and run.current_A.std() > 6.0
        # it rises and falls many times (the throttle per manoeuvre), not once
        swings = np.diff(np.sign(np.diff(run.current_A[::50])))
        assert np.count_nonzero(swings) >= 10
        # the body-frame field does not explain the current: a stray field c I is
        # separable from the 12 parameters
        body = np.einsum('nji,j->ni', run.attitudes, FIELD_ENU)
        x = np.column_stack([body, np.ones(len(body))])
        fit = np.linalg.lstsq(x, run.current_A, rcond=None)[0]
        r2 = 1.0 - np.var(run.current_A - x @ fit) / np.var(run.current_A)
        assert r2 < 0.5
        # the voltage sags with the load
        assert np.corrcoef(run.current_A, run.voltage_V)[0, 1] < -0.9


def test_the_stray_field_is_the_current_a_delay_earlier_times_d(runs):
    c = DroneConfig()
    run = runs[0]
    late = np.interp(run.t_s - c.stray_delay_s, run.t_s, run.current_A)
    assert_allclose(run.stray_T, np.outer(late, c.stray_field_T_per_A), rtol=1e-12,
                    atol=1e-18)
    undelayed = np.outer(run.current_A, c.stray_field_T_per_A)
    assert np.abs(run.stray_T - undelayed).max() > 1e-8       # the delay matters


def test_the_ahrs_error_is_a_slow_bias_plus_white_noise_of_the_stated_sizes():
    # 80 bias times (a shorter one than the default, so the run is short)
    c = DroneConfig(duration_s=400.0, ahrs_bias_time_s=5.0, rng_seed=5)
    run = flight(c)
    error = (Rotation.from_quat(run.ahrs_xyzw) * Rotation.from_matrix(run.attitudes).inv()
             ).as_rotvec()
    noise = np.radians(c.ahrs_noise_deg)
    bias = np.radians(c.ahrs_bias_deg)
    # tick to tick the bias barely moves: the difference is the white noise, sqrt(2) times
    step = np.diff(error, axis=0).std(axis=0) / math.sqrt(2.0)
    assert_allclose(step, noise, rtol=0.05)
    # the slow part (a 0.5 s mean leaves a tenth of the noise): its rms (80 bias times in
    # the run: within 25 %) and its memory
    slow = np.array([np.convolve(e, np.ones(50) / 50, mode='valid') for e in error.T]).T
    assert_allclose(slow.std(axis=0), bias, rtol=0.25)
    lag = int(round(c.ahrs_bias_time_s / c.tick_s))
    memory = [np.corrcoef(s[:-lag], s[lag:])[0, 1] for s in slow.T]
    assert_allclose(memory, math.exp(-1.0), atol=0.25)
    # the world frame: the heading error is about the vertical whatever the attitude
    assert bias[2] > bias[0] and slow[:, 2].std() > slow[:, 0].std()


def test_the_truth_is_the_contract_form_of_what_the_sensor_reads():
    sensor = SensorConfig(offset_T=(32e-6, -24e-6, 38e-6), sensitivity=(1.08, 0.92, 1.04),
                          nonorthogonality_rad=(0.015, -0.011, 0.019),
                          misalignment_rad=(0.035, -0.052, 0.087)).ideal()
    c = DroneConfig(duration_s=5.0)
    run = flight(c)
    truth = drone_truth(c, sensor)
    model = SensorModel(sensor)
    mounting = c.mounting
    body = np.einsum('nji,j->ni', run.attitudes, FIELD_ENU)
    raw = np.array([model.raw(mounting.T @ (b + s), t)
                    for b, s, t in zip(body, run.stray_T, run.t_s)])
    # raw = A B_body + b + c u(t - tau), u the BatteryState current (negative discharging)
    u = -np.interp(run.t_s - c.stray_delay_s, run.t_s, run.current_A)
    term = truth['interference'][0]
    assert (term['name'], term['source'], term['unit'], term['delay_s']) == (
        'battery_state_current', '/battery_state:current', 'A', c.stray_delay_s)
    expected = (body @ np.array(truth['sensor_matrix_A']).T + truth['offset_T']
                + np.outer(u, term['coefficient']))
    assert_allclose(raw, expected, rtol=0, atol=1e-15)
    assert_allclose(np.array(truth['matrix']) @ np.array(truth['sensor_matrix_A']), np.eye(3),
                    atol=1e-12)
    # the mounting: the polar rotation of M, about the board's 45 deg (yaw to the left in
    # FLU) plus the sensor's few degrees of misalignment; the autopilots name it in FRD
    mount = truth['mounting']
    assert_allclose(mount['rotation'], polar_split(np.array(truth['matrix'])).rotation)
    assert 40.0 < mount['rpy_deg'][2] < 50.0
    assert (mount['name'], mount['ardupilot_orient'], mount['px4_rot']) == ('YAW_315', 7, 7)
    frd = FLU_TO_FRD @ np.array(mount['rotation']) @ FLU_TO_FRD
    assert_allclose(Rotation.from_matrix(frd).as_euler('xyz', degrees=True)[2],
                    -mount['rpy_deg'][2], atol=1e-9)
    assert 1.0 < mount['angle_off_deg'] < 10.0
    std = truth['ahrs']['attitude_std_rad']
    assert_allclose(std, np.hypot(np.radians(c.ahrs_noise_deg), np.radians(c.ahrs_bias_deg)))


def test_ned_to_enu_swaps_north_east_and_flips_down():
    assert_array_equal(ned_to_enu(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    assert_array_equal(ned_to_enu(np.array([[1.0, 2.0, 3.0]] * 2)), [[2.0, 1.0, -3.0]] * 2)


@pytest.mark.parametrize('change, words', [
    ({'duration_s': 0.0}, 'duration_s must be positive'),
    ({'segment_s': (5.0, 2.0)}, 'segment_s must be a range'),
    ({'bank_deg': (10.0, 85.0)}, 'bank_deg must be within 0..80'),
    ({'manoeuvre_weights': (1.0, 1.0)}, 'manoeuvre_weights must be 5'),
    ({'hover_throttle': 1.2}, 'hover_throttle must be within 0..1'),
    ({'stray_delay_s': -0.1}, 'stray_delay_s must not be negative'),
    ({'ahrs_bias_deg': (0.1, -0.1, 0.2)}, 'must not be negative'),
    ({'speed_m_s': math.nan}, 'speed_m_s must be finite'),
])
def test_a_bad_config_is_a_value_error_naming_it(change, words):
    with pytest.raises(ValueError, match=words):
        dataclasses.replace(DroneConfig(), **change)
