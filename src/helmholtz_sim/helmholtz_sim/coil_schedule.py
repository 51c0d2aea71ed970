"""The coil's calibration schedule as a pure state machine stepped in sim-time ticks.

Sim time is ``t_n = start_ns + n * tick_ns`` for tick ``n = 0, 1, 2, ...`` (integer
nanoseconds, so stamps never drift). Each call of :meth:`CoilSchedule.advance` processes the
next tick and returns the field produced at the sensor and the command events of that tick.

A sequence of ``N`` steps runs as::

    idle --start--> waiting (start_delay ticks) --> step 0 settling --> step 0 dwelling
         --> step 1 settling --> ... --> step N-1 dwelling --> complete

- At the tick a step begins an event ``settled=False`` is emitted (stamp: that tick), and
  ``settle`` ticks later an event ``settled=True``; ``dwell`` ticks after that the next
  step begins. A step therefore lasts ``settle + dwell`` ticks.
- After the last step the coil switches off and a final *sequence complete* event is
  emitted: ``step_index == step_count``, field zero, ``settled=False``.
- :meth:`stop` switches the coil off at the next tick and emits an event with the
  interrupted step's index, field zero and ``settled=False``; :meth:`start` then resumes that
  step from the beginning of its settling. :meth:`restart` begins step 0 at the next tick
  with a new sequence id (no start delay).
- The coil is stepped on every tick in every state (commanded zero when not running), so
  the produced field and sim time run on continuously.

Requests change the state at once and take effect from the next tick, whose time stamps
their events: the timeline depends on tick counts only, never on wall time.
"""

from __future__ import annotations

from dataclasses import dataclass
import enum

import numpy as np
from numpy.typing import NDArray

from .coil_model import CoilModel
from .pacing import first_tick


class State(enum.Enum):
    """Where the schedule is."""

    IDLE = 'idle'
    WAITING = 'waiting'
    SETTLING = 'settling'
    DWELLING = 'dwelling'
    STOPPED = 'stopped'
    COMPLETE = 'complete'


@dataclass(frozen=True)
class CommandEvent:
    """A change of the coil's command state (one ``magcal_msgs/FieldCommand``)."""

    stamp_ns: int
    step_index: int
    step_count: int
    field_T: tuple[float, float, float]
    settled: bool
    sequence_id: int

    @property
    def complete(self) -> bool:
        """Return whether this is the *sequence complete* marker."""
        return self.step_index == self.step_count


@dataclass(frozen=True)
class Tick:
    """What one tick produced: its sim time [ns], the field at the sensor [T], the events."""

    stamp_ns: int
    produced_field_T: NDArray[np.float64]
    events: tuple[CommandEvent, ...]


@dataclass(frozen=True)
class Timing:
    """Durations of a schedule in ticks (see :meth:`Timing.from_seconds`)."""

    tick_ns: int
    settle_ticks: int
    dwell_ticks: int
    start_delay_ticks: int = 0

    @classmethod
    def from_seconds(cls, tick_s: float, settle_time_s: float, dwell_time_s: float,
                     start_delay_s: float = 0.0) -> Timing:
        """Round durations [s] to whole ticks of ``tick_s`` [s] (dwell at least one tick)."""
        if not tick_s > 0.0:
            raise ValueError(f'tick_s must be positive, not {tick_s}')
        for name, value in (('settle_time_s', settle_time_s), ('dwell_time_s', dwell_time_s),
                            ('start_delay_s', start_delay_s)):
            if not value >= 0.0:
                raise ValueError(f'{name} must not be negative, not {value}')
        return cls(tick_ns=int(round(tick_s * 1e9)),
                   settle_ticks=int(round(settle_time_s / tick_s)),
                   dwell_ticks=max(1, int(round(dwell_time_s / tick_s))),
                   start_delay_ticks=int(round(start_delay_s / tick_s)))

    @property
    def step_ticks(self) -> int:
        """Return the ticks of one step, settling and dwelling."""
        return self.settle_ticks + self.dwell_ticks


