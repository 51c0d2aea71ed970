"""ROS 2 node ``rotating_platform``: the Ørsted calibration site and the source of sim time.

Thin plumbing around :mod:`.platform_schedule` (attitudes, plateaus, timeline) and
:mod:`.geomagnetic` (the site's field from IGRF-14, crustal field, diurnal variation). No coil: the
sensor sits on a platform that turns it in the Earth's field, inside a two-zone thermal chamber.

Topics (published), the coil's contract where the names are the same:

- ``field_command`` (magcal_msgs/FieldCommand; reliable, transient local, depth
  ``2 * steps + 16``): each attitude step announced when the platform turns
  (``settled=False``) and when it has settled (``settled=True``), then the end marker
  (``step_index == step_count``). ``field`` is the field the attitude puts on the sensor
  mount at that stamp: for coverage displays only, a scalar calibration ignores it.
- ``sim/produced_field`` (geometry_msgs/Vector3Stamped; reliable, depth 1000): the true field
  at the sensor, platform frame [T], every tick (what ``magnetometer_driver`` samples).
- ``sim/site_field`` (geometry_msgs/Vector3Stamped; reliable, depth 1000): the true field at
  the site, NED frame [T], every ``site_field_period_s`` of sim time (what ``scalar_reference``
  samples; turning the platform does not change its modulus).
- ``sim/chamber_temperature`` (sensor_msgs/Temperature; reliable, transient local): the
  chamber program, published at start: one message per zone and plateau, frame_id the zone
  (``sensor`` or ``electronics``), stamp the sim time the setpoint takes effect.
- ``/clock`` (rosgraph_msgs/Clock).

Service ``~/start`` (std_srvs/Trigger): schedule the run (once per node).

Sim time as in ``helmholtz_coil``: tick ``n`` is at ``start_time_s + n * tick_s``; a steady
timer runs the ticks due by wall time at ``speed`` (``speed_until_start``, if set, before the
start and from ``idle_after_s`` after the run completed) and publishes ``/clock`` once per
wakeup; beyond ``max_ticks_per_wakeup`` ticks per wakeup sim time slips rather than stamps
bending. With ``start_at_s`` step 0 begins at that sim time
whenever the start comes early enough, so a session's timeline does not depend on when its
nodes came up.
"""

from __future__ import annotations

import sys

from geometry_msgs.msg import Vector3Stamped
from magcal_msgs.msg import FieldCommand
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Temperature
from std_srvs.srv import Trigger

from .geomagnetic import site_field, SITE_PARAMETERS
from .platform_schedule import attitudes, Plateau, PlatformSchedule, PlatformTiming
from magcal_node.ros.node_support import declare_table, ParameterRow, run_node
from .messages import answer_trigger, field_command_msg, time_msg
from .pacing import TickPacing

#: Parameters: name, default, description.
PARAMETERS: list[ParameterRow] = [
    *SITE_PARAMETERS,
    ParameterRow('attitudes', 84, 'Attitudes per plateau, spread over the sphere.'),
    ParameterRow('rng_seed', 0, 'RNG seed of the attitude set (rotation of the spiral, rolls).'),
    ParameterRow('include_axes_and_diagonals', True,
                 'Put the field along +-x, +-y, +-z and the plane diagonals among the attitudes.'),
    ParameterRow('chamber_sensor_C', [10.0, 40.0, 25.0, 10.0],
                 "Chamber setpoints of the sensor head's zone, one per plateau [degC]."),
    ParameterRow('chamber_electronics_C', [30.0, 15.0, 40.0, 20.0],
                 "Chamber setpoints of the electronics' zone, one per plateau [degC]."),
    ParameterRow('plateau_settle_s', 30.0,
                 'Thermal settling at the start of each plateau, before its first step settles '
                 '[s].'),
    ParameterRow('settle_time_s', 0.25, 'Time from a turn to settled=true [s, sim].'),
    ParameterRow('dwell_time_s', 0.5, 'Time an attitude is held once settled [s, sim].'),
    ParameterRow('start_delay_s', 5.0, 'Sim seconds from start to the first step (at least) [s].'),
    ParameterRow('align_s', 1.0,
                 'The first step begins on a whole multiple of this sim time [s].'),
    ParameterRow('site_field_period_s', 0.25,
                 'Period of sim/site_field [s, sim] (the scalar reference samples it: 4 Hz by '
                 'default).'),
    ParameterRow('start_time_s', 0.0, 'Sim time of the first tick [s].'),
    ParameterRow('start_at_s', 0.0,
                 'Sim time step 0 begins at if the start comes at least start_delay_s before it '
                 '(0: start_delay_s after the start) [s].'),
    ParameterRow('speed_until_start', 0.0,
                 'Sim seconds per wall second while no run goes on: until the start, and from '
                 'idle_after_s after the run completed (0: speed).'),
    ParameterRow('idle_after_s', 2.0,
                 'Sim time the platform keeps speed after the run completed, for the last '
                 'temperatures and scalar readings to pass its end [s, sim].'),
    ParameterRow('autostart', False, 'Start the run when the node starts.'),
    ParameterRow('tick_s', 0.01, 'Sim time step: sim/produced_field is published every tick [s].'),
    ParameterRow('speed', 10.0, 'Sim seconds per wall second.'),
    ParameterRow('wakeup_period_s', 0.005, 'Wall time between two wakeups of the tick timer [s].'),
    ParameterRow('max_ticks_per_wakeup', 50, 'Most ticks one wakeup runs before sim time slips.'),
    ParameterRow('frame_id', 'platform', 'Frame of field_command and sim/produced_field.'),
]


