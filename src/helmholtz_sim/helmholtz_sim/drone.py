"""ROS 2 node ``drone``: a multirotor flying manoeuvres, as its autopilot reports them.

What a calibration in operation has of a vehicle (issue 28): its magnetometer, its AHRS
attitude, its battery current and its GPS fix. Thin plumbing around :mod:`.drone_motion` (the
manoeuvres, the load, the stray field of the current, the AHRS error), :mod:`.geomagnetic`
(the site's field: IGRF-14, crustal field, diurnal variation) and the sensor error model of
:mod:`magcal_node.sensor.model`. Per tick of ``1 / rate_hz``::

    raw = sensor(Q^T (R^T B_site(t) + d I(t - tau)), t)     R: body (FLU) to world (ENU)

Topics (published), nothing else (no ``/clock``):

- ``imu/mag`` (sensor_msgs/MagneticField): ``raw`` [T] every tick, frame ``frame_id``, the
  covariance diagonal the sensor's noise and quantization variance [T^2].
- ``imu/data`` (sensor_msgs/Imu): the AHRS orientation every tick (x, y, z, w; base_link FLU
  to ENU), its covariance diagonal the AHRS error's variance per world axis [rad^2] (bias and
  noise); no angular velocity or acceleration (their covariance[0] is -1).
- ``battery_state`` (sensor_msgs/BatteryState): voltage [V], current [A] (negative
  discharging, as the message defines it; ``current_noise_A`` rms), charge, every
  ``1 / battery_rate_hz``.
- ``gps/fix`` (sensor_msgs/NavSatFix): latitude, longitude [deg], altitude [m] with
  ``gps_noise_m`` (horizontal, vertical) rms, every ``1 / gps_rate_hz``.

Each tick publishes the attitude before the reading it covers. Stamps are ``start_time_s``
plus the sim time since the flight began (``start_time_s`` < 0: the wall clock then); the
ticks run at ``speed`` sim seconds per wall second. Every random draw is seeded
(``rng_seed``: the flight, the AHRS, the current and GPS noise; ``sensor_rng_seed``: the
magnetometer's), so a flight is the same from run to run. The flight begins
``start_delay_s`` of wall time after ``wait_for_subscribers`` subscribers are on the graph
for each of ``wait_topics`` (a recorded session: the calibration and the recorder both
have every message) and lasts ``duration_s``; then the node
logs the end and, with ``exit_at_end``, exits (status 0). ``reliable``: reliable QoS (a
recorded session: every message to every subscriber) instead of sensor-data QoS. The truth
(:func:`.drone_motion.drone_truth`) is logged at start and written to ``truth_file``.
"""

from __future__ import annotations

from dataclasses import replace
import math
import sys
import time

from builtin_interfaces.msg import Time as TimeMsg
import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState, Imu, MagneticField, NavSatFix, NavSatStatus
import yaml

from magcal_node.calibration.files.atomic_file import write_text_atomic
from magcal_node.ros.node_support import declare_table, ParameterRow, run_node
from magcal_node.sensor.model import load_sensor_config, SensorModel
from .drone_motion import (ahrs_attitude, DroneConfig, DroneMotion, drone_truth, geodetic,
                           ned_to_enu)
from .geomagnetic import site_field, SITE_PARAMETERS
from .pacing import ticks_due_from

_D = DroneConfig()
#: Most wall seconds the node waits at the end for its reliable messages to be acknowledged.
ACK_WAIT_S = 10.0

