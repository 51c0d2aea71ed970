"""ROS 2 node ``orbit``: a satellite in low Earth orbit with its magnetometers and star camera.

Thin plumbing around :mod:`.orbit_scenario` (parameters), :mod:`.orbit_spacecraft` (the
readings) and :mod:`.orbit_model` (orbit from a TLE through sgp4, Sun and eclipses, IGRF-14
and the field it lacks, attitude; the frames are stated there). Every reading ``k`` is at
``start_unix_s + k * period_s`` (UTC Unix time in the stamps: the session's stamps are real
dates).

Topics (all reliable; the per-reading ones depth 2000, so a session loses nothing):

- ``magnetic_field`` (sensor_msgs/MagneticField, frame ``fluxgate``): raw fluxgate [T].
- ``scalar_field`` (magcal_msgs/ScalarField, frame ``overhauser``): the Overhauser [T].
- ``star_camera/attitude`` (geometry_msgs/QuaternionStamped, frame ``teme``): the camera's
  attitude, camera -> TEME (xyzw), with its noise.
- ``orbit/field_model`` (geometry_msgs/Vector3Stamped, frame ``teme``): IGRF-14 at the
  satellite in TEME [T], what a vector fit is given, every ``slow_every`` readings (it is
  smooth: a cubic spline through 10 s samples is good to < 0.01 nT).
- ``magnetorquer/current`` (geometry_msgs/Vector3Stamped, frame ``magnetorquer``): the three
  coil currents x, y, z [A], at the reading where any of them changed and every
  ``slow_every`` readings (housekeeping on change: the currents hold between messages).
- ``temperature/sensor``, ``temperature/electronics`` (sensor_msgs/Temperature): every
  ``slow_every`` readings [degC].

Flow control (``flow_control``, set by ``magcal session``): the node subscribes to
``orbit/received`` (std_msgs/UInt64, the readings the session's collector has taken) and
stays at most ``max_lead`` readings ahead of it. A reliable publisher's bounded history
otherwise drops what a busy subscriber has not acknowledged yet (it did, at 500x on this
2-core machine).

Service ``~/start`` (std_srvs/Trigger): begin publishing (once; ``autostart`` starts at
once). The readings go out at ``speed`` sim seconds per wall second, computed ahead in chunks
of :data:`CHUNK` readings; a wakeup that is late publishes what is due (at most
``max_per_wakeup``), so sim time slips rather than readings being lost. When the last reading
is out the node logs ``orbit complete`` and keeps running until stopped.
"""

from __future__ import annotations

import sys
import time

from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
from magcal_msgs.msg import ScalarField
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import MagneticField, Temperature
from std_msgs.msg import UInt64
from std_srvs.srv import Trigger

from magcal_node.ros.node_support import declare_table, ParameterRow, run_node
from .messages import answer_trigger, time_msg
from .orbit_scenario import build_spacecraft, PARAMETERS as SCENARIO_PARAMETERS

#: Readings computed at once (the field model's evaluation has a fixed cost per call).
CHUNK = 1800

PARAMETERS: list[ParameterRow] = [
    *SCENARIO_PARAMETERS,
    ParameterRow('speed', 600.0, 'Sim seconds per wall second.'),
    ParameterRow('wakeup_period_s', 0.02,
                 'Wall time between two wakeups of the publishing timer [s].'),
    ParameterRow('max_per_wakeup', 200, 'Most readings one wakeup publishes.'),
    ParameterRow('autostart', False, 'Start publishing when the node starts.'),
    ParameterRow('slow_every', 10, 'Readings per field-model and temperature message (one in N).'),
    ParameterRow('flow_control', False, 'Stay at most max_lead readings ahead of orbit/received.'),
    ParameterRow('max_lead', 1000, 'Readings the node may be ahead of orbit/received.'),
]

#: Topics: name -> message type (for the session and the recorder).
TOPICS = {
    '/magnetic_field': 'sensor_msgs/msg/MagneticField',
    '/scalar_field': 'magcal_msgs/msg/ScalarField',
    '/star_camera/attitude': 'geometry_msgs/msg/QuaternionStamped',
    '/orbit/field_model': 'geometry_msgs/msg/Vector3Stamped',
    '/magnetorquer/current': 'geometry_msgs/msg/Vector3Stamped',
    '/temperature/sensor': 'sensor_msgs/msg/Temperature',
    '/temperature/electronics': 'sensor_msgs/msg/Temperature',
}


