"""The schedule state machine: step timing, settled flags, completion, start/stop/restart."""

from __future__ import annotations

from helmholtz_sim.coil_model import CoilErrors, CoilModel
from helmholtz_sim.coil_schedule import CoilSchedule, State, Timing
import numpy as np
from numpy.testing import assert_allclose
import pytest

TICK_NS = 10_000_000
SEQ = np.array([[1e-5, 0, 0], [0, 2e-5, 0], [0, 0, 3e-5]])


def _schedule(settle: int = 2, dwell: int = 3, delay: int = 0,
              start_ns: int = 0) -> CoilSchedule:
    coil = CoilModel(CoilErrors.ideal(), tick_s=TICK_NS * 1e-9)
    return CoilSchedule(SEQ, coil, Timing(TICK_NS, settle, dwell, delay), start_ns=start_ns)


def _run(schedule: CoilSchedule, ticks: int):
    return [schedule.advance() for _ in range(ticks)]


def test_timing_rounds_seconds_to_ticks():
    t = Timing.from_seconds(0.01, 0.2, 0.5, 1.0)
    assert (t.tick_ns, t.settle_ticks, t.dwell_ticks, t.start_delay_ticks) == (
        10_000_000, 20, 50, 100)
    assert t.step_ticks == 70
    assert Timing.from_seconds(0.01, 0.0, 0.0).dwell_ticks == 1
    with pytest.raises(ValueError):
        Timing.from_seconds(0.0, 0.2, 0.5)


def test_full_sequence_events_and_produced_field():
    schedule = _schedule(settle=2, dwell=3, delay=4, start_ns=1_000_000_000)
    assert schedule.start()[0]
    ticks = _run(schedule, 4 + 3 * 5 + 2)
    events = [e for t in ticks for e in t.events]
    stamps = [(e.stamp_ns - 1_000_000_000) // TICK_NS for e in events]
    assert stamps == [4, 6, 9, 11, 14, 16, 19]
    assert [(e.step_index, e.settled) for e in events] == [
        (0, False), (0, True), (1, False), (1, True), (2, False), (2, True), (3, False)]
    assert all(e.step_count == 3 and e.sequence_id == 1 for e in events)
    assert events[-1].complete and events[-1].field_T == (0.0, 0.0, 0.0)
    assert_allclose(events[2].field_T, SEQ[1])
    assert schedule.state is State.COMPLETE
    # Ticks are contiguous in sim time and the ideal coil makes what is commanded.
    assert [t.stamp_ns for t in ticks] == [1_000_000_000 + n * TICK_NS for n in range(21)]
    produced = np.array([t.produced_field_T for t in ticks])
    assert_allclose(produced[:4], 0.0)
    assert_allclose(produced[4:9], np.tile(SEQ[0], (5, 1)))
    assert_allclose(produced[14:19], np.tile(SEQ[2], (5, 1)))
    assert_allclose(produced[19:], 0.0)


def test_a_start_at_a_tick_gives_the_same_timeline_whenever_it_comes():
    """Step 0 begins at the tick asked for, whether the start came at tick 3 or 10."""
    timelines = []
    for requested_at in (3, 10):
        schedule = _schedule(settle=2, dwell=3, delay=4)
        _run(schedule, requested_at)
        ok, message = schedule.start(at_tick=20)
        assert ok and 'at 0.200 s' in message, message
        events = [(t.stamp_ns, e) for t in _run(schedule, 40 - requested_at) for e in t.events]
        timelines.append(events)
    assert timelines[0] == timelines[1]
    assert timelines[0][0][1].stamp_ns == 20 * TICK_NS and timelines[0][0][1].step_index == 0
    # Asked for a tick the delay has already passed: the delay holds, and the answer says so.
    late = _schedule(settle=2, dwell=3, delay=4)
    _run(late, 18)
    ok, message = late.start(at_tick=20)
    assert ok and 'had passed' in message
    first = next(e for t in _run(late, 10) for e in t.events)
    assert first.stamp_ns == 22 * TICK_NS


def test_zero_settle_time_emits_both_events_on_one_tick():
    schedule = _schedule(settle=0, dwell=2)
    schedule.start()
    (first, *_) = _run(schedule, 3)
    assert [(e.step_index, e.settled, e.stamp_ns) for e in first.events] == [
        (0, False, 0), (0, True, 0)]


def test_stop_switches_off_and_start_resumes_the_step():
    schedule = _schedule(settle=2, dwell=3)
    schedule.start()
    _run(schedule, 7)  # step 1 began at tick 5, settling
    assert schedule.step_index == 1 and schedule.state is State.SETTLING
    ok, message = schedule.stop()
    assert ok and 'step 1' in message
    (tick,) = _run(schedule, 1)
    assert [(e.step_index, e.settled, e.field_T, e.stamp_ns) for e in tick.events] == [
        (1, False, (0.0, 0.0, 0.0), 7 * TICK_NS)]
    assert_allclose(tick.produced_field_T, 0.0)
    assert not schedule.stop()[0]
    _run(schedule, 4)
    assert schedule.start()[0]
    ticks = _run(schedule, 3)
    events = [e for t in ticks for e in t.events]
    assert [(e.step_index, e.settled, e.stamp_ns // TICK_NS) for e in events] == [
        (1, False, 12), (1, True, 14)]
    assert_allclose(ticks[0].produced_field_T, SEQ[1])


def test_restart_begins_step_zero_with_a_new_sequence_id():
    schedule = _schedule()
    schedule.start()
    _run(schedule, 8)
    assert schedule.restart()[0]
    (tick,) = _run(schedule, 1)
    assert [(e.step_index, e.settled, e.sequence_id) for e in tick.events] == [(0, False, 2)]
    assert schedule.state is State.SETTLING


def test_start_is_refused_while_running_and_after_completion():
    schedule = _schedule(settle=0, dwell=1)
    assert schedule.start()[0]
    assert not schedule.start()[0]
    _run(schedule, 5)
    assert schedule.state is State.COMPLETE
    ok, message = schedule.start()
    assert not ok and 'restart' in message
    assert schedule.restart()[0]


def test_idle_session_commands_nothing():
    schedule = _schedule()
    ticks = _run(schedule, 5)
    assert all(not t.events for t in ticks)
    assert_allclose([t.produced_field_T for t in ticks], 0.0)
    assert not schedule.stop()[0]


def test_bad_sequence_raises():
    coil = CoilModel(CoilErrors.ideal(), 0.01)
    with pytest.raises(ValueError):
        CoilSchedule(np.zeros((0, 3)), coil, Timing(TICK_NS, 1, 1))
    with pytest.raises(ValueError):
        CoilSchedule(np.zeros((4, 2)), coil, Timing(TICK_NS, 1, 1))