#: Parameters: name, default, description.
PARAMETERS: list[ParameterRow] = [
    *SITE_PARAMETERS,
    ParameterRow('sensor_config', '',
                 "Sensor YAML file (magcal_node's keys; '': LEMI-011B defaults)."),
    ParameterRow('sensor_rng_seed', -1,
                 "RNG seed of the sensor's noise (-1: the sensor config's rng_seed)."),
    ParameterRow('rng_seed', 0,
                 'RNG seed of the flight, the AHRS error and the current and GPS noise.'),
    ParameterRow('duration_s', _D.duration_s, 'Sim time of the flight [s].'),
    ParameterRow('rate_hz', 100.0,
                 'Magnetometer readings and AHRS attitudes per sim second [Hz].'),
    ParameterRow('battery_rate_hz', 10.0, 'BatteryState messages per sim second [Hz].'),
    ParameterRow('gps_rate_hz', 5.0, 'NavSatFix messages per sim second [Hz].'),
    ParameterRow('speed_m_s', _D.speed_m_s, 'Flight speed [m/s].'),
    ParameterRow('altitude_m', _D.altitude_m, 'Altitude of the flight above the site [m].'),
    ParameterRow('home_radius_m', _D.home_radius_m, 'Turns head home beyond this distance [m].'),
    ParameterRow('segment_s', list(_D.segment_s), 'Range of the length of a manoeuvre [s].'),
    ParameterRow('transition_s', _D.transition_s, 'Time from one manoeuvre to the next [s].'),
    ParameterRow('manoeuvre_weights', list(_D.manoeuvre_weights),
                 'Weights of cruise, turn, climb, dive, roll in the draw.'),
    ParameterRow('bank_deg', list(_D.bank_deg), 'Range of the bank of a turn [deg].'),
    ParameterRow('pitch_deg', list(_D.pitch_deg), 'Range of the pitch of a climb or dive [deg].'),
    ParameterRow('hover_throttle', _D.hover_throttle, 'Throttle of level flight (0..1).'),
    ParameterRow('throttle_swing', list(_D.throttle_swing),
                 'Range of the throttle offset drawn per manoeuvre (the motors up and down).'),
    ParameterRow('motor_time_s', _D.motor_time_s,
                 'Time constant of the motors following the throttle [s].'),
    ParameterRow('idle_current_A', _D.idle_current_A, 'Current at zero throttle (avionics) [A].'),
    ParameterRow('max_current_A', _D.max_current_A, 'Current added at full throttle [A].'),
    ParameterRow('cells', _D.cells, 'Cells of the battery in series.'),
    ParameterRow('capacity_Ah', _D.capacity_Ah, 'Capacity of the battery [Ah].'),
    ParameterRow('internal_ohm', _D.internal_ohm, 'Internal resistance of the battery [ohm].'),
    ParameterRow('current_noise_A', 0.05, 'White noise of the reported current, rms [A].'),
    ParameterRow('stray_field_T_per_A', list(_D.stray_field_T_per_A),
                 'Stray field at the magnetometer per ampere drawn, body frame [T/A].'),
    ParameterRow('stray_delay_s', _D.stray_delay_s,
                 'Delay of the stray field after the reported current [s].'),
    ParameterRow('mounting_rpy_deg', list(_D.mounting_rpy_deg),
                 'Mounting of the magnetometer, sensor to body, roll pitch yaw (R = Rz Ry Rx) '
                 '[deg].'),
    ParameterRow('ahrs_noise_deg', list(_D.ahrs_noise_deg),
                 'White noise of the AHRS attitude per world axis (x, y tilt; z heading), rms '
                 '[deg].'),
    ParameterRow('ahrs_bias_deg', list(_D.ahrs_bias_deg),
                 'Slow bias of the AHRS attitude per world axis, rms [deg].'),
    ParameterRow('ahrs_bias_time_s', _D.ahrs_bias_time_s, 'Time constant of the AHRS bias [s].'),
    ParameterRow('gps_noise_m', [1.5, 3.0],
                 'White noise of the GPS fix, horizontal and vertical, rms [m].'),
    ParameterRow('truth_file', '', "Write the flight's truth here (YAML; '': only the log)."),
    ParameterRow('reliable', False, 'Reliable QoS on every topic instead of sensor-data QoS.'),
    ParameterRow('start_time_s', -1.0,
                 'Stamp of the first reading [s] (< 0: the wall clock then).'),
    ParameterRow('wait_for_subscribers', 0,
                 'Begin once this many subscribers match each wait_topics.'),
    ParameterRow('wait_topics', ['imu/mag'],
                 'The topics whose subscribers wait_for_subscribers counts.'),
    ParameterRow('start_delay_s', 0.0,
                 'Wall time from the subscribers matched to the flight (their DDS matching) [s].'),
    ParameterRow('exit_at_end', True, 'Exit when the flight has run for duration_s.'),
    ParameterRow('speed', 1.0, 'Sim seconds per wall second.'),
    ParameterRow('wakeup_period_s', 0.005, 'Wall time between two wakeups of the tick timer [s].'),
    ParameterRow('max_ticks_per_wakeup', 50, 'Most ticks one wakeup runs before sim time slips.'),
    ParameterRow('frame_id', 'mag_link', 'frame_id of the magnetometer readings.'),
    ParameterRow('imu_frame_id', 'base_link', 'frame_id of the AHRS attitude (the body, FLU).'),
    ParameterRow('gps_frame_id', 'gps_link', 'frame_id of the GPS fix.'),
]

