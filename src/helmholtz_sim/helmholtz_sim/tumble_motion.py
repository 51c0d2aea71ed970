"""A robot turned by hand in the Earth's field, as a pure seeded state machine (no ROS, SI).

The robot's attitude is a rotation ``R`` from its body frame (REP-103: x forward, y left,
z up) to the site's North-East-Down frame; it starts level (body z up) at a seeded heading.
Each tick of ``tick_s`` it turns by its body-frame angular velocity ``w``::

    R <- R exp([w] tick_s)

How ``w`` moves (every term bounded, so the motion is smooth):

- **Target**: a seeded Ornstein-Uhlenbeck random walk ``u`` of the angular velocity (time
  constant ``walk_time_s``, ``rate_rad_s`` rms per axis), shortened to at most
  ``max_rate_rad_s``.
- **Gap**: nobody turns a robot fully upside down. Let ``tilt`` be the angle between the body
  axis ``gap_axis`` (default z, the robot's up) and the site's up, and ``edge = 180 deg -
  gap_half_angle_deg``. From ``edge - 2 m`` (``m`` = ``steer_margin_deg``) to ``edge - m``
  the part of ``u`` that tilts further fades out and a tilt back of ``max_rate_rad_s`` fades
  in (smoothsteps), so the hand turns back before the edge.
- **Hand**: the angular velocity follows the target through a first-order low-pass of time
  constant ``hand_time_s``: ``v += (u - v) tick_s / hand_time_s``. So ``|v| <=
  max_rate_rad_s`` and ``|dv/dt| <= 2 max_rate_rad_s / hand_time_s``.
- **Hard stop**: from ``edge - m`` to ``edge`` the tilting part of ``v`` is held below
  ``max_rate_rad_s * smoothstep((edge - tilt) / m)``, which is 0 at the edge: ``gap_axis``
  never comes within ``gap_half_angle_deg`` of the down direction (to a tick's rounding).
  That bound moves at most ``1.5 max_rate_rad_s^2 / m`` per second, so ``dv/dt`` stays
  bounded.
- **Pauses**: the robot alternates turning for a seeded ``turn_s`` (uniform in a range) and
  holding still for ``pause_s``; the envelope ``e`` ramps between 1 and 0 with a smoothstep
  over ``ramp_s``, and ``w = e v``: exactly zero in a pause, ``|dw/dt| <= |dv/dt| + 1.5
  max_rate_rad_s / ramp_s``.

:func:`trajectory` runs the motion for tests; :class:`TumbleMotion` is what the node steps.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .config_checks import check_finite_numbers, check_positive

#: The site's up direction in North-East-Down.
UP_NED = np.array([0.0, 0.0, -1.0])
#: The body frame (REP-103, z up) level and heading north, as a rotation to NED.
LEVEL = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class TumbleConfig:
    """Parameters of the hand motion (see the module docstring); SI units, angles in deg."""

    tick_s: float = 0.01
    duration_s: float = 45.0
    rng_seed: int = 0
    rate_rad_s: float = 1.0
    max_rate_rad_s: float = 1.8
    walk_time_s: float = 1.5
    hand_time_s: float = 0.25
    turn_s: tuple[float, float] = (3.0, 6.0)
    pause_s: tuple[float, float] = (0.8, 1.6)
    ramp_s: float = 0.4
    gap_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    gap_half_angle_deg: float = 30.0
    steer_margin_deg: float = 10.0

    def __post_init__(self) -> None:
        """Check the values; raise ValueError naming the bad one."""
        check_finite_numbers(self)
        check_positive(self, ('tick_s', 'duration_s', 'max_rate_rad_s', 'walk_time_s',
                              'hand_time_s', 'ramp_s'))
        if not self.rate_rad_s >= 0.0:
            raise ValueError(f'rate_rad_s must not be negative, not {self.rate_rad_s}')
        for name in ('turn_s', 'pause_s'):
            low, high = getattr(self, name)
            if len(getattr(self, name)) != 2 or not 0.0 < low <= high:
                raise ValueError(f'{name} must be a range 0 < low <= high [s], not '
                                 f'{getattr(self, name)}')
        if len(self.gap_axis) != 3 or not np.linalg.norm(self.gap_axis) > 0.0:
            raise ValueError(f'gap_axis must be a non-zero 3-vector, not {self.gap_axis}')
        if not 0.0 <= self.gap_half_angle_deg < 90.0:
            raise ValueError('gap_half_angle_deg must be in 0..90, not '
                             f'{self.gap_half_angle_deg}')
        if not self.steer_margin_deg > 0.0:
            raise ValueError(f'steer_margin_deg must be positive, not {self.steer_margin_deg}')
        if self.gap_limit_deg - 2.0 * self.steer_margin_deg < 30.0:
            raise ValueError(f'the gap ({self.gap_half_angle_deg:g} deg) and twice the '
                             f'steering margin ({self.steer_margin_deg:g} deg) leave less than '
                             '30 deg of tilt to turn in')

    @property
    def ticks(self) -> int:
        """Return the number of ticks of the run."""
        return max(1, int(round(self.duration_s / self.tick_s)))

    @property
    def gap_limit_deg(self) -> float:
        """Return the most tilt [deg] of ``gap_axis`` from the up: the edge of the gap."""
        return 180.0 - self.gap_half_angle_deg


def _smoothstep(x: float) -> float:
    """Return ``3x^2 - 2x^3`` of ``x`` clipped to 0..1 (slope at most 1.5)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