def _vector(stamp_ns: int, frame_id: str, values) -> Vector3Stamped:
    msg = Vector3Stamped()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = frame_id
    msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in values)
    return msg


class RotatingPlatform(TickPacing, Node):
    """The simulated platform, site and chamber (see the module docstring)."""

    def __init__(self) -> None:
        """Declare parameters, build the schedule, create publishers, service and timer."""
        super().__init__('rotating_platform')
        get = declare_table(self, PARAMETERS)
        field = site_field(get)
        ambient = field.ambient
        sensor_c, electronics_c = get('chamber_sensor_C'), get('chamber_electronics_C')
        if len(sensor_c) != len(electronics_c) or not len(sensor_c):
            raise ValueError('chamber_sensor_C and chamber_electronics_C need one setpoint '
                             'per plateau each (the same number, at least one)')
        plateaus = [Plateau(float(s), float(e)) for s, e in zip(sensor_c, electronics_c)]
        count = int(get('attitudes'))
        if count < 1:
            raise ValueError(f'attitudes must be at least 1, not {count}')
        self._tick_s = float(get('tick_s'))
        timing = PlatformTiming.from_seconds(
            self._tick_s, float(get('settle_time_s')), float(get('dwell_time_s')),
            float(get('plateau_settle_s')), float(get('start_delay_s')), float(get('align_s')))
        self._schedule = PlatformSchedule(
            attitudes(count, ambient.static_T, int(get('rng_seed')),
                      bool(get('include_axes_and_diagonals'))),
            ambient, plateaus, timing, start_ns=int(round(float(get('start_time_s')) * 1e9)))
        self._frame_id = str(get('frame_id'))
        self._site_every = max(1, int(round(float(get('site_field_period_s')) / self._tick_s)))
        self._speed = float(get('speed'))
        steps = self._schedule.step_count
        self._command_pub = self.create_publisher(
            FieldCommand, 'field_command',
            QoSProfile(depth=2 * steps + 16, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self._field_pub = self.create_publisher(Vector3Stamped, 'sim/produced_field', reliable)
        self._site_pub = self.create_publisher(Vector3Stamped, 'sim/site_field', reliable)
        self._chamber_pub = self.create_publisher(
            Temperature, 'sim/chamber_temperature',
            QoSProfile(depth=2 * len(plateaus) + 8, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self._clock_pub = self.create_publisher(ClockMsg, '/clock', 10)
        self.create_service(Trigger, '~/start', self._on_start)
        self._start_pacing(get, Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'{field.describe()}; {count} attitudes x {len(plateaus)} plateaus, '
            f'{self._schedule.duration_s():g} s of sim time at {self._speed:g}x')
        if get('autostart'):
            self._start()

    def _start(self) -> tuple[bool, str]:
        """Schedule the run (at start_at_s if that is later), publish the chamber program."""
        ok, message = self._schedule.start(self._start_at_tick)
        if ok:
            if self._pace != self._speed:
                self._set_pacing(self._speed)
            for setpoint in self._schedule.setpoints:
                msg = Temperature()
                msg.header.stamp = time_msg(setpoint.stamp_ns)
                msg.header.frame_id = setpoint.zone
                msg.temperature = setpoint.celsius
                self._chamber_pub.publish(msg)
            self.get_logger().info(f'start: {message}')
        else:
            self.get_logger().warning(f'start refused: {message}')
        return ok, message

    def _on_start(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """Start the run (never raises out of the callback)."""
        return answer_trigger('start', self._start, response)

    def _on_timer(self) -> None:
        """Run the ticks due by wall time, publish their messages, then ``/clock`` once."""
        todo = self._due()
        if todo <= 0:
            return
        stamp_ns = 0
        for _ in range(todo):
            index = self._ticks_done
            tick = self._schedule.advance()
            self._ticks_done += 1
            stamp_ns = tick.stamp_ns
            for event in tick.events:
                self._publish_command(event)
            self._field_pub.publish(_vector(stamp_ns, self._frame_id, tick.produced_field_T))
            if index % self._site_every == 0:
                self._site_pub.publish(_vector(stamp_ns, 'ned',
                                               self._schedule.ambient.at(stamp_ns * 1e-9)))
        self._clock_pub.publish(ClockMsg(clock=time_msg(stamp_ns)))
        self._pace_after_ticks()

    def _publish_command(self, event) -> None:
        """Publish one FieldCommand; log the start and the end."""
        msg = field_command_msg(event, self._frame_id)
        self._command_pub.publish(msg)
        if event.complete:
            self._sequence_completed()
            self.get_logger().info(f'sequence {event.sequence_id} complete: '
                                   f'{event.step_count} steps ({self._slipped_ticks} ticks '
                                   'slipped)')
        elif event.step_index % len(self._schedule.rotations) == 0 and not event.settled:
            plateau = self._schedule.plateaus[event.step_index // len(self._schedule.rotations)]
            self.get_logger().info(
                f'plateau: chamber sensor {plateau.sensor_C:g} degC, electronics '
                f'{plateau.electronics_C:g} degC at sim time {event.stamp_ns * 1e-9:.2f} s')


def main(args: list[str] | None = None) -> int:
    """Run the node until shutdown; return a process exit code."""
    return run_node(RotatingPlatform, 'rotating_platform', args)


if __name__ == '__main__':
    sys.exit(main())