#: The DroneConfig fields the node's parameters set (same names).
_MOTION_FIELDS = ('duration_s', 'rng_seed', 'speed_m_s', 'altitude_m', 'home_radius_m',
                  'segment_s', 'transition_s', 'manoeuvre_weights', 'bank_deg', 'pitch_deg',
                  'hover_throttle', 'throttle_swing', 'motor_time_s', 'idle_current_A',
                  'max_current_A', 'cells', 'capacity_Ah', 'internal_ohm',
                  'stray_field_T_per_A', 'stray_delay_s', 'mounting_rpy_deg', 'ahrs_noise_deg',
                  'ahrs_bias_deg', 'ahrs_bias_time_s')


def _stamp(seconds: float) -> TimeMsg:
    """Return a ``builtin_interfaces/Time`` of ``seconds`` [s]."""
    ns = int(round(seconds * 1e9))
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def motion_config(get) -> DroneConfig:
    """Return the flight's config from the node's parameter values ``get(name)``."""
    values = {}
    for name in _MOTION_FIELDS:
        value = get(name)
        values[name] = (tuple(float(v) for v in value) if isinstance(value, (list, tuple))
                        else value)
    rate_hz = float(get('rate_hz'))
    if not rate_hz > 0.0:
        raise ValueError(f'rate_hz must be positive, not {rate_hz}')
    return DroneConfig(tick_s=1.0 / rate_hz, **values)


