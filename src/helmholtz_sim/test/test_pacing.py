"""The start and pace of a simulated source's ticks, shared by the coil and the platform."""

from __future__ import annotations

from helmholtz_sim.pacing import first_tick, pace_until_start, start_at_tick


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
    assert pace_until_start(params.get, 10.0) == 0.1
    # no fixed start, no slow pace; a node that starts by itself runs at speed from the first
    assert start_at_tick({**params, 'start_at_s': 0.0}.get, 0.01) is None
    assert pace_until_start({**params, 'speed_until_start': 0.0}.get, 10.0) == 10.0
    assert pace_until_start({**params, 'autostart': True}.get, 10.0) == 10.0
