"""ROS 2 node ``tumbling_robot``: a robot's magnetometer, turned by hand in the Earth's field.

What a user without a coil has: a robot whose IMU publishes its magnetometer, nothing else.
Thin plumbing around :mod:`.tumble_motion` (the hand's smooth random motion, its pauses and
the gap around upside down), :mod:`.geomagnetic` (the site's field: IGRF-14, crustal field,
diurnal variation, as in the Ørsted scenario) and the sensor error model of
:mod:`magcal_node.sensor.model` (hard and soft iron: offsets, sensitivities,
non-orthogonality, misalignment; noise, non-linearity, quantization). Per tick::

    raw = sensor(R(t)^T B_site(t), t)          R: body (REP-103) to NED, B_site NED [T]

Topics (published), and nothing else (no ``/clock``, no truth):

- ``imu/mag`` (sensor_msgs/MagneticField; sensor-data QoS): ``raw`` [T] every tick, frame
  ``frame_id``, the covariance diagonal the sensor's noise and quantization variance [T^2].
- ``temperature/sensor`` (sensor_msgs/Temperature; sensor-data QoS): the sensor temperature
  [degC] every ``1 / temperature_rate_hz`` of sim time (the name the magnetometer driver
  uses).

Stamps are ``start_time_s`` plus the sim time since the motion began (``start_time_s`` < 0:
the wall clock when it began, as a robot stamps its readings); the ticks run at ``speed`` sim
seconds per wall second, as in the other sim nodes. The motion begins once
``wait_for_subscribers`` subscribers match ``imu/mag`` and lasts ``duration_s``; then the node
logs the end and, with ``exit_at_end``, exits (status 0). The truth (offsets, matrix) is
logged at start; a test computes it from the sensor config
(:func:`magcal_node.sensor.model.calibration_truth`).
"""

from __future__ import annotations

from dataclasses import replace
import sys
import time

from builtin_interfaces.msg import Time as TimeMsg
import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import MagneticField, Temperature

from magcal_node.ros.node_support import declare_table, ParameterRow, run_node
from magcal_node.sensor.model import calibration_truth, load_sensor_config, SensorModel
from .geomagnetic import site_field, SITE_PARAMETERS
from .tumble_motion import TumbleConfig, TumbleMotion
from .pacing import ticks_due_from

#: Parameters: name, default, description.
PARAMETERS: list[ParameterRow] = [
    *SITE_PARAMETERS,
    ParameterRow('sensor_config', '',
                 "Sensor YAML file (magcal_node's keys; '': LEMI-011B defaults)."),
    ParameterRow('sensor_rng_seed', -1,
                 "RNG seed of the sensor's noise (-1: the sensor config's rng_seed)."),
    ParameterRow('rng_seed', 0, 'RNG seed of the motion (heading, random walk, pauses).'),
    ParameterRow('duration_s', 45.0, 'Sim time the robot is turned for [s].'),
    ParameterRow('rate_hz', 100.0, 'Magnetometer readings per sim second [Hz].'),
    ParameterRow('temperature_rate_hz', 1.0, 'Temperature readings per sim second [Hz].'),
    ParameterRow('rate_rad_s', 1.0, 'Angular velocity of the random walk, rms per axis [rad/s].'),
    ParameterRow('max_rate_rad_s', 1.8, 'Most angular velocity of the hand [rad/s].'),
    ParameterRow('walk_time_s', 1.5, 'Time constant of the random walk [s].'),
    ParameterRow('hand_time_s', 0.25, 'Time constant of the hand following the walk [s].'),
    ParameterRow('turn_s', [3.0, 6.0], 'Range of the time turned between two pauses [s].'),
    ParameterRow('pause_s', [0.8, 1.6], 'Range of the length of a pause (held still) [s].'),
    ParameterRow('ramp_s', 0.4, 'Time to slow into a pause and to speed out of it [s].'),
    ParameterRow('gap_axis', [0.0, 0.0, 1.0],
                 "Body axis that never points down (the robot's up)."),
    ParameterRow('gap_half_angle_deg', 30.0,
                 'Half-angle of the cap around down that gap_axis never enters [deg].'),
    ParameterRow('steer_margin_deg', 10.0,
                 'Tilt over which the hand turns back before the gap [deg].'),
    ParameterRow('start_time_s', -1.0,
                 'Stamp of the first reading [s] (< 0: the wall clock then).'),
    ParameterRow('wait_for_subscribers', 0, 'Begin once this many subscribers match imu/mag.'),
    ParameterRow('exit_at_end', True, 'Exit when the motion has run for duration_s.'),
    ParameterRow('speed', 1.0, 'Sim seconds per wall second.'),
    ParameterRow('wakeup_period_s', 0.005, 'Wall time between two wakeups of the tick timer [s].'),
    ParameterRow('max_ticks_per_wakeup', 50, 'Most ticks one wakeup runs before sim time slips.'),
    ParameterRow('frame_id', 'imu_link', 'frame_id of the published messages.'),
]