class Drone(Node):
    """The simulated vehicle (see the module docstring)."""

    def __init__(self) -> None:
        """Declare parameters, build the site, sensor and flight, publishers and timer."""
        super().__init__('drone')
        get = declare_table(self, PARAMETERS)
        self.site = site_field(get)
        config = load_sensor_config(str(get('sensor_config')))
        if int(get('sensor_rng_seed')) >= 0:
            config = replace(config, rng_seed=int(get('sensor_rng_seed')))
        self.sensor = SensorModel(config)
        self.motion = DroneMotion(motion_config(get))
        c = self.motion.config
        self._mounting_t = c.mounting.T
        rate_hz = 1.0 / c.tick_s
        self._every = {}
        for topic, name in (('battery', 'battery_rate_hz'), ('gps', 'gps_rate_hz')):
            hz = float(get(name))
            if not 0.0 < hz <= rate_hz:
                raise ValueError(f'{name} must be within 0..rate_hz, not {hz}')
            self._every[topic] = max(1, int(round(rate_hz / hz)))
        self._current_noise = float(get('current_noise_A'))
        self._gps_noise = [float(v) for v in get('gps_noise_m')]
        if self._current_noise < 0.0 or len(self._gps_noise) != 2 or min(self._gps_noise) < 0:
            raise ValueError('current_noise_A and gps_noise_m must not be negative')
        self._noise_rng = np.random.default_rng([c.rng_seed, 2])
        self._speed = float(get('speed'))
        if not self._speed > 0.0:
            raise ValueError(f'speed must be positive, not {self._speed}')
        self._start_time_s = float(get('start_time_s'))
        self._wait_for = int(get('wait_for_subscribers'))
        self._wait_topics = [str(t) for t in get('wait_topics')]
        self._start_delay_s = float(get('start_delay_s'))
        self._matched_at: float | None = None
        self._exit_at_end = bool(get('exit_at_end'))
        self._max_ticks = int(get('max_ticks_per_wakeup'))
        self._frames = (str(get('frame_id')), str(get('imu_frame_id')), str(get('gps_frame_id')))
        qos = (QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE)
               if get('reliable') else qos_profile_sensor_data)
        self._mag_pub = self.create_publisher(MagneticField, 'imu/mag', qos)
        self._imu_pub = self.create_publisher(Imu, 'imu/data', qos)
        self._battery_pub = self.create_publisher(BatteryState, 'battery_state', qos)
        self._gps_pub = self.create_publisher(NavSatFix, 'gps/fix', qos)
        truth = drone_truth(c, config)
        self._attitude_var = [float(v) ** 2 for v in truth['ahrs']['attitude_std_rad']]
        self._origin: tuple[float, float] | None = None   # (wall monotonic, stamp) at tick 0
        self._slipped = 0
        self.done = False
        self.create_timer(max(c.tick_s / self._speed, float(get('wakeup_period_s'))),
                          self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._log_truth(truth, str(get('truth_file')))

    def _log_truth(self, truth: dict, path: str) -> None:
        """Log the site and the truth; write it to ``path`` (when given) with the site."""
        c = self.motion.config
        site = self.site
        self.get_logger().info(
            f'{site.describe()}; {c.duration_s:g} s of flight at {1.0 / c.tick_s:g} Hz, '
            f'{self._speed:g}x')
        term = truth['interference'][0]
        self.get_logger().info(
            'truth: calibrated = M (raw - b - c u(t - tau)), b = '
            + ' '.join(f'{v * 1e9:.3f}' for v in truth['offset_T']) + ' nT, M = '
            + np.array2string(np.array(truth['matrix']), precision=9,
                              separator=', ').replace('\n', '')
            + f' (body frame); c_{term["name"]} = '
            + ' '.join(f'{v * 1e9:.3f}' for v in term['coefficient'])
            + f' nT/A, tau = {term["delay_s"]:g} s; mounting {truth["mounting"]["name"]} '
            f'(ArduPilot COMPASS_ORIENT {truth["mounting"]["ardupilot_orient"]}, '
            f'{truth["mounting"]["angle_off_deg"]:.2f} deg off it)')
        if path:
            main = site.main_T
            doc = {'kind': 'drone_truth', **truth,
                   'site': {'latitude_deg': site.site.latitude_deg,
                            'longitude_deg': site.site.longitude_deg,
                            'altitude_m': site.site.altitude_m,
                            'date': site.date.isoformat()},
                   'field': {'igrf_enu_T': ned_to_enu(main).tolist(),
                             'crustal_enu_T': ned_to_enu(
                                 np.asarray(site.ambient.crustal_T)).tolist(),
                             'diurnal_amplitude_enu_T': ned_to_enu(
                                 np.asarray(site.ambient.diurnal_amplitude_T)).tolist()},
                   'sensor_config': {k: (list(v) if isinstance(v, tuple) else v)
                                     for k, v in vars(self.sensor.config).items()},
                   'flight': {'duration_s': c.duration_s, 'rate_hz': 1.0 / c.tick_s,
                              'rng_seed': c.rng_seed,
                              'manoeuvres': [s.kind for s in self.motion.segments]}}
            write_text_atomic(path, yaml.safe_dump(doc, sort_keys=False))

    def _on_timer(self) -> None:
        """Run the ticks due by wall time and publish their messages."""
        if self.done:
            return
        if self._origin is None:
            if self._matched_at is None:
                if any(self.count_subscribers(t) < self._wait_for for t in self._wait_topics):
                    return
                self._matched_at = time.monotonic()
            if time.monotonic() - self._matched_at < self._start_delay_s:
                return
            stamp0 = self._start_time_s if self._start_time_s >= 0.0 else time.time()
            self._origin = (time.monotonic(), stamp0)
            self.get_logger().info(f'flight begins at stamp {stamp0:.3f} s')
        todo, self._slipped, self._origin = ticks_due_from(
            self._origin, self.motion.config.tick_s, self._speed, self.motion.tick,
            self._max_ticks, self._slipped, self.get_logger().warning)
        stamp0 = self._origin[1]
        for _ in range(todo):
            if self.motion.tick >= self.motion.config.ticks:
                self._finish()
                return
            self._tick(stamp0)

    def _tick(self, stamp0: float) -> None:
        """Advance the flight one tick and publish what is due at it."""
        motion = self.motion
        tick = motion.tick
        state = motion.advance()
        t_s = state.t_s
        stamp = _stamp(stamp0 + t_s)
        quat = ahrs_attitude(state.attitude, motion.ahrs_error())
        imu = Imu()
        imu.header.stamp = stamp
        imu.header.frame_id = self._frames[1]
        imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = (
            float(v) for v in quat)
        var = self._attitude_var
        imu.orientation_covariance = [var[0], 0.0, 0.0, 0.0, var[1], 0.0, 0.0, 0.0, var[2]]
        imu.angular_velocity_covariance[0] = -1.0
        imu.linear_acceleration_covariance[0] = -1.0
        self._imu_pub.publish(imu)
        world = ned_to_enu(self.site.ambient.at(t_s))
        body = state.attitude.T @ world + motion.stray_field(t_s)
        raw = self.sensor.raw(self._mounting_t @ body, t_s)
        msg = MagneticField()
        msg.header.stamp = stamp
        msg.header.frame_id = self._frames[0]
        msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (
            float(v) for v in raw)
        variance = self.sensor.field_variance_T2
        msg.magnetic_field_covariance = [variance, 0.0, 0.0, 0.0, variance, 0.0,
                                         0.0, 0.0, variance]
        self._mag_pub.publish(msg)
        if tick % self._every['battery'] == 0:
            self._battery_pub.publish(self._battery(state, stamp))
        if tick % self._every['gps'] == 0:
            self._gps_pub.publish(self._fix(state, stamp))

    def _battery(self, state, stamp: TimeMsg) -> BatteryState:
        """Return the BatteryState of ``state`` (current negative discharging, with noise)."""
        c = self.motion.config
        msg = BatteryState()
        msg.header.stamp = stamp
        msg.voltage = float(state.voltage_V)
        msg.current = float(-state.current_A
                            + self._current_noise * self._noise_rng.normal())
        msg.temperature = math.nan
        msg.charge = float(state.charge * c.capacity_Ah)
        msg.capacity = msg.design_capacity = float(c.capacity_Ah)
        msg.percentage = float(state.charge)
        msg.power_supply_status = BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
        msg.power_supply_health = BatteryState.POWER_SUPPLY_HEALTH_GOOD
        msg.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO
        msg.present = True
        return msg

    def _fix(self, state, stamp: TimeMsg) -> NavSatFix:
        """Return the NavSatFix of ``state`` (with the GPS noise)."""
        site = self.site.site
        horizontal, vertical = self._gps_noise
        noisy = state.position_enu_m + self._noise_rng.normal(0.0, 1.0, 3) * np.array(
            [horizontal, horizontal, vertical])
        msg = NavSatFix()
        msg.header.stamp = stamp
        msg.header.frame_id = self._frames[2]
        msg.status.status = NavSatStatus.STATUS_FIX
        msg.status.service = NavSatStatus.SERVICE_GPS
        msg.latitude, msg.longitude, msg.altitude = geodetic(
            noisy, site.latitude_deg, site.longitude_deg, site.altitude_m)
        msg.position_covariance = [horizontal ** 2, 0.0, 0.0, 0.0, horizontal ** 2, 0.0,
                                   0.0, 0.0, vertical ** 2]
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
        return msg

    def _finish(self) -> None:
        """Log the end of the flight; exit if asked to, once every subscriber has it all.

        With reliable QoS the node waits (at most ``ACK_WAIT_S``) until every message is
        acknowledged: a process that exits at once can take its last messages with it, and a
        recorded session's bag and live fit must hold the same ones.
        """
        self.done = True
        c = self.motion.config
        acked = all(pub.wait_for_all_acked(Duration(seconds=ACK_WAIT_S))
                    for pub in (self._imu_pub, self._mag_pub, self._battery_pub, self._gps_pub))
        self.get_logger().info(f'flight complete: {self.motion.tick} readings in '
                               f'{self.motion.tick * c.tick_s:g} s of sim time '
                               f'({self._slipped} ticks slipped)'
                               + ('' if acked else f'; not every message was acknowledged '
                                  f'within {ACK_WAIT_S:g} s'))
        if self._exit_at_end:
            rclpy.try_shutdown(context=self.context)


def main(args: list[str] | None = None) -> int:
    """Run the node until shutdown or the end of the flight; return a process exit code."""
    return run_node(Drone, 'drone', args)


if __name__ == '__main__':
    sys.exit(main())
