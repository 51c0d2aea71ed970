"""The Ørsted calibration on a rotating platform as a pure state machine (no ROS, SI units).

The seed paper (section 3) calibrates the Ørsted fluxgate in the Earth's field against an
Overhauser scalar magnetometer, turning the sensor through 84 attitudes that cover the sphere,
with the sensor and electronics temperatures varied (eq. 7). Here:

- **Attitudes**: ``count`` rotations ``A_k`` (site NED frame to the platform frame, in which
  the sensor is mounted) chosen so that the site's field direction ``b`` lands on the
  near-uniform directions of :func:`~helmholtz_sim.field_sequence.direction_sequence`:
  ``A_k b = d_k``, with a seeded roll about ``d_k`` (irrelevant to the modulus).
- **Plateaus**: the whole attitude set is run at each temperature plateau of a two-zone
  thermal chamber: the sensor head's zone and the electronics' zone have setpoints of their
  own, so that ``T_S``, ``T_A`` and ``t`` are not collinear (plus the sensor config's
  different time constants, which the driver's thermal model applies).
- **Timeline** (ticks of ``tick_s``; stamps from the tick counter only)::

      start --start_delay, up to a whole align_s--> plateau 0: chamber setpoints change,
        step 0 turns (settled=False), settles plateau_settle + settle, dwells;
        step 1 turns, settles settle, dwells; ... step count-1
      plateau 1: chamber setpoints change, its first step settles plateau_settle + settle ...
      ... after the last step: the end marker (step_index == step_count, field zero).

  Step ``j`` of plateau ``p`` has the global index ``p * count + j``. The first step of a
  plateau waits out the thermal transition as its settling, so no reading taken while the
  chamber moves is in a sample. Aligning the first step to a whole ``align_s`` of sim time
  puts every step boundary on a fixed grid, whatever wall time the start came at (so a
  reference sampled at a rate dividing ``settle + dwell`` sees the same count every step).
- **Field**: the platform frame field of the current attitude, ``A_k B(t)``, with ``B(t)``
  the site's :class:`~helmholtz_sim.geomagnetic.AmbientField`; before the first step the
  platform holds attitude 0, after the last the last one. A step announcement carries the
  field at its stamp (for coverage displays; a scalar calibration does not use it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .field_sequence import direction_sequence
from .geomagnetic import AmbientField
from .coil_schedule import CommandEvent, Tick
from .pacing import first_tick

#: The chamber zones, named as the driver's sim/chamber_temperature frame_id expects.
ZONES = ('sensor', 'electronics')


def _rotation_between(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the smallest rotation matrix taking unit vector ``a`` to unit vector ``b``."""
    axis = np.cross(a, b)
    sine = float(np.linalg.norm(axis))
    angle = float(np.arctan2(sine, float(np.dot(a, b))))
    if sine < 1e-12:  # parallel or opposite: any axis normal to a
        axis = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
        sine = float(np.linalg.norm(axis))
    return Rotation.from_rotvec(axis / sine * angle).as_matrix()


