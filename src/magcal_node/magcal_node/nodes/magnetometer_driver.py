"""ROS 2 node ``magnetometer_driver``: a three-axis magnetometer, simulated or on a serial port.

Thin plumbing: the sensor physics is :mod:`magcal_node.sensor.model`, the line protocol
:mod:`magcal_node.serial.protocol` and the port handling :mod:`magcal_node.serial.port`.

Published topics (both backends), QoS ``qos_profile_sensor_data`` (best effort, keep last 5)
or, with ``reliable:=true``, reliable keep-last 100 000 (lossless only if the subscriber asks for
reliable too and lags by less than 1000 messages; a best-effort subscriber matches either).
Measured on a 2-core machine in a simulated session at 10x: a subscriber with sensor-data
QoS (keep last 5) lost 2-12 % of the samples, one with best effort and keep last 1000 none.

- ``magnetic_field`` (sensor_msgs/MagneticField): raw, uncalibrated readings [T] in
  ``frame_id``; ``magnetic_field_covariance`` diagonal, the per-axis variance [T^2].
- ``temperature/sensor`` and ``temperature/electronics`` (sensor_msgs/Temperature) [degC].
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, reliable, every
  ``diagnostics_period_s`` of wall time; status named with the node's fully qualified name):
  the rate measured over the period (by sample stamps) against ``expected_rate_hz`` (WARN
  below 90 % of it), stale data (WARN: no sample for ``stale_timeout_s`` of wall time), the
  fraction of serial lines rejected (WARN for any in the period, ERROR for half or more: a
  port that sends only garbage), the port state (ERROR when closed) and the counters.

``backend:=sim`` subscribes ``sim/produced_field`` (geometry_msgs/Vector3Stamped, reliable,
depth 1000, from ``helmholtz_coil``) and samples it on a sim-time grid: the sample at
``k / rate_hz`` holds the latest produced field stamped at or before it
(:class:`~magcal_node.sensor.model.SampleGrid`), goes through the sensor model at that sim
time and is stamped with it. Sampling is driven by the produced field's stamps, not by a
timer, so no sample is late or doubled when /clock arrives irregularly; where produced fields
were lost (an overloaded machine) the samples in the gap are left out, never filled with a
stale field. Temperatures are sampled the same way at ``temperature_rate_hz``. A thermal
chamber (``rotating_platform``) drives them through ``sim/chamber_temperature``
(sensor_msgs/Temperature, reliable, transient local): each message sets the air of the zone
named by its frame_id (``sensor`` or ``electronics``) from its stamp on, and that zone's
temperature follows it with the sensor config's time constant
(:meth:`~magcal_node.sensor.model.SensorModel.set_chamber`). Run with
``use_sim_time:=true``. The ``rng_seed`` parameter, when not -1, replaces the sensor config's
rng_seed (one config, several noise realisations).

``backend:=serial`` reads lines from ``port`` on a reader thread (which owns the port and
reopens it with capped exponential backoff when it goes away); each line is stamped with the
node clock when it is read and queued, and a guard condition wakes the executor to parse and
publish. Garbage and partial lines are counted (``/diagnostics``, and a warning in the log)
and skipped.
"""

from __future__ import annotations

from dataclasses import replace
import queue
import sys
from typing import Sequence

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from rclpy.time import Time
from sensor_msgs.msg import MagneticField, Temperature

from ..calibration.errors import MagcalError
from ..ros.diagnostics import DiagnosticsPublisher
from ..sensor.model import load_sensor_config, SampleGrid, SensorModel
from ..serial.port import SerialLineReader
from ..serial.protocol import ExponentialBackoff, LineFormat, LineParseError
from ..ros.node_support import batch_subscription, declare_table, ParameterRow, run_node

BACKENDS = ('sim', 'serial')

#: History of the reliable publishers [messages]: ~100 s at 1 kHz, for retransmissions.
RELIABLE_HISTORY_DEPTH = 100_000
#: Bad lines logged one by one before the log only counts them.
_BAD_LINES_LOGGED = 5
#: A measured rate below this fraction of ``expected_rate_hz`` is a WARN.
RATE_TOLERANCE = 0.9
#: A period in which at least this fraction of the serial lines was rejected is an ERROR.
REJECTED_ERROR_FRACTION = 0.5