class TumbleMotion:
    """The motion of the module docstring, one tick at a time (seeded)."""

    def __init__(self, config: TumbleConfig = TumbleConfig()) -> None:
        """Start level at a seeded heading, still, at the start of a turn."""
        self.config = config
        self._rng = np.random.default_rng(config.rng_seed)
        heading = self._rng.uniform(-math.pi, math.pi)
        #: Body to NED rotation matrix of the current tick.
        self.attitude = Rotation.from_euler('z', heading).as_matrix() @ LEVEL
        self._axis = np.asarray(config.gap_axis, dtype=float)
        self._axis /= np.linalg.norm(self._axis)
        self._walk = np.zeros(3)
        self._hand = np.zeros(3)
        #: Body-frame angular velocity [rad/s] applied by the last :meth:`advance`.
        self.rate = np.zeros(3)
        self.tick = 0
        self._pauses: list[tuple[float, float]] = []   # (start, end) of each pause [s]
        self._next_pause = 0
        self._schedule_until(0.0)

    def _schedule_until(self, t_s: float) -> None:
        """Draw turn and pause segments until they reach past ``t_s`` [s]."""
        c = self.config
        end = self._pauses[-1][1] if self._pauses else 0.0
        while end <= t_s + c.ramp_s:
            start = end + self._rng.uniform(*c.turn_s)
            end = start + self._rng.uniform(*c.pause_s)
            self._pauses.append((start, end))

    def envelope(self, t_s: float) -> float:
        """Return the turning envelope at ``t_s`` [s]: 0 in a pause, 1 while turning."""
        ramp = self.config.ramp_s
        for start, end in self._pauses[max(self._next_pause - 1, 0):]:
            if t_s < start - ramp:
                return 1.0
            if t_s <= end + ramp:
                if t_s < start:
                    return _smoothstep((start - t_s) / ramp)
                if t_s <= end:
                    return 0.0
                return _smoothstep((t_s - end) / ramp)
        return 1.0

    def pauses(self) -> list[tuple[float, float]]:
        """Return the pauses drawn so far, (start, end) [s] of zero angular velocity."""
        return list(self._pauses)

    def tilt_rad(self) -> float:
        """Return the angle between the body's ``gap_axis`` and the site's up [rad]."""
        axis = self.attitude @ self._axis
        return float(np.arccos(np.clip(axis @ UP_NED, -1.0, 1.0)))

    def _away(self) -> NDArray[np.float64]:
        """Return the body-frame unit axis about which a positive turn tilts further."""
        axis = self.attitude @ self._axis
        normal = np.array([axis[1], -axis[0], 0.0])   # UP_NED x axis
        size = math.hypot(axis[0], axis[1])
        if size < 1e-9:  # straight up or down: any horizontal axis
            normal, size = np.array([1.0, 0.0, 0.0]), 1.0
        return self.attitude.T @ (normal / size)

    def _target(self, tilt_deg: float, away: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the target angular velocity (body frame) [rad/s], steered off the gap."""
        c = self.config
        noise = self._rng.normal(0.0, 1.0, 3)
        self._walk += (-self._walk * c.tick_s / c.walk_time_s
                       + c.rate_rad_s * math.sqrt(2.0 * c.tick_s / c.walk_time_s) * noise)
        target = _shortened(self._walk, c.max_rate_rad_s)
        steer = _smoothstep((tilt_deg - c.gap_limit_deg + 2.0 * c.steer_margin_deg)
                            / c.steer_margin_deg)
        if steer > 0.0:
            along = float(target @ away)
            target = _shortened(target - steer * (max(along, 0.0) + c.max_rate_rad_s) * away,
                                c.max_rate_rad_s)
        return target

    def advance(self) -> NDArray[np.float64]:
        """Run one tick: return the attitude (body to NED) at the tick's time."""
        c = self.config
        t_s = self.tick * c.tick_s
        self._schedule_until(t_s)
        while self._pauses[self._next_pause][1] + c.ramp_s < t_s:
            self._next_pause += 1
        attitude = self.attitude
        tilt = math.degrees(self.tilt_rad())
        away = self._away()
        self._hand += (self._target(tilt, away) - self._hand) * (c.tick_s / c.hand_time_s)
        # The hard stop: the tilting part of the turn fades to 0 at the gap's edge.
        room = c.max_rate_rad_s * _smoothstep((c.gap_limit_deg - tilt) / c.steer_margin_deg)
        along = float(self._hand @ away)
        if along > room:
            self._hand -= (along - room) * away
        self.rate = self.envelope(t_s) * self._hand
        self.attitude = attitude @ _turn(self.rate * c.tick_s)
        self.tick += 1
        return attitude


def _turn(rotvec: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the rotation matrix of a rotation vector [rad] (Rodrigues' formula).

    The same as scipy's ``Rotation.from_rotvec(rotvec).as_matrix()`` (a test checks it), at
    a tenth of its cost per call: the node turns the robot once per tick.
    """
    angle = math.sqrt(float(rotvec @ rotvec))
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = rotvec / angle
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def _shortened(vector: NDArray[np.float64], most: float) -> NDArray[np.float64]:
    """Return ``vector`` shortened to a length of at most ``most``."""
    size = math.sqrt(float(vector @ vector))
    return vector * (most / size) if size > most else vector


@dataclass(frozen=True)
class Trajectory:
    """A run of the motion: stamps [s], attitudes (N, 3, 3) body to NED, rates [rad/s]."""

    t_s: NDArray[np.float64]
    attitudes: NDArray[np.float64]
    rates: NDArray[np.float64]
    tilt_rad: NDArray[np.float64]
    pauses: list[tuple[float, float]]


def trajectory(config: TumbleConfig = TumbleConfig()) -> Trajectory:
    """Return the whole run of ``config`` (what the node publishes, tick by tick).

    ``rates[k]`` is the body-frame angular velocity applied from tick ``k`` to ``k + 1``.
    """
    motion = TumbleMotion(config)
    n = config.ticks
    attitudes = np.empty((n, 3, 3))
    rates = np.empty((n, 3))
    tilt = np.empty(n)
    for k in range(n):
        tilt[k] = motion.tilt_rad()
        attitudes[k] = motion.advance()
        rates[k] = motion.rate
    return Trajectory(np.arange(n) * config.tick_s, attitudes, rates, tilt, motion.pauses())