def _rotation_about(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    """Return the rotation by ``angle`` [rad] about the unit vector ``axis``."""
    return Rotation.from_rotvec(np.asarray(axis, dtype=float) * angle).as_matrix()


def attitudes(count: int, field_direction, rng_seed: int = 0,
              include_special: bool = True) -> NDArray[np.float64]:
    """Return ``count`` rotations (count, 3, 3), site frame to platform frame (module doc)."""
    b = np.asarray(field_direction, dtype=float)
    b = b / np.linalg.norm(b)
    directions = direction_sequence(count, rng_seed, include_special)
    rolls = np.random.default_rng(rng_seed + 1).uniform(-np.pi, np.pi, count)
    return np.array([_rotation_about(d, roll) @ _rotation_between(b, d)
                     for d, roll in zip(directions, rolls)])


@dataclass(frozen=True)
class Plateau:
    """Chamber setpoints of one plateau [degC]: the sensor head's zone, the electronics'."""

    sensor_C: float
    electronics_C: float


@dataclass(frozen=True)
class Setpoint:
    """A chamber setpoint: the air of ``zone`` is ``celsius`` from ``stamp_ns`` on."""

    stamp_ns: int
    zone: str
    celsius: float


@dataclass(frozen=True)
class PlatformTiming:
    """Durations of the platform schedule in ticks (see :meth:`from_seconds`)."""

    tick_ns: int
    settle_ticks: int
    dwell_ticks: int
    plateau_settle_ticks: int
    start_delay_ticks: int = 0
    align_ticks: int = 1

    @classmethod
    def from_seconds(cls, tick_s: float, settle_time_s: float, dwell_time_s: float,
                     plateau_settle_s: float, start_delay_s: float = 0.0,
                     align_s: float = 0.0) -> PlatformTiming:
        """Round durations [s] to whole ticks of ``tick_s`` (dwell and align at least one)."""
        if not tick_s > 0.0:
            raise ValueError(f'tick_s must be positive, not {tick_s}')
        values = {'settle_time_s': settle_time_s, 'dwell_time_s': dwell_time_s,
                  'plateau_settle_s': plateau_settle_s, 'start_delay_s': start_delay_s,
                  'align_s': align_s}
        for name, value in values.items():
            if not value >= 0.0:
                raise ValueError(f'{name} must not be negative, not {value}')

        def ticks(seconds: float) -> int:
            return int(round(seconds / tick_s))
        return cls(tick_ns=int(round(tick_s * 1e9)), settle_ticks=ticks(settle_time_s),
                   dwell_ticks=max(1, ticks(dwell_time_s)),
                   plateau_settle_ticks=ticks(plateau_settle_s),
                   start_delay_ticks=ticks(start_delay_s), align_ticks=max(1, ticks(align_s)))


class PlatformSchedule:
    """The attitude and chamber sequence, tick by tick (see the module docstring)."""

    def __init__(self, rotations: NDArray[np.float64], ambient: AmbientField,
                 plateaus: list[Plateau], timing: PlatformTiming, start_ns: int = 0,
                 sequence_id: int = 1) -> None:
        """Prepare the schedule, idle, at tick 0 (sim time ``start_ns`` [ns])."""
        rotations = np.asarray(rotations, dtype=float)
        if rotations.ndim != 3 or rotations.shape[1:] != (3, 3) or len(rotations) == 0:
            raise ValueError('rotations must be a non-empty (K, 3, 3) array')
        if not plateaus:
            raise ValueError('at least one temperature plateau is needed')
        if timing.tick_ns <= 0:
            raise ValueError('the tick must be at least 1 ns')
        self.rotations = rotations
        self.ambient = ambient
        self.plateaus = list(plateaus)
        self.timing = timing
        self.start_ns = int(start_ns)
        self.sequence_id = int(sequence_id)
        self.started = False
        self.complete = False
        self._tick = 0
        self._attitude = 0
        self._events: dict[int, list[tuple[int, bool]]] = {}
        self._setpoints: list[Setpoint] = []

    @property
    def step_count(self) -> int:
        """Return the number of steps: attitudes times plateaus."""
        return len(self.rotations) * len(self.plateaus)

    @property
    def next_stamp_ns(self) -> int:
        """Return the sim time [ns] of the next tick :meth:`advance` processes."""
        return self.start_ns + self._tick * self.timing.tick_ns

    @property
    def setpoints(self) -> list[Setpoint]:
        """Return the chamber program (empty before :meth:`start`)."""
        return list(self._setpoints)

    def duration_s(self) -> float:
        """Return the sim time [s] from the first step to the end marker."""
        t = self.timing
        ticks = (self.step_count * (t.settle_ticks + t.dwell_ticks)
                 + len(self.plateaus) * t.plateau_settle_ticks)
        return ticks * t.tick_ns * 1e-9

    def start(self, at_tick: int | None = None) -> tuple[bool, str]:
        """Schedule the whole sequence from the next tick on; refuse a second start.

        Step 0 begins ``start_delay`` ticks from now, on a multiple of ``align``, or at tick
        ``at_tick`` when that is later (and aligned): a start at a given tick makes the
        timeline the same whenever the request comes (a reproducible session). An
        ``at_tick`` already passed is said in the message, and the delay holds.
        """
        if self.started:
            return False, f'sequence {self.sequence_id} is already started (one run per node)'
        t = self.timing
        first, late = first_tick(self._tick + t.start_delay_ticks, at_tick)
        first_abs = self.start_ns // t.tick_ns + first
        first += -first_abs % t.align_ticks
        n = first
        count = len(self.rotations)
        for p, plateau in enumerate(self.plateaus):
            stamp_ns = self.start_ns + n * t.tick_ns
            self._setpoints += [Setpoint(stamp_ns, 'sensor', plateau.sensor_C),
                                Setpoint(stamp_ns, 'electronics', plateau.electronics_C)]
            for j in range(count):
                settle = t.settle_ticks + (t.plateau_settle_ticks if j == 0 else 0)
                index = p * count + j
                self._events.setdefault(n, []).append((index, False))
                self._events.setdefault(n + settle, []).append((index, True))
                n += settle + t.dwell_ticks
        self._events.setdefault(n, []).append((self.step_count, False))
        self.started = True
        delay = (first - self._tick) * t.tick_ns * 1e-9
        begin = (self.start_ns + first * t.tick_ns) * 1e-9
        return True, (f'sequence {self.sequence_id}: {self.step_count} steps in '
                      f'{len(self.plateaus)} plateaus begin in {delay:g} s of sim time, at '
                      f'{begin:.3f} s, and last {self.duration_s():g} s{late}')

    def advance(self) -> Tick:
        """Process the next tick: turn the platform if a step begins, return the field."""
        n = self._tick
        stamp_ns = self.start_ns + n * self.timing.tick_ns
        t_s = stamp_ns * 1e-9
        out = []
        for index, settled in self._events.pop(n, []):
            if index == self.step_count:
                self.complete = True
                out.append(CommandEvent(stamp_ns, index, self.step_count, (0.0, 0.0, 0.0),
                                        False, self.sequence_id))
                continue
            self._attitude = index % len(self.rotations)
            x, y, z = (float(v) for v in self.field_at(self._attitude, t_s))
            out.append(CommandEvent(stamp_ns, index, self.step_count, (x, y, z), settled,
                                    self.sequence_id))
        self._tick += 1
        return Tick(stamp_ns, self.field_at(self._attitude, t_s), tuple(out))

    def field_at(self, attitude: int, t_s: float) -> NDArray[np.float64]:
        """Return the field [T] in the platform frame at attitude ``attitude``, time ``t_s``."""
        return self.rotations[attitude] @ self.ambient.at(t_s)