def _stamp(seconds: float) -> TimeMsg:
    """Return a ``builtin_interfaces/Time`` of ``seconds`` [s]."""
    ns = int(round(seconds * 1e9))
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class TumblingRobot(Node):
    """The simulated robot (see the module docstring)."""

    def __init__(self) -> None:
        """Declare parameters, build the site, sensor and motion, create publishers, timer."""
        super().__init__('tumbling_robot')
        get = declare_table(self, PARAMETERS)
        field = site_field(get)
        self.ambient = field.ambient
        config = load_sensor_config(str(get('sensor_config')))
        if int(get('sensor_rng_seed')) >= 0:
            config = replace(config, rng_seed=int(get('sensor_rng_seed')))
        self.sensor = SensorModel(config)
        rate_hz, temp_hz = float(get('rate_hz')), float(get('temperature_rate_hz'))
        if not rate_hz > 0.0 or not temp_hz > 0.0:
            raise ValueError('rate_hz and temperature_rate_hz must be positive')
        self.motion = TumbleMotion(TumbleConfig(
            tick_s=1.0 / rate_hz, duration_s=float(get('duration_s')),
            rng_seed=int(get('rng_seed')),
            rate_rad_s=float(get('rate_rad_s')), max_rate_rad_s=float(get('max_rate_rad_s')),
            walk_time_s=float(get('walk_time_s')), hand_time_s=float(get('hand_time_s')),
            turn_s=tuple(float(v) for v in get('turn_s')),
            pause_s=tuple(float(v) for v in get('pause_s')), ramp_s=float(get('ramp_s')),
            gap_axis=tuple(float(v) for v in get('gap_axis')),
            gap_half_angle_deg=float(get('gap_half_angle_deg')),
            steer_margin_deg=float(get('steer_margin_deg'))))
        self._temp_every = max(1, int(round(rate_hz / temp_hz)))
        self._speed = float(get('speed'))
        if not self._speed > 0.0:
            raise ValueError(f'speed must be positive, not {self._speed}')
        self._start_time_s = float(get('start_time_s'))
        self._wait_for = int(get('wait_for_subscribers'))
        self._exit_at_end = bool(get('exit_at_end'))
        self._max_ticks = int(get('max_ticks_per_wakeup'))
        self._frame_id = str(get('frame_id'))
        self._field_pub = self.create_publisher(MagneticField, 'imu/mag', qos_profile_sensor_data)
        self._temp_pub = self.create_publisher(Temperature, 'temperature/sensor',
                                               qos_profile_sensor_data)
        self._origin: tuple[float, float] | None = None   # (wall monotonic, stamp) at tick 0
        self._slipped = 0
        self.done = False
        tick_s = self.motion.config.tick_s
        self.create_timer(max(tick_s / self._speed, float(get('wakeup_period_s'))),
                          self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        truth = calibration_truth(config)
        self.get_logger().info(
            f'{field.describe()}; '
            f'{self.motion.config.duration_s:g} s of sim time at {rate_hz:g} Hz, '
            f'{self._speed:g}x; gap: {self.motion.config.gap_half_angle_deg:g} deg around down')
        self.get_logger().info(
            'truth: calibrated = M (raw - b), b = '
            + ' '.join(f'{v * 1e9:.3f}' for v in truth.offset) + ' nT, M = '
            + np.array2string(truth.matrix, precision=9, separator=', ').replace('\n', '')
            + ' (body frame), M without the mounting = '
            + np.array2string(truth.matrix_intrinsic, precision=9,
                              separator=', ').replace('\n', ''))

    def _on_timer(self) -> None:
        """Run the ticks due by wall time and publish their readings."""
        if self.done:
            return
        if self._origin is None:
            if self.count_subscribers('imu/mag') < self._wait_for:
                return
            stamp0 = self._start_time_s if self._start_time_s >= 0.0 else time.time()
            self._origin = (time.monotonic(), stamp0)
            self.get_logger().info(f'turning begins at stamp {stamp0:.3f} s')
        tick_s = self.motion.config.tick_s
        todo, self._slipped, self._origin = ticks_due_from(
            self._origin, tick_s, self._speed, self.motion.tick, self._max_ticks,
            self._slipped, self.get_logger().warning)
        stamp0 = self._origin[1]
        variance = self.sensor.field_variance_T2
        for _ in range(todo):
            if self.motion.tick >= self.motion.config.ticks:
                self._finish()
                return
            t_s = self.motion.tick * tick_s
            attitude = self.motion.advance()
            field = attitude.T @ self.ambient.at(t_s)
            raw = self.sensor.raw(field, t_s)
            msg = MagneticField()
            msg.header.stamp = _stamp(stamp0 + t_s)
            msg.header.frame_id = self._frame_id
            msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (
                float(v) for v in raw)
            msg.magnetic_field_covariance = [variance, 0.0, 0.0, 0.0, variance, 0.0,
                                             0.0, 0.0, variance]
            self._field_pub.publish(msg)
            if (self.motion.tick - 1) % self._temp_every == 0:
                temp = Temperature()
                temp.header = msg.header
                temp.temperature = float(self.sensor.temperatures(t_s).sensor_C)
                temp.variance = float(self.sensor.temperature_variance_C2)
                self._temp_pub.publish(temp)

    def _finish(self) -> None:
        """Log the end of the motion; exit if asked to."""
        self.done = True
        self.get_logger().info(f'tumble complete: {self.motion.tick} readings in '
                               f'{self.motion.tick * self.motion.config.tick_s:g} s of sim time '
                               f'({self._slipped} ticks slipped)')
        if self._exit_at_end:
            rclpy.try_shutdown(context=self.context)


def main(args: list[str] | None = None) -> int:
    """Run the node until shutdown or the end of the motion; return a process exit code."""
    return run_node(TumblingRobot, 'tumbling_robot', args)


if __name__ == '__main__':
    sys.exit(main())
