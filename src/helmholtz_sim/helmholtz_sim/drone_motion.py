"""A multirotor flying manoeuvres in the site's field, as a pure seeded state machine (SI, no ROS).

What a calibration in operation sees of a vehicle (issue 28): its attitude from an AHRS, its
battery current, its position, and a magnetometer that reads the site's field through its
own errors, its mounting and the stray field of the motors' current.

**Attitude.** ``R`` maps body vectors (REP-103 FLU: x forward, y left, z up) into the world
frame (ENU), ``R = Rz(yaw) Ry(-pitch) Rx(roll)`` (pitch positive nose up, roll positive right
wing down, yaw counter-clockwise from east). The flight is a seeded sequence of manoeuvres,
each ``segment_s`` long (uniform in a range), drawn from:

- ``cruise``: level (a few degrees of pitch), straight;
- ``turn``: a coordinated banked turn, bank ``bank_deg`` (uniform in a range, either side),
  yaw rate ``-g tan(roll) / speed``;
- ``climb`` / ``dive``: pitch of ``pitch_deg`` (uniform in a range) up or down;
- ``roll``: a full 360 deg roll about the body x axis over the segment (a flip).

The roll, pitch and yaw rate move from one segment's values to the next with a smoothstep over
``transition_s``; a roll manoeuvre adds ``2 pi smoothstep`` to the roll. Yaw is the integral
of its rate. Turning, pitching and rolling give the body-frame field directions all over the
sphere that the 12 parameters need (a vehicle that only yaws level cannot separate the
vertical offset from the vertical gain).

**Position.** The vehicle flies at ``speed_m_s`` along its heading, climbing at ``speed
sin(pitch)``; a turn is steered back towards home when the vehicle is farther than
``home_radius_m`` from it, and a climb or dive that starts more than 5 m off ``altitude_m``
goes back to it. The field model is evaluated at the site: over a few hundred
metres IGRF changes by a few nT.

**Load.** The throttle follows a target (hover throttle over ``cos(roll) cos(pitch)``, more in
a climb, less in a dive, plus a seeded level per segment in ``throttle_swing``: the motors
run up and down independently of the attitude) through a first-order lag of
``motor_time_s``, clipped to 0.05..1. The battery current is ``idle_current_A +
max_current_A throttle^1.5`` [A]; the voltage ``cells (3.5 + 0.7 soc) - internal_ohm I``
with the charge drawn from ``capacity_Ah``.

**Stray field.** The current makes a field ``d I(t - tau)`` at the magnetometer (``d`` =
``stray_field_T_per_A``, body frame [T/A]; ``tau`` = ``stray_delay_s`` [s]: the readings of a
change of load come that late after the current reported at the same stamp). With the
magnetometer mounted by ``Q`` (sensor to body, ``mounting_rpy_deg``) its input is
``Q^T (R^T B_world + d I(t - tau))``; :class:`~magcal_node.sensor.model.SensorModel` turns that
into a raw reading. In the contract's form ``raw = A B_body + b + c I(t - tau)``:
``A = S P R_mis Q^T``, ``M = A^-1``, ``c = A d`` (per ampere drawn; ``sensor_msgs/
BatteryState`` reports a discharge as a negative current, so per unit of it ``-A d``).

**AHRS.** The orientation it reports is ``exp([e]) R`` with ``e`` a world-frame rotation
vector: a seeded Ornstein-Uhlenbeck bias per axis (``ahrs_bias_deg`` rms, time constant
``ahrs_bias_time_s``; x, y the tilt, z the heading) plus white noise (``ahrs_noise_deg`` rms per
sample).

:func:`flight` runs it all for tests; :class:`DroneMotion` is what the node steps.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .config_checks import check_finite_numbers, check_positive

if TYPE_CHECKING:
    from magcal_node.sensor.model import SensorConfig

#: Standard gravity [m/s^2].
G = 9.80665
#: Mean Earth radius [m] (the flat-Earth conversion of a local position to latitude, longitude).
EARTH_RADIUS_M = 6371008.8
#: The manoeuvres, in the order of ``manoeuvre_weights``.
MANOEUVRES = ('cruise', 'turn', 'climb', 'dive', 'roll')


def _smoothstep(x: float) -> float:
    """Return ``3x^2 - 2x^3`` of ``x`` clipped to 0..1."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def ned_to_enu(vector_ned: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return a North-East-Down vector (or (N, 3) array) in East-North-Up."""
    v = np.asarray(vector_ned, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


@dataclass(frozen=True)
class DroneConfig:
    """Parameters of the flight, the load, the stray field and the AHRS; SI, angles in deg."""

    tick_s: float = 0.01
    duration_s: float = 90.0
    rng_seed: int = 0
    speed_m_s: float = 8.0
    altitude_m: float = 40.0
    home_radius_m: float = 150.0
    segment_s: tuple[float, float] = (2.5, 5.0)
    transition_s: float = 1.0
    manoeuvre_weights: tuple[float, float, float, float, float] = (1.0, 3.0, 1.5, 1.5, 2.0)
    bank_deg: tuple[float, float] = (20.0, 55.0)
    pitch_deg: tuple[float, float] = (20.0, 45.0)
    hover_throttle: float = 0.45
    throttle_swing: tuple[float, float] = (-0.25, 0.35)
    motor_time_s: float = 0.15
    idle_current_A: float = 1.5
    max_current_A: float = 60.0
    cells: int = 4
    capacity_Ah: float = 5.0
    internal_ohm: float = 0.025
    stray_field_T_per_A: tuple[float, float, float] = (0.3e-6, -0.2e-6, 0.6e-6)
    stray_delay_s: float = 0.06
    mounting_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 45.0)
    ahrs_noise_deg: tuple[float, float, float] = (0.03, 0.03, 0.06)
    ahrs_bias_deg: tuple[float, float, float] = (0.1, 0.1, 0.2)
    ahrs_bias_time_s: float = 30.0

    def __post_init__(self) -> None:
        """Check the values; raise ValueError naming the bad one."""
        check_finite_numbers(self)
        check_positive(self, ('tick_s', 'duration_s', 'speed_m_s', 'home_radius_m',
                              'transition_s', 'motor_time_s', 'capacity_Ah',
                              'ahrs_bias_time_s'))
        for name in ('idle_current_A', 'max_current_A', 'internal_ohm', 'stray_delay_s'):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f'{name} must not be negative, not {getattr(self, name)}')
        for name in ('segment_s', 'bank_deg', 'pitch_deg', 'throttle_swing'):
            value = getattr(self, name)
            if len(value) != 2 or not value[0] <= value[1]:
                raise ValueError(f'{name} must be a range low <= high, not {value}')
        if not self.segment_s[0] > 0.0:
            raise ValueError(f'segment_s must be positive, not {self.segment_s}')
        if not (0.0 <= self.bank_deg[0] and self.bank_deg[1] < 80.0):
            raise ValueError(f'bank_deg must be within 0..80, not {self.bank_deg}')
        if not (0.0 <= self.pitch_deg[0] and self.pitch_deg[1] < 80.0):
            raise ValueError(f'pitch_deg must be within 0..80, not {self.pitch_deg}')
        weights = self.manoeuvre_weights
        if len(weights) != len(MANOEUVRES) or min(weights) < 0.0 or not sum(weights) > 0.0:
            raise ValueError(f'manoeuvre_weights must be {len(MANOEUVRES)} non-negative '
                             f'weights ({", ".join(MANOEUVRES)}), not {weights}')
        if not 0.0 < self.hover_throttle < 1.0:
            raise ValueError(f'hover_throttle must be within 0..1, not {self.hover_throttle}')
        if not self.cells >= 1 or int(self.cells) != self.cells:
            raise ValueError(f'cells must be a positive integer, not {self.cells}')
        for name in ('stray_field_T_per_A', 'mounting_rpy_deg', 'ahrs_noise_deg',
                     'ahrs_bias_deg'):
            if len(getattr(self, name)) != 3:
                raise ValueError(f'{name} must have 3 values, not {getattr(self, name)}')
        if min(self.ahrs_noise_deg + self.ahrs_bias_deg) < 0.0:
            raise ValueError('ahrs_noise_deg and ahrs_bias_deg must not be negative')

    @property
    def ticks(self) -> int:
        """Return the number of ticks of the flight."""
        return max(1, int(round(self.duration_s / self.tick_s)))

    @property
    def mounting(self) -> NDArray[np.float64]:
        """Return the mounting ``Q`` (sensor to body) of ``mounting_rpy_deg`` (R = Rz Ry Rx)."""
        return Rotation.from_euler('xyz', self.mounting_rpy_deg, degrees=True).as_matrix()