class Orbit(Node):
    """The simulated satellite (see the module docstring)."""

    def __init__(self) -> None:
        """Declare parameters, build the spacecraft, create publishers, service and timer."""
        super().__init__('orbit')
        get = declare_table(self, PARAMETERS)
        self._craft = build_spacecraft(get)
        self._speed = float(get('speed'))
        if not self._speed > 0.0:
            raise ValueError(f'speed must be positive, not {self._speed:g}')
        self._every = max(1, int(get('slow_every')))
        self._lead = max(1, int(get('max_lead'))) if get('flow_control') else None
        self._received = 0
        self._last_current = None
        self._max = max(1, int(get('max_per_wakeup')))
        qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
        self._pub = {
            'mag': self.create_publisher(MagneticField, 'magnetic_field', qos),
            'scalar': self.create_publisher(ScalarField, 'scalar_field', qos),
            'camera': self.create_publisher(QuaternionStamped, 'star_camera/attitude', qos),
            'model': self.create_publisher(Vector3Stamped, 'orbit/field_model', qos),
            'current': self.create_publisher(Vector3Stamped, 'magnetorquer/current', qos),
            'ts': self.create_publisher(Temperature, 'temperature/sensor', qos),
            'ta': self.create_publisher(Temperature, 'temperature/electronics', qos),
        }
        self.create_service(Trigger, '~/start', self._on_start)
        if self._lead is not None:
            self.create_subscription(UInt64, 'orbit/received', self._on_received, 10)
        self._started_at = None
        self._done = 0
        self._chunk = None
        self._chunk_start = 0
        self._slipped = 0
        self._waited = 0
        self.create_timer(float(get('wakeup_period_s')), self._on_timer)
        craft = self._craft
        self.get_logger().info(
            f'orbit: {craft.readings} readings every {craft.period_s:g} s from Unix time '
            f'{craft.start_unix_s:.0f}, eclipse fraction {craft.eclipse_fraction:.3f}, '
            f'attitude {craft.orbit.attitude_mode}, at {self._speed:g}x')
        if get('autostart'):
            self._start()

    def _start(self) -> tuple[bool, str]:
        if self._started_at is not None:
            return False, 'already started'
        self._started_at = time.monotonic()
        return True, f'publishing {self._craft.readings} readings'

    def _on_start(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """Start publishing (never raises out of the callback)."""
        return answer_trigger('start', self._start, response)

    def _on_received(self, msg: UInt64) -> None:
        self._received = max(self._received, int(msg.data))

    def _reading(self, k: int):
        """Return the chunk holding reading ``k`` and k's index in it."""
        if self._chunk is None or not self._chunk_start <= k < self._chunk_start + CHUNK:
            self._chunk_start = (k // CHUNK) * CHUNK
            end = min(self._chunk_start + CHUNK, self._craft.readings)
            self._chunk = self._craft.readings_between(self._chunk_start, end)
        return self._chunk, k - self._chunk_start

    def _on_timer(self) -> None:
        """Publish the readings due by wall time (at most ``max_per_wakeup``)."""
        if self._started_at is None or self._done >= self._craft.readings:
            return
        due = int((time.monotonic() - self._started_at) * self._speed / self._craft.period_s)
        due = min(due + 1, self._craft.readings)
        todo = due - self._done
        if todo > self._max:
            self._slipped += todo - self._max
            self._started_at += (todo - self._max) * self._craft.period_s / self._speed
            todo = self._max
        if self._lead is not None:
            allowed = self._received + self._lead - self._done
            if todo > allowed:
                # waiting for the collector: the pace's origin moves, sim time slips
                self._started_at += (todo - max(allowed, 0)) * self._craft.period_s / \
                    self._speed
                self._waited += todo - max(allowed, 0)
                todo = max(allowed, 0)
        for _ in range(todo):
            self._publish(self._done)
            self._done += 1
        if self._done >= self._craft.readings:
            self.get_logger().info(
                f'orbit complete: {self._done} readings published ({self._slipped} readings '
                f'late, {self._waited} held for the collector: sim time slipped)')

    def _publish(self, k: int) -> None:
        """Publish reading ``k`` on every topic."""
        chunk, i = self._reading(k)
        stamp = time_msg(int(round(chunk.time[i] * 1e9)))
        mag = MagneticField()
        mag.header.stamp, mag.header.frame_id = stamp, 'fluxgate'
        mag.magnetic_field.x, mag.magnetic_field.y, mag.magnetic_field.z = (
            float(v) for v in chunk.raw[i])
        self._pub['mag'].publish(mag)
        scalar = ScalarField()
        scalar.header.stamp, scalar.header.frame_id = stamp, 'overhauser'
        scalar.field = float(chunk.scalar[i])
        scalar.variance = float(self._craft.craft.scalar_noise_T ** 2)
        self._pub['scalar'].publish(scalar)
        camera = QuaternionStamped()
        camera.header.stamp, camera.header.frame_id = stamp, 'teme'
        q = camera.quaternion
        q.x, q.y, q.z, q.w = (float(v) for v in chunk.attitude[i])
        self._pub['camera'].publish(camera)
        slow = k % self._every == 0 or k == self._craft.readings - 1
        current = tuple(float(v) for v in chunk.current[i])
        for key, frame, values, due in (
                ('model', 'teme', chunk.field_model[i], slow),
                ('current', 'magnetorquer', current, slow or current != self._last_current)):
            if not due:
                continue
            msg = Vector3Stamped()
            msg.header.stamp, msg.header.frame_id = stamp, frame
            msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in values)
            self._pub[key].publish(msg)
        self._last_current = current
        if slow:
            for key, frame, value in (('ts', 'sensor', chunk.temperature_sensor[i]),
                                      ('ta', 'electronics', chunk.temperature_electronics[i])):
                msg = Temperature()
                msg.header.stamp, msg.header.frame_id = stamp, frame
                msg.temperature = float(value)
                msg.variance = float(self._craft.sensor.temperature_noise_C ** 2)
                self._pub[key].publish(msg)


def main(args: list[str] | None = None) -> int:
    """Run the node until shutdown; return a process exit code."""
    return run_node(Orbit, 'orbit', args)


if __name__ == '__main__':
    sys.exit(main())
