"""The start and pace of a simulated source's ticks, shared by the coil and the platform."""

from __future__ import annotations

from helmholtz_sim import pacing
from helmholtz_sim.pacing import first_tick, idle_pace, start_at_tick, ticks_due, ticks_due_from


def test_the_asked_for_tick_is_kept_when_the_delay_allows_it_and_said_when_not():
    assert first_tick(12, None) == (12, '')
    assert first_tick(12, 30) == (30, '')
    assert first_tick(12, 12) == (12, '')
    tick, note = first_tick(12, 8)
    assert tick == 12 and 'tick 8 asked for had passed' in note


def test_parameters_give_the_start_tick_and_the_pace_before_the_start():
    params = {'start_at_s': 5.0, 'start_time_s': 1.0, 'speed_until_start': 0.1,
              'autostart': False}
    assert start_at_tick(params.get, 0.01) == 400
    assert idle_pace(params.get, 10.0) == 0.1
    # no fixed start, no slow pace; a node that starts by itself runs at speed from the first
    assert start_at_tick({**params, 'start_at_s': 0.0}.get, 0.01) is None
    assert idle_pace({**params, 'speed_until_start': 0.0}.get, 10.0) == 10.0
    assert idle_pace({**params, 'autostart': True}.get, 10.0) == 10.0


def test_ticks_due_by_wall_time_run_up_to_the_cap_and_the_rest_slips():
    # 3.5 ticks of wall time elapsed, 2 run: ticks 2 and 3 are due (tick n is due at n)
    assert ticks_due(3.5, 2, 50) == (2, 0)
    assert ticks_due(3.5, 4, 50) == (0, 0)    # ahead of wall time: nothing
    assert ticks_due(1.0, 9, 50) == (0, 0)    # never negative
    assert ticks_due(120.2, 1, 50) == (50, 70)


def test_ticks_due_from_an_origin_move_it_by_what_slips_and_warn_once(monkeypatch):
    # sim time 0 at wall time 100 s, stamp 5 s; 0.1 s ticks at 2x: at wall 103.04 s 60.8 ticks
    monkeypatch.setattr(pacing.time, 'monotonic', lambda: 103.04)
    warnings = []
    todo, slipped, origin = ticks_due_from((100.0, 5.0), 0.1, 2.0, 1, 50, 0, warnings.append)
    assert (todo, slipped) == (50, 10)
    assert origin == (100.0 + 10 * 0.1 / 2.0, 5.0)
    assert warnings == ['60 ticks due at once: sim time slips behind 2x wall time']
    # a later slip adds up and says nothing more; no slip leaves the origin as it is
    todo, slipped, origin = ticks_due_from((100.0, 5.0), 0.1, 2.0, 1, 50, 7, warnings.append)
    assert (todo, slipped, len(warnings)) == (50, 17, 1)
    assert ticks_due_from((100.0, 5.0), 0.1, 2.0, 55, 50, 3, warnings.append) == (
        6, 3, (100.0, 5.0))