class MagnetometerDriver(Node):
    """The driver node (see the module docstring)."""

    def __init__(self) -> None:
        """Declare parameters, create the publishers, start the chosen backend."""
        super().__init__('magnetometer_driver')
        self._declare_parameters()
        self.backend = str(self.param('backend'))
        if self.backend not in BACKENDS:
            raise MagcalError(f'backend must be one of {", ".join(BACKENDS)}, '
                              f'not {self.backend!r}')
        self.frame_id = str(self.param('frame_id'))
        if self.param('reliable'):
            # A deep writer history: a sample a starved reader missed can still be resent.
            qos = QoSProfile(depth=RELIABLE_HISTORY_DEPTH,
                             reliability=ReliabilityPolicy.RELIABLE)
        else:
            qos = qos_profile_sensor_data
        self._field_pub = self.create_publisher(MagneticField, 'magnetic_field', qos)
        self._temp_pubs = {
            'sensor': self.create_publisher(Temperature, 'temperature/sensor', qos),
            'electronics': self.create_publisher(Temperature, 'temperature/electronics', qos),
        }
        self._diagnostics = DiagnosticsPublisher(self)
        self.counters = {'samples_published': 0, 'temperatures_published': 0}
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        #: Stamps [ns] of the first and last sample of the current diagnostics period, the
        #: samples in it, and the wall time [ns] of the latest sample.
        self._period: list = [None, None, 0]
        self._last_sample_wall_ns: int | None = None
        if self.backend == 'sim':
            self._impl: SimBackend | SerialBackend = SimBackend(self)
        else:
            self._impl = SerialBackend(self)
        self.create_timer(float(self.param('diagnostics_period_s')), self._publish_diagnostics,
                          clock=self._wall)

    def _declare_parameters(self) -> None:
        """Declare every parameter with its descriptor (SI units in the descriptions)."""
        self.param = declare_table(self, [
            ParameterRow('backend', 'sim',
                         "Where readings come from: 'sim' (sim/produced_field through the "
                         "sensor model) or 'serial' (a sensor on a serial port).",
                         range='sim | serial'),
            ParameterRow('frame_id', 'magnetometer', 'frame_id of the published messages.'),
            ParameterRow('reliable', False,
                         'Publish with reliable QoS (keep last 100 000) instead of sensor-data '
                         'QoS, for lossless sessions with a reliable subscriber.'),
            ParameterRow('diagnostics_period_s', 1.0,
                         'Period of /diagnostics [s, wall].', range=(0.01, 3600.0)),
            ParameterRow('expected_rate_hz', 0.0,
                         'Sample rate /diagnostics expects [Hz, by sample stamps]; 0: rate_hz '
                         'for the sim backend, not checked for serial.', range=(0.0, 100000.0)),
            ParameterRow('stale_timeout_s', 2.0,
                         'No sample for this long [s, wall] is stale data on /diagnostics.',
                         range=(0.001, 3600.0)),
            ParameterRow('sensor_config', '',
                         "sim: sensor YAML file (magcal_node/sensor/model.py keys); '' for the "
                         'built-in LEMI-011B-class defaults (= config/sensor_lemi011b.yaml).'),
            ParameterRow('rng_seed', -1,
                         "sim: RNG seed of the sensor noise; -1 keeps the sensor config's "
                         'rng_seed.', range=(-1, 2 ** 31 - 1)),
            ParameterRow('rate_hz', 100.0,
                         'sim: magnetic_field samples per second of sim time [Hz].',
                         range=(0.001, 100000.0)),
            ParameterRow('temperature_rate_hz', 10.0,
                         'sim: temperature samples per sim second [Hz].', range=(0.001, 100000.0)),
            ParameterRow('port', '/dev/ttyUSB0',
                         'serial: device path (a stable symlink is fine).'),
            ParameterRow('baud', 115200, 'serial: baud rate [1/s].', range=(50, 4000000)),
            ParameterRow('fields', ['bx', 'by', 'bz'],
                         'serial: meaning of each value of a line: bx, by, bz, temp_sensor, '
                         'temp_electronics, skip.'),
            ParameterRow('separator', ',', "serial: value separator, or 'whitespace'."),
            ParameterRow('units', 'nT',
                         'serial: unit of bx, by, bz: T, mT, uT, nT, pT, G, mG or counts.'),
            ParameterRow('counts_per_tesla', 0.0,
                         'serial: scale when units is counts [1/T].', range=(0.0, 1e30)),
            ParameterRow('measurement_noise_T', 0.0,
                         'serial: noise rms per axis [T] for the covariance (0: unknown, zeros).',
                         range=(0.0, 1.0)),
            ParameterRow('temperature_noise_C', 0.0,
                         'serial: temperature noise rms [degC] for the variance (0: unknown).',
                         range=(0.0, 100.0)),
            ParameterRow('reconnect_initial_s', 0.1,
                         'serial: first delay before reopening the port [s].',
                         range=(0.001, 3600.0)),
            ParameterRow('reconnect_max_s', 5.0,
                         'serial: cap of the doubling reopen delay [s].', range=(0.001, 3600.0)),
        ])

    # -- publishing, for the backends --------------------------------------------------

    def publish_field(self, stamp: TimeMsg, field_T: Sequence[float], variance_T2: float
                      ) -> None:
        """Publish one raw reading [T] stamped ``stamp``, with variance [T^2] per axis."""
        msg = MagneticField()
        msg.header.stamp = stamp
        msg.header.frame_id = self.frame_id
        msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (
            float(v) for v in field_T)
        msg.magnetic_field_covariance = [variance_T2, 0.0, 0.0, 0.0, variance_T2, 0.0,
                                         0.0, 0.0, variance_T2]
        self._field_pub.publish(msg)
        self.counters['samples_published'] += 1
        stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        period = self._period
        if period[0] is None:
            period[0] = stamp_ns
        period[1] = stamp_ns
        period[2] += 1
        self._last_sample_wall_ns = self._wall.now().nanoseconds

    def publish_temperature(self, which: str, stamp: TimeMsg, value_C: float,
                            variance_C2: float) -> None:
        """Publish a temperature [degC] on ``temperature/<which>``."""
        msg = Temperature()
        msg.header.stamp = stamp
        msg.header.frame_id = self.frame_id
        msg.temperature = float(value_C)
        msg.variance = float(variance_C2)
        self._temp_pubs[which].publish(msg)
        self.counters['temperatures_published'] += 1

    def _publish_diagnostics(self) -> None:
        """Publish rate, staleness and the backend's state on /diagnostics."""
        level, message, values = self._impl.diagnostics()
        problems = [message] if level != DiagnosticStatus.OK else []
        first, last, count = self._period
        self._period = [None, None, 0]
        rate = (count - 1) * 1e9 / (last - first) if count > 1 and last > first else None
        expected = float(self.param('expected_rate_hz'))
        if not expected and self.backend == 'sim':
            expected = float(self.param('rate_hz'))
        values = {**self.counters, **values, 'rate_hz': '' if rate is None else rate,
                  'expected_rate_hz': expected or 'not checked'}
        if self._last_sample_wall_ns is not None:
            quiet = (self._wall.now().nanoseconds - self._last_sample_wall_ns) * 1e-9
            values['seconds_since_last_sample'] = quiet
            if quiet > float(self.param('stale_timeout_s')):
                problems.append(f'stale: no sample for {quiet:.1f} s')
                level = max(level, DiagnosticStatus.WARN)
        if rate is not None and expected and rate < RATE_TOLERANCE * expected:
            problems.append(f'rate {rate:.3g} Hz, expected {expected:.3g} Hz')
            level = max(level, DiagnosticStatus.WARN)
        self._diagnostics.publish(level, '; '.join(problems) or message, values,
                                  hardware_id=self._impl.hardware_id)

    def destroy_node(self) -> None:
        """Stop the backend (the serial reader thread) before the node goes."""
        self._impl.close()
        super().destroy_node()