@dataclass(frozen=True)
class Segment:
    """One manoeuvre: its kind, start and length [s], and what it aims at.

    The roll [rad] and pitch [rad] it aims at (a turn's side may be turned towards home when
    it starts) and its throttle offset.
    """

    kind: str
    start_s: float
    length_s: float
    roll_rad: float
    pitch_rad: float
    throttle_offset: float


@dataclass(frozen=True)
class State:
    """The vehicle at one tick (true values, SI)."""

    t_s: float
    attitude: NDArray[np.float64]      # (3, 3) body (FLU) to world (ENU)
    position_enu_m: NDArray[np.float64]
    throttle: float
    current_A: float                   # drawn from the battery (positive discharging)
    voltage_V: float
    charge: float                      # state of charge 0..1


class DroneMotion:
    """The flight of the module docstring, one tick at a time (seeded)."""

    def __init__(self, config: DroneConfig = DroneConfig()) -> None:
        """Draw the manoeuvres; start level at a seeded heading, at hover, fully charged."""
        self.config = config
        c = config
        self._rng = np.random.default_rng([c.rng_seed, 0])
        self._ahrs_rng = np.random.default_rng([c.rng_seed, 1])
        self.segments = self._draw_segments()
        self._yaw = float(self._rng.uniform(-math.pi, math.pi))
        self._position = np.array([0.0, 0.0, c.altitude_m])
        # at the first manoeuvre's throttle: no step of the load at take-off
        self._throttle = min(max(c.hover_throttle + self.segments[0].throttle_offset, 0.05),
                             1.0)
        self._charge = 1.0
        self._index = 0
        #: The signed bank of each segment entered so far [rad].
        self._banks = [self.segments[0].roll_rad]
        self.tick = 0
        self._currents: list[float] = []   # true current at every tick so far [A]
        scale = np.radians(np.asarray(c.ahrs_bias_deg, dtype=float))
        self._bias = scale * self._ahrs_rng.normal(0.0, 1.0, 3)
        self._bias_scale = scale
        self._noise_scale = np.radians(np.asarray(c.ahrs_noise_deg, dtype=float))

    def _draw_segments(self) -> list[Segment]:
        """Draw manoeuvres covering the flight (the first one a cruise)."""
        c = self.config
        weights = np.asarray(c.manoeuvre_weights, dtype=float)
        weights = weights / weights.sum()
        segments: list[Segment] = []
        start = 0.0
        while start <= c.duration_s + c.tick_s:
            kind = 'cruise' if not segments else MANOEUVRES[
                int(self._rng.choice(len(MANOEUVRES), p=weights))]
            length = float(self._rng.uniform(*c.segment_s))
            roll = pitch = 0.0
            if kind == 'turn':
                roll = math.radians(self._rng.uniform(*c.bank_deg)) * self._rng.choice([-1, 1])
            elif kind in ('climb', 'dive'):
                pitch = math.radians(self._rng.uniform(*c.pitch_deg)) * (
                    1.0 if kind == 'climb' else -1.0)
            else:
                pitch = math.radians(self._rng.uniform(-5.0, 5.0))
            offset = float(self._rng.uniform(*c.throttle_swing))
            segments.append(Segment(kind, start, length, roll, pitch, offset))
            start += length
        return segments

    def _segment(self, t_s: float) -> tuple[int, float]:
        """Return the index of the segment at ``t_s`` and the fraction of its transition.

        Entering a turn decides its side: towards home when the vehicle is far out.
        """
        while (self._index + 1 < len(self.segments)
               and self.segments[self._index + 1].start_s <= t_s):
            self._index += 1
            seg = self.segments[self._index]
            self._banks.append(self._turn_sign(seg.roll_rad) * seg.roll_rad)
            if seg.kind in ('climb', 'dive'):
                # hold the altitude band: climb when low, dive when high
                above = self._position[2] - self.config.altitude_m
                if (seg.kind == 'dive' and above < -5.0) or (seg.kind == 'climb' and above > 5.0):
                    self.segments[self._index] = seg = dataclasses.replace(
                        seg, kind='dive' if seg.kind == 'climb' else 'climb',
                        pitch_rad=-seg.pitch_rad)
        seg = self.segments[self._index]
        return self._index, _smoothstep((t_s - seg.start_s) / self.config.transition_s)

    def _targets(self, t_s: float) -> tuple[float, float, float, float]:
        """Return (roll [rad], pitch [rad], bank for the turn rate [rad], throttle offset)."""
        index, blend = self._segment(t_s)
        seg = self.segments[index]
        prev = self.segments[index - 1] if index > 0 else seg
        prev_bank = self._banks[index - 1] if index > 0 else self._banks[0]
        bank = prev_bank + (self._banks[index] - prev_bank) * blend
        pitch = prev.pitch_rad + (seg.pitch_rad - prev.pitch_rad) * blend
        offset = prev.throttle_offset + (seg.throttle_offset - prev.throttle_offset) * blend
        roll = bank
        if seg.kind == 'roll':
            roll += 2.0 * math.pi * _smoothstep((t_s - seg.start_s) / seg.length_s)
        return roll, pitch, bank, offset

    def _turn_sign(self, bank: float) -> float:
        """Return +1 or -1 for a drawn bank: -1 when the other side turns towards home."""
        c = self.config
        distance = math.hypot(self._position[0], self._position[1])
        if distance <= c.home_radius_m or bank == 0.0:
            return 1.0
        heading = np.array([math.cos(self._yaw), math.sin(self._yaw)])
        home = -self._position[:2] / distance
        left = heading[0] * home[1] - heading[1] * home[0]   # > 0: home is to the left
        # a left turn (yaw increasing) has a negative roll (left wing down)
        wanted = -1.0 if left > 0.0 else 1.0
        return wanted * math.copysign(1.0, bank)

    def advance(self) -> State:
        """Run one tick: return the state at the tick's time, then move on by ``tick_s``."""
        c = self.config
        t_s = self.tick * c.tick_s
        roll, pitch, bank, offset = self._targets(t_s)
        attitude = Rotation.from_euler('ZYX', [self._yaw, -pitch, roll]).as_matrix()
        current = c.idle_current_A + c.max_current_A * self._throttle ** 1.5
        voltage = c.cells * (3.5 + 0.7 * self._charge) - c.internal_ohm * current
        state = State(t_s, attitude, self._position.copy(), self._throttle, current, voltage,
                      self._charge)
        self._currents.append(current)
        # move on: yaw rate of a coordinated turn, position, throttle, charge
        self._yaw += -G * math.tan(bank) / c.speed_m_s * c.tick_s
        self._yaw = math.remainder(self._yaw, 2.0 * math.pi)
        self._position += c.speed_m_s * c.tick_s * np.array(
            [math.cos(pitch) * math.cos(self._yaw), math.cos(pitch) * math.sin(self._yaw),
             math.sin(pitch)])
        tilt = max(abs(math.cos(bank) * math.cos(pitch)), 0.5)
        climb = 0.25 * math.sin(pitch)
        target = min(max(c.hover_throttle / tilt + climb + offset, 0.05), 1.0)
        self._throttle += (target - self._throttle) * min(c.tick_s / c.motor_time_s, 1.0)
        self._charge = max(self._charge - current * c.tick_s / (3600.0 * c.capacity_Ah), 0.0)
        self.tick += 1
        return state

    def current_at(self, t_s: float) -> float:
        """Return the true current [A] at a past time ``t_s`` (linear between ticks).

        Before the first tick it is the first tick's current; ``t_s`` must not be after the
        last tick :meth:`advance` returned.
        """
        x = t_s / self.config.tick_s
        k = int(math.floor(x))
        if k < 0 or not self._currents:
            return self._currents[0] if self._currents else 0.0
        if k + 1 >= len(self._currents):
            return self._currents[-1]
        w = x - k
        return (1.0 - w) * self._currents[k] + w * self._currents[k + 1]

    def stray_field(self, t_s: float) -> NDArray[np.float64]:
        """Return the stray field at the magnetometer (body frame) [T] at ``t_s`` [s]."""
        c = self.config
        return np.asarray(c.stray_field_T_per_A) * self.current_at(t_s - c.stray_delay_s)

    def ahrs_error(self) -> NDArray[np.float64]:
        """Draw the next tick's AHRS error: a world-frame rotation vector [rad].

        The bias moves as an Ornstein-Uhlenbeck process (exact discretisation), the white
        noise is drawn afresh.
        """
        c = self.config
        decay = math.exp(-c.tick_s / c.ahrs_bias_time_s)
        self._bias = (decay * self._bias + self._bias_scale * math.sqrt(1.0 - decay * decay)
                      * self._ahrs_rng.normal(0.0, 1.0, 3))
        return self._bias + self._noise_scale * self._ahrs_rng.normal(0.0, 1.0, 3)


