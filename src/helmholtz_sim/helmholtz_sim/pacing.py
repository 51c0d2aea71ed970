"""The start and the wall-time pace of a simulated source's sim-time ticks (coil, platform).

It imports nothing of ROS: the functions read a node's parameters through a ``get(name)``,
and :class:`TickPacing` uses the node it is mixed into.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Optional


def first_tick(earliest: int, at_tick: Optional[int]) -> tuple[int, str]:
    """Return the tick step 0 begins at, and a note when ``at_tick`` could not be kept.

    ``earliest`` is the first tick the start delay allows; ``at_tick`` (if given) the one a
    reproducible session asks for. A passed ``at_tick`` leaves ``earliest``, and says so.
    """
    if at_tick is None:
        return earliest, ''
    if at_tick >= earliest:
        return int(at_tick), ''
    return earliest, (f' (tick {at_tick} asked for had passed: the timeline is not the '
                      'requested one)')


def start_at_tick(get: Callable[[str], Any], tick_s: float) -> Optional[int]:
    """Return the tick of the ``start_at_s`` parameter (None when it is 0: no fixed start)."""
    start_at_s = float(get('start_at_s'))
    if start_at_s <= 0.0:
        return None
    return int(round((start_at_s - float(get('start_time_s'))) / tick_s))


def idle_pace(get: Callable[[str], Any], speed: float) -> float:
    """Return the pace [sim s per wall s] while no sequence runs: ``speed_until_start``.

    That is before the start, and from ``idle_after_s`` after the sequence completed until a
    new start. ``speed`` when that parameter is 0 or the node starts by itself
    (``autostart``).
    """
    idle = float(get('speed_until_start'))
    return idle if idle > 0.0 and not get('autostart') else speed


def ticks_due(elapsed_ticks: float, done: int, max_ticks: int) -> tuple[int, int]:
    """Return (the ticks to run now, those beyond ``max_ticks`` that slip).

    ``elapsed_ticks`` is the wall time since the origin in ticks of wall time, ``done`` the
    ticks run so far. What slips is not run: sim time falls behind the pace, and the caller
    moves its origin by that many ticks (the stamps, from the tick counter, stay consistent).
    """
    todo = int(elapsed_ticks) + 1 - done
    if todo > max_ticks:
        return max_ticks, todo - max_ticks
    return max(todo, 0), 0


def ticks_due_from(origin: tuple[float, float], tick_s: float, speed: float, done: int,
                   max_ticks: int, slipped_so_far: int, warn: Callable[[str], Any]
                   ) -> tuple[int, int, tuple[float, float]]:
    """Return (the ticks to run now, the ticks slipped so far, the origin after this slip).

    ``origin`` is (the ``time.monotonic()`` wall time [s] of sim time 0, its stamp [s]); sim
    time runs at ``speed`` times wall time in ticks of ``tick_s`` [s], ``done`` of them run so
    far. The ticks beyond ``max_ticks`` slip (:func:`ticks_due`): the wall time of the origin
    moves later by them, its stamp stays, and ``warn`` is told once, at the first slip.
    """
    wall0, stamp0 = origin
    todo, slipped = ticks_due((time.monotonic() - wall0) * speed / tick_s, done, max_ticks)
    if slipped:
        if slipped_so_far == 0:
            warn(f'{todo + slipped} ticks due at once: sim time slips '
                 f'behind {speed:g}x wall time')
        slipped_so_far += slipped
        origin = (wall0 + slipped * tick_s / speed, stamp0)
    return todo, slipped_so_far, origin


class TickPacing:
    """Mixed into a source node: the steady wall timer that runs its ticks at a pace.

    The node sets ``_tick_s`` [s] and ``_speed``, calls :meth:`_start_pacing` and has
    ``_on_timer``, which runs :meth:`_due` ticks and then calls :meth:`_pace_after_ticks`.
    """

    _slipped_ticks = 0
    _idle_at_tick: Optional[int] = None

    def _start_pacing(self, get: Callable[[str], Any], wall_clock: Any) -> None:
        """Read the pacing parameters, then start the timer at the idle pace (tick 0 due now).

        ``_tick_s`` [s] and ``_speed`` must be set; ``wall_clock`` is the steady clock the
        timer runs on.
        """
        self._ticks_done = 0
        self._max_ticks = int(get('max_ticks_per_wakeup'))
        self._wakeup_s = float(get('wakeup_period_s'))
        self._wall_clock = wall_clock
        self._timer = None
        self._start_at_tick = start_at_tick(get, self._tick_s)
        pace = idle_pace(get, self._speed)
        # None: no slow pace of its own, so the node idles at whatever its speed is then
        # (the speed may change at run time).
        self._idle_pace = pace if pace != self._speed else None
        self._idle_after_ticks = int(round(float(get('idle_after_s')) / self._tick_s))
        self._set_pacing(pace)

    def _set_pacing(self, speed: float) -> None:
        """(Re)create the wall timer for ``speed`` [sim s per wall s]; the next tick is due now."""
        self._pace = speed
        self._idle_at_tick = None
        self._wall_tick = self._tick_s / speed
        self._wall_origin = time.monotonic() - self._ticks_done * self._wall_tick
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._timer = self.create_timer(max(self._wall_tick, self._wakeup_s), self._on_timer,
                                        clock=self._wall_clock)

    def _due(self) -> int:
        """Return the ticks due by wall time now; beyond ``_max_ticks`` sim time slips."""
        todo, slipped = ticks_due((time.monotonic() - self._wall_origin) / self._wall_tick,
                                  self._ticks_done, self._max_ticks)
        if slipped:
            if self._slipped_ticks == 0:
                self.get_logger().warning(
                    f'{todo + slipped} ticks due at once: sim time slips behind '
                    f'{self._pace:g}x wall time (machine too busy for this speed)')
            self._slipped_ticks += slipped
            self._wall_origin += slipped * self._wall_tick
        return todo

    def _sequence_completed(self) -> None:
        """Go to the idle pace ``_idle_after_ticks`` from now, if it is not the pace already.

        The ticks at speed in between let the side channels (temperatures, the scalar
        reference) pass the end of the sequence as quickly as its readings did. Then a session
        that fits, saves and stops its nodes does not pay for a sequence's worth of ticks per
        wall second that nothing uses; on a busy machine those ticks slowed the fit itself.
        """
        if self._idle_pace is not None and self._idle_pace != self._pace:
            self._idle_at_tick = self._ticks_done + self._idle_after_ticks

    def _pace_after_ticks(self) -> None:
        """Once the ticks after a completed sequence are done, run at the idle pace."""
        if self._idle_at_tick is not None and self._ticks_done >= self._idle_at_tick:
            self._set_pacing(self._idle_pace)