class CoilSchedule:
    """A run of a field sequence through a :class:`CoilModel` (see the module docstring)."""

    def __init__(self, sequence_T: NDArray[np.float64], coil: CoilModel, timing: Timing,
                 start_ns: int = 0, sequence_id: int = 1) -> None:
        """Prepare the schedule, idle, at tick 0 (sim time ``start_ns`` [ns])."""
        sequence = np.asarray(sequence_T, dtype=float)
        if sequence.ndim != 2 or sequence.shape[1] != 3 or len(sequence) == 0:
            raise ValueError('the sequence must be a non-empty (N, 3) array of fields [T]')
        if timing.tick_ns <= 0:
            raise ValueError('the tick must be at least 1 ns')
        self.sequence = sequence
        self.coil = coil
        self.timing = timing
        self.start_ns = int(start_ns)
        self.sequence_id = int(sequence_id)
        self.state = State.IDLE
        self.step_index = 0
        self._tick = 0
        self._state_tick = 0
        self._pending: list[CommandEvent] = []
        self._command = np.zeros(3)

    @property
    def step_count(self) -> int:
        """Return the number of steps of the sequence."""
        return len(self.sequence)

    @property
    def next_stamp_ns(self) -> int:
        """Return the sim time [ns] of the next tick :meth:`advance` processes."""
        return self.start_ns + self._tick * self.timing.tick_ns

    @property
    def running(self) -> bool:
        """Return whether the sequence is waiting to begin or in a step."""
        return self.state in (State.WAITING, State.SETTLING, State.DWELLING)

    def start(self, at_tick: int | None = None) -> tuple[bool, str]:
        """Begin the sequence (idle), or resume the interrupted step (stopped).

        From idle, step 0 begins ``start_delay`` ticks from now, or at tick ``at_tick`` when
        that is later: a start at a given tick makes the timeline the same whenever the
        request comes (a reproducible session). An ``at_tick`` already passed is said in the
        message, and the delay holds.
        """
        if self.state is State.IDLE:
            first, late = first_tick(self._tick + self.timing.start_delay_ticks, at_tick)
            if first > self._tick:
                self.state = State.WAITING
                self._state_tick = first
                delay = (first - self._tick) * self.timing.tick_ns * 1e-9
                begin = (self.start_ns + first * self.timing.tick_ns) * 1e-9
                return True, (f'sequence {self.sequence_id} begins in {delay:g} s of sim time, '
                              f'at {begin:.3f} s{late}')
            self._pending.append(self._begin_step(0, self._tick))
            return True, f'sequence {self.sequence_id} started{late}'
        if self.state is State.STOPPED:
            self._pending.append(self._begin_step(self.step_index, self._tick))
            return True, f'sequence {self.sequence_id} resumed at step {self.step_index}'
        if self.state is State.COMPLETE:
            return False, f'sequence {self.sequence_id} is complete: call restart'
        return False, f'sequence {self.sequence_id} is already running ({self.state.value})'

    def stop(self) -> tuple[bool, str]:
        """Switch the coil off at the next tick; :meth:`start` resumes the current step."""
        if not self.running:
            return False, f'nothing to stop: the schedule is {self.state.value}'
        was_waiting = self.state is State.WAITING
        self.state = State.STOPPED if not was_waiting else State.IDLE
        self._command = np.zeros(3)
        if was_waiting:
            return True, 'start delay cancelled; the schedule is idle'
        self._pending.append(self._event(self.step_index, (0.0, 0.0, 0.0), False, self._tick))
        return True, f'sequence {self.sequence_id} stopped at step {self.step_index}'

    def restart(self) -> tuple[bool, str]:
        """Begin step 0 at the next tick under a new sequence id, whatever the state."""
        self.sequence_id += 1
        self._pending.append(self._begin_step(0, self._tick))
        return True, f'sequence {self.sequence_id} started'

    def advance(self) -> Tick:
        """Process the next tick: run due transitions, step the coil, return what happened."""
        n = self._tick
        events = self._pending
        self._pending = []
        while True:
            event = self._transition(n)
            if event is None:
                break
            events.append(event)
        stamp_ns = self.start_ns + n * self.timing.tick_ns
        field = self.coil.step(self._command, stamp_ns * 1e-9)
        self._tick += 1
        return Tick(stamp_ns, field, tuple(events))

    def _transition(self, n: int) -> CommandEvent | None:
        """Return the event of the transition due at tick ``n``, or None when none is."""
        t = self.timing
        if self.state is State.WAITING and n >= self._state_tick:
            return self._begin_step(0, n)
        if self.state is State.SETTLING and n >= self._state_tick + t.settle_ticks:
            self.state = State.DWELLING
            return self._event(self.step_index, self._field(self.step_index), True, n)
        if self.state is State.DWELLING and n >= self._state_tick + t.step_ticks:
            if self.step_index + 1 < self.step_count:
                return self._begin_step(self.step_index + 1, n)
            self.state = State.COMPLETE
            self.step_index = self.step_count
            self._command = np.zeros(3)
            return self._event(self.step_count, (0.0, 0.0, 0.0), False, n)
        return None

    def _begin_step(self, index: int, n: int) -> CommandEvent:
        """Command step ``index`` from tick ``n`` on; return its ``settled=False`` event."""
        self.state = State.SETTLING
        self.step_index = index
        self._state_tick = n
        self._command = self.sequence[index].copy()
        return self._event(index, self._field(index), False, n)

    def _field(self, index: int) -> tuple[float, float, float]:
        """Return the commanded field of step ``index`` [T] as a tuple."""
        x, y, z = (float(v) for v in self.sequence[index])
        return (x, y, z)

    def _event(self, index: int, field: tuple[float, float, float], settled: bool,
               n: int) -> CommandEvent:
        """Build the event of tick ``n``."""
        return CommandEvent(stamp_ns=self.start_ns + n * self.timing.tick_ns,
                            step_index=index, step_count=self.step_count, field_T=field,
                            settled=settled, sequence_id=self.sequence_id)
