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


def pace_until_start(get: Callable[[str], Any], speed: float) -> float:
    """Return the pace [sim s per wall s] until the start: ``speed_until_start``, or ``speed``.

    ``speed`` when that parameter is 0 or the node starts by itself (``autostart``).
    """
    until_start = float(get('speed_until_start'))
    return until_start if until_start > 0.0 and not get('autostart') else speed


class TickPacing:
    """Mixed into a source node: the steady wall timer that runs its ticks at a pace.

    The node has ``_tick_s`` [s], ``_ticks_done``, ``_wakeup_s`` [s], ``_wall_clock`` (a
    steady clock), ``_timer`` (None at first) and ``_on_timer``, which runs the ticks due by
    ``_wall_origin`` and ``_wall_tick`` [s of wall time].
    """

    def _set_pacing(self, speed: float) -> None:
        """(Re)create the wall timer for ``speed`` [sim s per wall s]; the next tick is due now."""
        self._pace = speed
        self._wall_tick = self._tick_s / speed
        self._wall_origin = time.monotonic() - self._ticks_done * self._wall_tick
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._timer = self.create_timer(max(self._wall_tick, self._wakeup_s), self._on_timer,
                                        clock=self._wall_clock)