def ahrs_attitude(attitude: NDArray[np.float64], error: NDArray[np.float64]
                  ) -> NDArray[np.float64]:
    """Return the AHRS's quaternion (x, y, z, w) of a true attitude and its world-frame error."""
    return (Rotation.from_rotvec(error) * Rotation.from_matrix(attitude)).as_quat()


def geodetic(position_enu_m: NDArray[np.float64], latitude_deg: float, longitude_deg: float,
             altitude_m: float) -> tuple[float, float, float]:
    """Return (latitude [deg], longitude [deg], altitude [m]) of a local ENU position [m].

    Flat Earth around the site (good to centimetres over a few kilometres).
    """
    east, north, up = (float(v) for v in position_enu_m)
    lat = latitude_deg + math.degrees(north / EARTH_RADIUS_M)
    lon = longitude_deg + math.degrees(east / (EARTH_RADIUS_M
                                               * math.cos(math.radians(latitude_deg))))
    return lat, lon, altitude_m + up


@dataclass(frozen=True)
class Flight:
    """A run of the flight, per tick, and its manoeuvres.

    The stamps [s], true attitudes (N, 3, 3), AHRS quaternions (N, 4), positions ENU (N, 3)
    [m], throttle, current [A], voltage [V], the stray field at the magnetometer (N, 3) body
    [T].
    """

    t_s: NDArray[np.float64]
    attitudes: NDArray[np.float64]
    ahrs_xyzw: NDArray[np.float64]
    positions_m: NDArray[np.float64]
    throttle: NDArray[np.float64]
    current_A: NDArray[np.float64]
    voltage_V: NDArray[np.float64]
    stray_T: NDArray[np.float64]
    segments: list[Segment]


