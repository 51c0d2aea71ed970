"""The attitude mode's samples without ROS: buffers, the estimator's data, fit and guidance.

A synthetic vehicle (:class:`Flight`): IGRF-14 at a site rotated by an attitude that yaws,
rolls and pitches, a hard-iron sensor mounted 30 deg off the body with soft iron, a battery
current whose stray field comes ``TAU_S`` late, white noise; readings, attitude and current
at their own rates and stamps, as a vehicle publishes them. The current between its 10 Hz
samples is their linear interpolation (what the model assumes), so the truth is exact.
"""

from __future__ import annotations

import datetime
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration.models.interference import channel_name
from magcal_node.field.geomagnetic import igrf_ned, Site
from magcal_node.ingest.attitude_messages import parse_channel
from magcal_node.ingest.attitude_samples import (AttitudeSamples, enu, LOAD, MIN_READINGS,
                                                 READY, TURN)
from magcal_node.ingest.journal import JournalWriter, read_journal

SITE = Site(55.625, 11.672, 80.0)
DATE = datetime.date(2026, 6, 1)
MOUNTING = Rotation.from_euler('xyz', [5.0, -3.0, 30.0], degrees=True).as_matrix()
SOFT = np.array([[1.03, 0.02, -0.01], [0.02, 0.96, 0.015], [-0.01, 0.015, 1.01]])
A_TRUE = SOFT @ MOUNTING.T            # raw = A B_body + ...; M = A^-1 = R K^-1 (sensor->body)
B_TRUE = np.array([12e-6, -7e-6, 20e-6])
C_TRUE = np.array([250e-9, -150e-9, 400e-9])     # [T/A]
TAU_S = 0.12
NOISE_T = 30e-9
CURRENT = parse_channel('/battery_state')


def field_world() -> np.ndarray:
    """Return IGRF-14 at SITE on DATE in ENU [T]."""
    return enu(igrf_ned(SITE, DATE))


def current(t: np.ndarray, constant: bool = False) -> np.ndarray:
    """Return the battery current [A] at ``t``: a hover load with motors run up and down."""
    if constant:
        return np.full_like(t, 12.0)
    return 12.0 + 8.0 * np.sin(2 * math.pi * t / 6.1) + 5.0 * (np.floor(t / 2.3) % 2)


class Flight:
    """The synthetic vehicle of the module docstring, sampled at its topics' rates."""

    def __init__(self, rng_seed: int, duration_s: float = 60.0, level: bool = False,
                 constant_load: bool = False, t0: float = 1000.0) -> None:
        rng = np.random.default_rng(rng_seed)
        self.level = level
        self.constant_load = constant_load
        self.t_mag = t0 + np.arange(0.0, duration_s, 0.02)              # 50 Hz
        self.t_att = t0 - 0.5 + np.arange(0.0, duration_s + 1.0, 0.01) + 0.003   # 100 Hz
        self.t_cur = t0 - 2.0 + np.arange(0.0, duration_s + 4.0, 0.1)   # 10 Hz
        self.q_att = self.attitude(self.t_att - t0).as_quat()
        self.u = current(self.t_cur - t0, constant_load)
        body = self.attitude(self.t_mag - t0).inv().apply(field_world())
        # The current between its samples is what the fit assumes: linear interpolation.
        stray = np.outer(np.interp(self.t_mag - TAU_S, self.t_cur, self.u), C_TRUE)
        self.raw = (body @ A_TRUE.T + B_TRUE + stray
                    + rng.normal(scale=NOISE_T, size=body.shape))

    def attitude(self, t: np.ndarray) -> Rotation:
        """Return the attitude at ``t`` [s from the start]: yawing, and rolling and pitching."""
        yaw = 0.6 * t
        roll = np.zeros_like(t) if self.level else np.radians(50.0) * np.sin(0.37 * t)
        pitch = np.zeros_like(t) if self.level else np.radians(45.0) * np.sin(0.23 * t + 1)
        return Rotation.from_euler('ZYX', np.column_stack([yaw, pitch, roll]))

    def feed(self, samples: AttitudeSamples) -> None:
        """Give every message to ``samples`` (readings, attitude, current)."""
        for t, raw in zip(self.t_mag, self.raw):
            samples.add_reading(float(t), raw, 'imu_link')
        for t, q in zip(self.t_att, self.q_att):
            samples.add_attitude(float(t), q, 'base_link')
        for t, u in zip(self.t_cur, self.u):
            samples.add_value(CURRENT.name, float(t), float(u))


def make(**options) -> AttitudeSamples:
    return AttitudeSamples([CURRENT], site=SITE, date=DATE, attitude_std_rad=0.0,
                           field_model_std_T=0.0, **options)


