"""The start and pace of a simulated source's ticks, shared by the coil and the platform."""

from __future__ import annotations

from helmholtz_sim.pacing import first_tick, idle_pace, start_at_tick, ticks_due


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
