"""The rotating platform's pure state machine: attitudes, plateaus, timeline, chamber program."""

from __future__ import annotations

from helmholtz_sim.field_sequence import covering_angle, fibonacci_directions
from helmholtz_sim.geomagnetic import AmbientField
from helmholtz_sim.platform_schedule import attitudes, Plateau, PlatformSchedule, PlatformTiming
import numpy as np
from numpy.testing import assert_allclose
import pytest

MAIN = (17.0e-6, 1.6e-6, 47.8e-6)


def test_attitudes_are_rotations_that_spread_the_field_over_the_sphere():
    rotations = attitudes(84, MAIN, rng_seed=3)
    assert rotations.shape == (84, 3, 3)
    for r in rotations:
        assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
    directions = rotations @ (np.array(MAIN) / np.linalg.norm(MAIN))
    assert covering_angle(directions, fibonacci_directions(2000)) < np.radians(25.0)
    # the axes are among them (they expose the sensitivities and offsets most)
    for axis in np.vstack([np.eye(3), -np.eye(3)]):
        assert np.max(directions @ axis) == pytest.approx(1.0)


def _schedule(plateaus, count=4, start_delay_s=0.05, align_s=0.1):
    timing = PlatformTiming.from_seconds(0.01, 0.02, 0.03, 0.1, start_delay_s, align_s)
    ambient = AmbientField(MAIN, diurnal_amplitude_T=(10e-9, 0.0, 0.0), diurnal_period_s=50.0)
    return PlatformSchedule(attitudes(count, MAIN), ambient, plateaus, timing)


def test_timeline_plateaus_settle_first_steps_and_align_to_the_grid():
    schedule = _schedule([Plateau(10.0, 30.0), Plateau(40.0, 15.0)], count=3)
    for _ in range(7):  # idle ticks: the field runs, nothing is announced
        assert not schedule.advance().events
    ok, message = schedule.start()
    assert ok and '6 steps in 2 plateaus' in message
    assert not schedule.start()[0]
    events, fields = [], []
    while not schedule.complete:
        tick = schedule.advance()
        events += tick.events
        fields.append(tick.produced_field_T)
    ticks = [(e.step_index, e.settled, e.stamp_ns // 10_000_000) for e in events]
    # start at tick 7 + 5 delay = 12, aligned up to 20; step = 2 + 3 ticks, plus 10 of
    # thermal settling for the first step of each plateau.
    assert ticks == [(0, False, 20), (0, True, 32), (1, False, 35), (1, True, 37),
                     (2, False, 40), (2, True, 42), (3, False, 45), (3, True, 57),
                     (4, False, 60), (4, True, 62), (5, False, 65), (5, True, 67),
                     (6, False, 70)]
    assert {e.step_count for e in events} == {6}
    assert [(s.stamp_ns // 10_000_000, s.zone, s.celsius) for s in schedule.setpoints] == [
        (20, 'sensor', 10.0), (20, 'electronics', 30.0),
        (45, 'sensor', 40.0), (45, 'electronics', 15.0)]
    assert schedule.duration_s() == pytest.approx(0.5)
    # the field keeps the site's modulus in every attitude; announcements carry it
    modulus = np.linalg.norm(np.array(fields), axis=1)
    assert_allclose(modulus, np.linalg.norm(MAIN), rtol=1e-3)
    step3 = [e for e in events if e.step_index == 3][0]
    assert_allclose(step3.field_T, schedule.field_at(0, step3.stamp_ns * 1e-9))
    assert_allclose(events[-1].field_T, 0.0)


def _timeline(schedule, ticks):
    """Return (stamp tick, step, settled) of every event of the next ``ticks`` ticks."""
    return [(e.stamp_ns // 10_000_000, e.step_index, e.settled)
            for _ in range(ticks) for e in schedule.advance().events]


def test_a_start_at_a_tick_gives_one_timeline_whenever_the_request_comes():
    timelines = []
    for requested_at in (3, 10):
        schedule = _schedule([Plateau(10.0, 30.0), Plateau(40.0, 15.0)], count=3)
        _timeline(schedule, requested_at)
        ok, message = schedule.start(at_tick=30)
        assert ok and 'at 0.300 s' in message, message
        timelines.append(_timeline(schedule, 100 - requested_at))
        assert [s.stamp_ns // 10_000_000 for s in schedule.setpoints] == [30, 30, 55, 55]
    assert timelines[0] == timelines[1]
    assert timelines[0][0] == (30, 0, False)
    # Asked for a tick the delay has already passed: the delay (and the alignment) holds, and
    # the answer says so.
    late = _schedule([Plateau(10.0, 30.0)], count=3)
    _timeline(late, 28)
    ok, message = late.start(at_tick=30)
    assert ok and 'had passed' in message
    assert _timeline(late, 20)[0] == (40, 0, False)


def test_each_step_holds_its_attitude_and_the_diurnal_variation_moves_the_field():
    schedule = _schedule([Plateau(20.0, 20.0)], count=2, start_delay_s=0.0, align_s=0.01)
    schedule.start()
    ticks = [schedule.advance() for _ in range(30)]
    b0 = schedule.rotations[0] @ schedule.ambient.at(0.0)
    assert_allclose(ticks[0].produced_field_T, b0)
    b1 = schedule.rotations[1] @ schedule.ambient.at(0.15)
    assert_allclose(ticks[15].produced_field_T, b1)  # step 1 begins at 2 + 10 + 3 ticks
    assert not np.allclose(ticks[14].produced_field_T, ticks[15].produced_field_T)
    assert_allclose(ticks[14].produced_field_T, schedule.rotations[0] @ schedule.ambient.at(0.14))
    assert_allclose(ticks[29].produced_field_T, schedule.rotations[1] @ schedule.ambient.at(0.29))


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError):
        PlatformTiming.from_seconds(0.0, 0.1, 0.1, 1.0)
    with pytest.raises(ValueError):
        PlatformTiming.from_seconds(0.01, -0.1, 0.1, 1.0)
    with pytest.raises(ValueError):
        _schedule([])