def test_a_flight_fits_offsets_matrix_coupling_and_delay_within_4_sigma():
    samples = make()
    Flight(rng_seed=1).feed(samples)
    assert samples.missing() is None
    result = samples.fit()
    assert result.success and result.method == 'attitude', result.message
    names = list(result.parameter_names)
    std = dict(zip(names, result.std))
    value = dict(zip(names, result.parameters))
    for i, axis in enumerate('xyz'):
        assert abs(value[f'b_{axis}'] - B_TRUE[i]) < 4 * std[f'b_{axis}']
    m_true = np.linalg.inv(A_TRUE)
    for i, row in enumerate('xyz'):
        for j, col in enumerate('xyz'):
            name = f'M_{row}{col}'
            assert abs(value[name] - m_true[i, j]) < 4 * std[name], name
    name = channel_name('/battery_state:current')
    assert name == CURRENT.name == 'battery_state_current'
    for i, axis in enumerate('xyz'):
        key = f'c_{name}_{axis}'
        assert abs(value[key] - C_TRUE[i]) < 4 * std[key], key
    assert abs(value[f'tau_{name}'] - TAU_S) < 4 * std[f'tau_{name}']
    (term,) = result.interference
    assert term.source == '/battery_state:current' and term.unit == 'A'
    assert result.frame_id == 'imu_link' and result.reference_frame_id == 'base_link'
    assert samples.guidance(result) == []


def test_readings_the_attitude_or_the_current_does_not_cover_are_left_out():
    flight = Flight(rng_seed=2, duration_s=30.0)
    samples = make(max_gap_s=0.05, max_delay_s=3.0)
    flight.feed(samples)
    # A 0.3 s hole in the attitude (a lost burst): the readings in it are left out.
    samples._attitude.clear()
    hole = (flight.t_att > 1010.0) & (flight.t_att < 1010.3)
    for t, q in zip(flight.t_att[~hole], flight.q_att[~hole]):
        samples.add_attitude(float(t), q)
    # The current stops 3 s before the readings do. Readings before the attitude starts are
    # left out; so are those outside the current's span (within a delay of its ends the fit
    # holds its first or last value, as magcal fit does: live and offline hold the same).
    name = samples.channels[0].name
    samples._values[name].clear()
    stop = flight.t_mag[-1] - 3.0
    for t, u in zip(flight.t_cur[flight.t_cur <= stop], flight.u[flight.t_cur <= stop]):
        samples.add_value(name, float(t), float(u))
    samples.add_reading(990.0, flight.raw[0], 'imu_link')
    data = samples.data()
    in_hole = (flight.t_mag > 1010.0 - 0.01) & (flight.t_mag < 1010.3 + 0.01)
    last = flight.t_cur[flight.t_cur <= stop][-1]
    in_span = (flight.t_mag >= flight.t_cur[0]) & (flight.t_mag <= last)
    assert np.count_nonzero(~in_span) > 100
    assert np.array_equal(data.time, flight.t_mag[in_span & ~in_hole])
    q_true = flight.attitude(data.time - 1000.0)
    angle = (Rotation.from_quat(data.attitude) * q_true.inv()).magnitude()
    assert angle.max() < 1e-4    # slerped between 100 Hz samples of a smooth attitude
    assert np.allclose(data.field_world, field_world(), rtol=0, atol=1e-15)


def test_bad_quaternions_readings_and_fixes_are_counted_not_kept():
    samples = AttitudeSamples([], site=None, date=DATE)
    samples.add_attitude(1.0, None)
    samples.add_attitude(1.0, (0.0, 0.0, 0.0, 2.0))
    samples.add_attitude(1.0, (0.0, 0.0, math.nan, 1.0))
    samples.add_reading(1.0, (math.nan, 0.0, 0.0), 'imu')
    samples.add_reading(1.0, (1e-6, 0.0, 0.0), 'other')
    samples.add_position(1.0, None)
    samples.add_position(1.0, (95.0, 0.0, 0.0))
    c = samples.counts
    assert (c['no_orientation'], c['not_unit'], c['attitude']) == (1, 2, 0)
    assert (c['non_finite'], c['other_frame'], samples.kept) == (1, 1, 0)
    assert (c['no_fix'], c['positions']) == (2, 0)
    assert 'no attitude received yet (1 without orientation, 2 not unit)' in samples.missing()
    samples.add_attitude(2.0, (0.0, 0.0, 0.0, 1.0))
    assert 'no position fix' in samples.missing()


def test_positions_give_igrf_at_each_fix_and_a_site_is_not_needed():
    samples = AttitudeSamples([], site=None, date=DATE)
    samples.add_position(0.0, (SITE.latitude_deg, SITE.longitude_deg, SITE.altitude_m))
    samples.add_position(10.0, (-33.9, 18.4, 0.0))
    field = samples.field_world(np.array([-5.0, 0.0, 5.0, 10.0, 20.0]))
    south = enu(igrf_ned(Site(-33.9, 18.4, 0.0), DATE))
    assert np.allclose(field[0], field_world(), rtol=1e-6)     # held before the first fix
    assert np.allclose(field[2], 0.5 * (field_world() + south), rtol=1e-5)
    assert np.allclose(field[4], south, rtol=1e-6)             # held after the last