class SimBackend:
    """Sample ``sim/produced_field`` through the sensor model on a sim-time grid."""

    hardware_id = 'sim'

    def __init__(self, node: MagnetometerDriver) -> None:
        """Load the sensor config and subscribe to the produced field."""
        self._node = node
        path = str(node.get_parameter('sensor_config').value)
        config = load_sensor_config(path)
        rng_seed = int(node.get_parameter('rng_seed').value)
        if rng_seed >= 0:
            config = replace(config, rng_seed=rng_seed)
        self.model = SensorModel(config)
        self._field_grid = SampleGrid(int(round(1e9 / node.get_parameter('rate_hz').value)))
        self._temp_grid = SampleGrid(
            int(round(1e9 / node.get_parameter('temperature_rate_hz').value)))
        self._received = 0
        # A deep reader history: DDS acknowledges a sample once it is in the history, so a
        # burst waits there for this (Python) callback instead of being overwritten, which
        # would leave a gap of samples (counted as lost input) on a loaded machine.
        # In batches (ros.node_support.batch_subscription): one executor wake-up per produced field
        # cost more than the field itself, and at the coil's 1000 fields per wall second (10x)
        # the driver fell behind and the whole session waited for it.
        batch_subscription(node, Vector3Stamped, 'sim/produced_field', self._on_fields,
                           QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(
            Temperature, 'sim/chamber_temperature', self._on_chamber,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        if not node.get_parameter('use_sim_time').value:
            node.get_logger().warning('backend sim without use_sim_time:=true: samples are '
                                      'stamped with sim time all the same')
        node.get_logger().info(
            f'sim sensor {path or "(built-in LEMI-011B-class defaults)"}: '
            f'{node.get_parameter("rate_hz").value:g} Hz, noise {self.model.config.noise_T:g} T')

    def _on_fields(self, msgs: list) -> None:
        """Take a batch of produced fields, in arrival order."""
        for msg in msgs:
            self._on_field(msg)

    def _on_field(self, msg: Vector3Stamped) -> None:
        """Turn one produced field into the sensor samples whose grid times it completes."""
        self._received += 1
        stamp_ns = Time.from_msg(msg.header.stamp).nanoseconds
        field = (msg.vector.x, msg.vector.y, msg.vector.z)
        variance = self.model.field_variance_T2
        node = self._node
        for grid_ns, held in self._field_grid.push(stamp_ns, field):
            stamp = Time(nanoseconds=grid_ns).to_msg()
            node.publish_field(stamp, self.model.raw(held, grid_ns * 1e-9), variance)
        for grid_ns, _ in self._temp_grid.push(stamp_ns, None):
            stamp = Time(nanoseconds=grid_ns).to_msg()
            temps = self.model.temperatures(grid_ns * 1e-9)
            variance_c = self.model.temperature_variance_C2
            node.publish_temperature('sensor', stamp, temps.sensor_C, variance_c)
            node.publish_temperature('electronics', stamp, temps.electronics_C, variance_c)

    def _on_chamber(self, msg: Temperature) -> None:
        """Take a chamber setpoint: the air of zone frame_id from the message's stamp on."""
        zone = msg.header.frame_id
        stamp_s = Time.from_msg(msg.header.stamp).nanoseconds * 1e-9
        try:
            self.model.set_chamber(zone, stamp_s, msg.temperature)
        except ValueError as err:
            self._node.get_logger().warning(f'sim/chamber_temperature ignored: {err}')
            return
        self._node.get_logger().info(
            f'chamber {zone} air {msg.temperature:g} degC from sim time {stamp_s:g} s')

    def diagnostics(self) -> tuple[bytes, str, dict]:
        """Return level, message and values for /diagnostics."""
        values = {'produced_fields_received': self._received,
                  'sim_time_restarts': self._field_grid.restarts,
                  'samples_dropped_for_lost_input': self._field_grid.dropped}
        if self._received == 0:
            return DiagnosticStatus.WARN, 'waiting for sim/produced_field', values
        return DiagnosticStatus.OK, 'sampling', values

    def close(self) -> None:
        """Nothing to release."""


class SerialBackend:
    """Read a serial sensor off the executor thread; parse and publish on it."""

    def __init__(self, node: MagnetometerDriver) -> None:
        """Check the line format and start the reader thread."""
        self._node = node
        get = node.get_parameter
        self.format = LineFormat(fields=tuple(get('fields').value),
                                 separator=str(get('separator').value),
                                 units=str(get('units').value),
                                 counts_per_tesla=float(get('counts_per_tesla').value))
        self.hardware_id = str(get('port').value)
        self._variance = float(get('measurement_noise_T').value) ** 2
        self._temp_variance = float(get('temperature_noise_C').value) ** 2
        backoff = ExponentialBackoff(float(get('reconnect_initial_s').value),
                                     max(float(get('reconnect_initial_s').value),
                                         float(get('reconnect_max_s').value)))
        self.counts = {'lines_received': 0, 'lines_rejected': 0, 'lines_blank': 0,
                       'lines_dropped_queue_full': 0, 'port_opens': 0, 'port_losses': 0,
                       'open_failures': 0}
        self.port_open = False
        self._last_problem = ''
        #: lines_received and lines_rejected at the start of the diagnostics period.
        self._period_start = (0, 0)
        self._logged_rejected = 0
        self._warned_open_failure = False
        self._queue: queue.Queue = queue.Queue(maxsize=10000)
        self._wake = node.create_guard_condition(self._drain)
        self._reader = SerialLineReader(self.hardware_id, int(get('baud').value),
                                        self._on_line, self._on_event, backoff)
        node.get_logger().info(f'serial {self.hardware_id} at {get("baud").value} baud, '
                               f'fields {list(self.format.fields)} in {self.format.units}')
        self._reader.start()

    # Reader thread side: stamp, queue, wake the executor.

    def _on_line(self, line: bytes) -> None:
        """Queue a line with the node-clock time it was read (reader thread)."""
        self._put(('line', self._node.get_clock().now().to_msg(), line))

    def _on_event(self, kind: str, detail: str) -> None:
        """Queue a port event (reader thread)."""
        self._put(('event', kind, detail))

    def _put(self, item: tuple) -> None:
        """Queue an item and wake the executor; count what a full queue drops."""
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.counts['lines_dropped_queue_full'] += 1
        self._wake.trigger()

    # Executor side.

    def _drain(self) -> None:
        """Parse and publish everything the reader queued."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item[0] == 'line':
                self._handle_line(item[1], item[2])
            else:
                self._handle_event(item[1], item[2])

    def _handle_line(self, stamp: TimeMsg, line: bytes) -> None:
        """Publish one line's reading, or count and skip it."""
        self.counts['lines_received'] += 1
        try:
            reading = self.format.parse(line.decode('utf-8', errors='replace'))
        except LineParseError as err:
            self._reject(str(err))
            return
        if reading is None:
            self.counts['lines_blank'] += 1
            return
        node = self._node
        node.publish_field(stamp, reading.field_T, self._variance)
        if reading.temperature_sensor_C is not None:
            node.publish_temperature('sensor', stamp, reading.temperature_sensor_C,
                                     self._temp_variance)
        if reading.temperature_electronics_C is not None:
            node.publish_temperature('electronics', stamp, reading.temperature_electronics_C,
                                     self._temp_variance)

    def _reject(self, reason: str) -> None:
        """Count a bad line; log the first few one by one."""
        self.counts['lines_rejected'] += 1
        self._last_problem = reason
        if self.counts['lines_rejected'] <= _BAD_LINES_LOGGED:
            self._node.get_logger().warning(f'skipped a bad line: {reason}')

    def _handle_event(self, kind: str, detail: str) -> None:
        """Track the port state and log its changes."""
        log = self._node.get_logger()
        if kind == 'opened':
            self.port_open = True
            self._warned_open_failure = False
            self.counts['port_opens'] += 1
            log.info(f'port opened: {detail}')
        elif kind == 'lost':
            self.port_open = False
            self.counts['port_losses'] += 1
            self._last_problem = f'port lost: {detail}'
            log.warning(f'port lost ({detail}); reopening')
        elif kind == 'open_failed':
            self.counts['open_failures'] += 1
            self._last_problem = f'cannot open: {detail}'
            if not self._warned_open_failure:
                log.warning(f'cannot open {self.hardware_id}: {detail} (retrying quietly)')
                self._warned_open_failure = True
            else:
                log.debug(f'cannot open {self.hardware_id}: {detail}')
        else:  # dropped_partial, dropped_overlong
            self.counts['lines_received'] += 1
            self._reject(f'{kind}: {detail}')

    def diagnostics(self) -> tuple[bytes, str, dict]:
        """Return level, message and values for /diagnostics; log a count of bad lines."""
        rejected = self.counts['lines_rejected']
        if rejected > _BAD_LINES_LOGGED and rejected != self._logged_rejected:
            self._node.get_logger().warning(
                f'{rejected} of {self.counts["lines_received"]} lines rejected so far '
                f'(last: {self._last_problem})')
            self._logged_rejected = rejected
        lines = self.counts['lines_received'] - self._period_start[0]
        bad = rejected - self._period_start[1]
        self._period_start = (self.counts['lines_received'], rejected)
        total = self.counts['lines_received']
        values = {**self.counts, 'port_open': str(self.port_open).lower(),
                  'last_problem': self._last_problem,
                  'rejected_fraction': rejected / total if total else 0.0,
                  'rejected_fraction_in_period': bad / lines if lines else 0.0}
        if not self.port_open:
            return DiagnosticStatus.ERROR, f'port closed: {self._last_problem}', values
        if lines and bad >= REJECTED_ERROR_FRACTION * lines:
            return (DiagnosticStatus.ERROR, f'{bad} of {lines} lines rejected in the last '
                    f'period (last: {self._last_problem})', values)
        if bad:
            return (DiagnosticStatus.WARN, f'{bad} of {lines} lines rejected in the last '
                    f'period (last: {self._last_problem})', values)
        if not total:
            return DiagnosticStatus.WARN, 'port open, no lines yet', values
        return DiagnosticStatus.OK, 'reading', values

    def close(self) -> None:
        """Stop the reader thread (closes the port)."""
        self._reader.stop()


def main(args: list[str] | None = None) -> int:
    """Run the node until shutdown; return a process exit code."""
    return run_node(MagnetometerDriver, 'magnetometer_driver', args)


if __name__ == '__main__':
    sys.exit(main())