def flight(config: DroneConfig = DroneConfig()) -> Flight:
    """Return the whole flight of ``config`` (what the node publishes, tick by tick)."""
    motion = DroneMotion(config)
    n = config.ticks
    attitudes = np.empty((n, 3, 3))
    quats = np.empty((n, 4))
    positions = np.empty((n, 3))
    throttle, current, voltage = np.empty(n), np.empty(n), np.empty(n)
    stray = np.empty((n, 3))
    for k in range(n):
        state = motion.advance()
        attitudes[k] = state.attitude
        quats[k] = ahrs_attitude(state.attitude, motion.ahrs_error())
        positions[k] = state.position_enu_m
        throttle[k], current[k], voltage[k] = state.throttle, state.current_A, state.voltage_V
        stray[k] = motion.stray_field(state.t_s)
    return Flight(np.arange(n) * config.tick_s, attitudes, quats, positions, throttle, current,
                  voltage, stray, motion.segments)


#: FLU to FRD (and back): x stays, y and z flip.
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])
#: The regressor channel of the battery current as the calibration names it
#: (:func:`magcal_node.calibration.models.interference.channel_name` of its source).
CURRENT_SOURCE = '/battery_state:current'


def drone_truth(config: DroneConfig, sensor: 'SensorConfig') -> dict:
    """Return the truth of a flight: what a perfect calibration in operation finds (SI).

    In the contract's form ``raw = A B_body + b + c u(t - tau)``, ``calibrated = M (raw - b
    - c u(t - tau))``: ``matrix`` ``M = A^-1``, ``offset_T`` ``b``, the mounting (the
    polar split ``M = R K``: ``rotation`` sensor to body, its roll, pitch, yaw and the
    autopilots' nearest standard orientations), and the interference term of the
    ``sensor_msgs/BatteryState`` current (negative discharging: ``c = -A d`` per unit of it)
    with its delay. Plain Python values (YAML-ready). The autopilots' names (ArduPilot
    ``COMPASS_ORIENT``, PX4 ``CAL_MAGn_ROT``) are of the rotation in FRD axes, ``T R T`` with
    ``T = diag(1, -1, -1)``: a sensor turned 45 deg to the left (yaw +45 in FLU) is their
    ``YAW_315``.
    """
    from magcal_node.calibration.models.frames import polar_split
    from magcal_node.calibration.models.geometry import (nonorthogonality_matrix,
                                                         rotation_matrix_zyx)
    from magcal_node.calibration.models.interference import channel_name
    from magcal_node.calibration.models.orientations import (ARDUPILOT_ROTATIONS, nearest_rotation,
                                                             PX4_ROTATIONS)

    a = (np.diag(sensor.sensitivity) @ nonorthogonality_matrix(sensor.nonorthogonality_rad)
         @ rotation_matrix_zyx(sensor.misalignment_rad) @ config.mounting.T)
    m = np.linalg.inv(a)
    split = polar_split(m)
    # The autopilots' enums are rotations of FRD axes (sensor and body); FLU to FRD flips y, z.
    frd = FLU_TO_FRD @ split.rotation @ FLU_TO_FRD
    ardupilot = nearest_rotation(frd, ARDUPILOT_ROTATIONS)
    px4 = nearest_rotation(frd, PX4_ROTATIONS)
    coefficient = -a @ np.asarray(config.stray_field_T_per_A, dtype=float)
    noise = np.radians(config.ahrs_noise_deg)
    bias = np.radians(config.ahrs_bias_deg)

    def listed(x) -> list:
        return np.asarray(x, dtype=float).tolist()
    return {
        'matrix': listed(m), 'offset_T': listed(sensor.offset_T), 'sensor_matrix_A': listed(a),
        'mounting': {'rotation': listed(split.rotation),
                     'rpy_deg': listed(np.degrees(split.roll_pitch_yaw)),
                     'ardupilot_orient': int(ardupilot[0]), 'px4_rot': int(px4[0]),
                     'name': ardupilot[1], 'angle_off_deg': float(ardupilot[2]),
                     'board_rotation': listed(config.mounting),
                     'board_rpy_deg': listed(config.mounting_rpy_deg)},
        'interference': [{'name': channel_name(CURRENT_SOURCE), 'source': CURRENT_SOURCE,
                          'unit': 'A', 'coefficient': listed(coefficient),
                          'delay_s': float(config.stray_delay_s)}],
        'stray_field_T_per_A': listed(config.stray_field_T_per_A),
        'ahrs': {'noise_deg': listed(config.ahrs_noise_deg),
                 'bias_deg': listed(config.ahrs_bias_deg),
                 'bias_time_s': float(config.ahrs_bias_time_s),
                 'attitude_std_rad': listed(np.sqrt(noise ** 2 + bias ** 2))},
    }