def test_too_few_covered_readings_say_how_many_there_are_and_how_many_are_needed():
    samples = make()
    flight = Flight(rng_seed=3, duration_s=2.0)
    flight.feed(samples)
    with pytest.raises(Exception, match=f'the fit needs at least {MIN_READINGS}'):
        samples.data()


def test_a_level_yawing_flight_asks_for_roll_and_pitch_and_a_constant_load_for_motors():
    samples = make()
    Flight(rng_seed=4, level=True, constant_load=True).feed(samples)
    before = samples.guidance()
    assert any(g.startswith(TURN) for g in before), before
    assert any(g.startswith(LOAD) and '/battery_state:current' in g for g in before), before
    result = samples.fit()
    assert not result.success
    assert f'c_{CURRENT.name}' in result.unobservable
    after = samples.guidance(result)
    assert after[0].startswith(TURN) and ('b_' in after[0] or 'M_' in after[0]), after
    assert any(g.startswith(f'{LOAD}: the coupling of /battery_state:current') for g in after)
    assert READY not in ' '.join(after)


def test_a_steady_load_in_a_turning_flight_asks_only_for_the_motors():
    samples = make()
    Flight(rng_seed=5, constant_load=True).feed(samples)
    result = samples.fit()
    assert result.success, result.message
    assert f'c_{CURRENT.name}' in result.unobservable
    guidance = samples.guidance(result)
    assert guidance == [f'{LOAD}: the coupling of /battery_state:current is still '
                        'undetermined'], guidance


def test_the_journal_replays_into_the_same_data_and_honours_a_reset(tmp_path):
    """Also: a snapshot holds what was there when it was taken, whatever comes after."""
    flight = Flight(rng_seed=6, duration_s=20.0)
    path = tmp_path / 'attitude.journal'
    writer = JournalWriter(path, {'node': '/calibration_node'})
    writer.reading(5.0, (1e-6, 2e-6, 3e-6), 'imu_link')
    writer.record('q', 5.0, 0.0, 0.0, 0.0, 1.0, 'base_link')
    writer.reset()
    live = make()
    for t, raw in zip(flight.t_mag, flight.raw):
        writer.reading(float(t), raw, 'imu_link')
        live.add_reading(float(t), raw, 'imu_link')
    for t, q in zip(flight.t_att, flight.q_att):
        writer.record('q', float(t), *map(float, q), 'base_link')
        live.add_attitude(float(t), q, 'base_link')
    for t, u in zip(flight.t_cur, flight.u):
        writer.record('u', CURRENT.name, float(t), float(u))
        writer.record('u', 'another_channel', float(t), 1.0)
        live.add_value(CURRENT.name, float(t), float(u))
    writer.record('p', 3.0, SITE.latitude_deg, SITE.longitude_deg, SITE.altitude_m)
    live.add_position(3.0, (SITE.latitude_deg, SITE.longitude_deg, SITE.altitude_m))
    writer.record('p', 4.0)                                # no fix
    live.add_position(4.0, None)
    writer.record('q', 1007.0, 'base_link')                # an Imu without orientation
    live.add_attitude(1007.0, None, 'base_link')
    writer.close()
    resumed = make()
    resumed.replay(read_journal(path).records)
    held = resumed.snapshot()
    resumed.add_reading(1030.0, (1e-6, 0.0, 0.0), 'imu_link')     # after the snapshot
    assert held.kept == live.kept == resumed.kept - 1
    resumed.reset()
    assert held.data().digest() == live.data().digest()
    resumed.replay(read_journal(path).records)
    assert resumed.counts == live.counts
    assert resumed.counts['no_fix'] == resumed.counts['no_orientation'] == 1
    assert resumed.data().digest() == live.data().digest()


def test_igrf_is_evaluated_on_the_date_given_else_that_of_wall_clock_stamps_else_today():
    wall = 1_780_000_000.0                                  # 2026-05-28 UTC
    undated = AttitudeSamples([], site=SITE)
    undated.add_reading(wall + 5.0, (1e-6, 0.0, 0.0))
    undated.add_reading(wall, (1e-6, 0.0, 0.0))
    assert undated.date == datetime.date(2026, 5, 28)
    assert AttitudeSamples([], site=SITE, date=DATE).date == DATE
    simulated = AttitudeSamples([], site=SITE)
    simulated.add_reading(1000.0, (1e-6, 0.0, 0.0))         # sim time: no calendar date
    assert simulated.date == datetime.datetime.now(datetime.timezone.utc).date()
