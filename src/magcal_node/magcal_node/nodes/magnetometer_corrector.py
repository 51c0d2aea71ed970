"""ROS 2 node ``magnetometer_corrector``: a saved calibration applied to the live stream.

What a robot runs every day. The math is :mod:`magcal_node.deploy.correction` (shared with the
calibration node and ``magcal apply``); this is the plumbing.

- parameter ``calibration_file`` (read at start-up; a missing, malformed or unusable file is
  one fatal line and exit 1), ``output_frame`` (``sensor``: b and K, the readings' frame;
  ``reference``: all of M, stamped with the calibration's ``reference_frame_id``),
  ``temperature_timeout_s``, ``temperature_std_C``, ``regressor_timeout_s``,
  ``interference_sources``, ``reliable_input``, ``diagnostics_period_s``.
- in  ``magnetic_field`` (sensor_msgs/MagneticField, sensor-data QoS, or reliable with
  ``reliable_input``): raw readings [T].
- in  ``temperature/sensor``, ``temperature/electronics`` (sensor_msgs/Temperature) [degC]:
  used by an Ørsted calibration only, the latest of each within ``temperature_timeout_s``
  of the reading (by message stamps).
- in  each interference term's channel (a fit in operation): the term's ``source``
  ``TOPIC:FIELD`` (or the one ``interference_sources`` gives it, ``NAME=TOPIC[:FIELD]``; a
  bare ``TOPIC`` is a ``sensor_msgs/BatteryState``'s ``current``), sensor-data QoS,
  subscribed once the graph shows the topic's type: a numeric field of any message type
  installed here (``[i]`` indexes an array, dots a nested message), stamped by its header
  (a message without one by this node's clock on arrival). Buffered; a reading stamped ``t``
  takes it at ``t - tau`` (:mod:`magcal_node.deploy.regressors`). A channel stale by more than
  ``regressor_timeout_s`` or missing is taken at the term's reference value with a widened
  covariance, and ``/diagnostics`` says so (WARN), as for a stale temperature.
- out ``magnetic_field/calibrated`` (sensor_msgs/MagneticField, reliable): corrected field
  [T], covariance ``A Σ A^T + J P J^T`` [T^2], the input's stamp.
- out ``/diagnostics``: the calibration file in use and its age, temperature freshness.
- service ``~/load_calibration`` (magcal_msgs/LoadCalibration): swap the file at run time;
  a refused file leaves the old calibration in use.

Readings of another frame than the calibration's ``frame_id`` are not corrected (counted,
and a warning on ``/diagnostics``); so are non-finite readings.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import sys
from typing import Any, Optional

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import MagneticField, Temperature

from magcal_msgs.srv import LoadCalibration

from ..calibration.errors import MagcalError
from ..calibration.files.persistence import load_calibration
from ..deploy.correction import (correct_stream, Correction, CorrectionError, LatestTemperatures,
                                 OUTPUT_FRAMES, TEMPERATURE_STD_C, TEMPERATURE_TIMEOUT_S,
                                 TEMPERATURES)
from ..deploy.regressors import (field_value, LatestRegressors, parse_source, REGRESSOR_TIMEOUT_S,
                                 RegressorSourceError)
from ..ingest.messages import stamp_to_seconds
from ..ros.conversions import field_msg, field_readings
from ..ros.diagnostics import age_s, describe_age, DiagnosticsPublisher, ERROR, OK, WARN
from ..ros.node_support import batch_subscription, declare_table, ParameterRow, run_node

#: History of the reliable subscriptions and of the corrected stream [messages].
RELIABLE_DEPTH = 1000
#: Wall seconds between looks at the graph for the types of channels not subscribed yet.
GRAPH_PERIOD_S = 0.5


@dataclasses.dataclass
class InUse:
    """The calibration in use: its correction, file and when it was loaded."""

    correction: Correction
    path: str
    #: Per interference term (in order): (topic, field), or the reason it cannot be read.
    channels: list[tuple[str, str] | str] = dataclasses.field(default_factory=list)


#: The node's parameters (all read-only), as declare_table.
PARAMETERS = (
    ParameterRow('calibration_file', '',
                 'The calibration YAML to apply (required; ~/load_calibration swaps it).'),
    ParameterRow('output_frame', 'sensor',
                 "'sensor': apply b and K (M = R K), keep the readings' frame_id and axes; "
                 "'reference': apply all of M, stamp the calibration's reference_frame_id."),
    ParameterRow('temperature_timeout_s', TEMPERATURE_TIMEOUT_S,
                 'Ørsted: a temperature more than this [s] from the reading (message stamps) '
                 'is stale; the reference temperature is used instead.', range=(0.0, 1e9)),
    ParameterRow('temperature_std_C', TEMPERATURE_STD_C,
                 'Ørsted: 1-sigma uncertainty [degC] of a stale or missing temperature about '
                 'the reference temperature; widens the output covariance.',
                 range=(0.0, 1000.0)),
    ParameterRow('regressor_timeout_s', REGRESSOR_TIMEOUT_S,
                 'Interference: a channel whose latest sample is more than this [s] older '
                 "than the instant a reading needs it for (its stamp minus the term's delay) "
                 'is stale; the reference value is used instead.', range=(0.0, 1e9)),
    ParameterRow('interference_sources', Parameter.Type.STRING_ARRAY,
                 "Interference: NAME=TOPIC[:FIELD] gives term NAME's channel another source "
                 "than the calibration's (a log's channel has no topic); TOPIC alone is a "
                 'sensor_msgs/BatteryState current.'),
    ParameterRow('reliable_input', False,
                 'Subscribe with reliable QoS instead of sensor-data QoS.'),
    ParameterRow('diagnostics_period_s', 1.0, 'Period of /diagnostics [s, wall].',
                 range=(0.01, 3600.0)),
)


class MagnetometerCorrector(Node):
    """The corrector node (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        """Declare parameters, load the calibration file, create topics and the service."""
        super().__init__('magnetometer_corrector', **kwargs)
        self.param = declare_table(self, PARAMETERS)
        self._output_frame = str(self.param('output_frame'))
        if self._output_frame not in OUTPUT_FRAMES:
            raise CorrectionError(f'output_frame must be one of {", ".join(OUTPUT_FRAMES)}, '
                                  f'not {self._output_frame!r}')
        path = str(self.param('calibration_file'))
        if not path:
            raise CorrectionError('the parameter calibration_file is not set (the '
                                  'calibration YAML to apply)')
        self._overrides = self._source_overrides()
        self._in_use = self._prepare(path)
        self._frame_seen = ''
        self._loads = 1
        self._counts = {'readings_corrected': 0, 'readings_other_frame': 0,
                        'readings_nonfinite': 0, 'readings_temperature_substituted': 0,
                        'readings_regressor_substituted': 0}
        self._temperatures = LatestTemperatures(float(self.param('temperature_timeout_s')))
        self._last_stamp: Optional[float] = None

        in_qos = (QoSProfile(depth=RELIABLE_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
                  if self.param('reliable_input') else qos_profile_sensor_data)
        self._in_qos = in_qos
        self._regressors = self._buffer(self._in_use)
        self._channel_subscriptions: dict[str, Any] = {}
        self._channel_errors: dict[str, str] = {}
        batch_subscription(self, MagneticField, 'magnetic_field', self._on_readings, in_qos)
        for which in TEMPERATURES:
            batch_subscription(
                self, Temperature, f'temperature/{which}',
                lambda msgs, which=which: self._on_temperatures(which, msgs), in_qos)
        self._pub = self.create_publisher(
            MagneticField, 'magnetic_field/calibrated',
            QoSProfile(depth=RELIABLE_DEPTH, reliability=ReliabilityPolicy.RELIABLE))
        self.create_service(LoadCalibration, '~/load_calibration', self._on_load)
        self._diagnostics = DiagnosticsPublisher(self)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(float(self.param('diagnostics_period_s')), self._publish_diagnostics,
                          clock=wall)
        if self._in_use.correction.terms:
            self._graph_timer = self.create_timer(GRAPH_PERIOD_S, self._look_at_graph,
                                                  clock=wall)
            self._look_at_graph()
        result = self._in_use.correction.result
        self.get_logger().info(
            f'correcting with {path} ({result.model}/{result.method}, frame '
            f'{result.frame_id or "(any)"}, output_frame {self._output_frame})')

    def _source_overrides(self) -> dict[str, str]:
        """Return ``interference_sources`` as term name -> source (raises MagcalError)."""
        try:
            value = self.get_parameter('interference_sources').value or []
        except ParameterUninitializedException:
            value = []
        out = {}
        for text in (str(v).strip() for v in value):
            name, sep, source = text.partition('=')
            if not text:
                continue
            if not sep or not name.strip() or not source.strip():
                raise CorrectionError(f'interference_sources: {text!r} is no NAME=TOPIC[:FIELD]')
            parse_source(source.strip())
            out[name.strip()] = source.strip()
        return out

    def _prepare(self, path: str) -> InUse:
        """Load ``path`` and prepare it for the output frame (raises MagcalError)."""
        result = load_calibration(path)
        correction = Correction(result, self._output_frame,
                                float(self.param('temperature_std_C')))
        channels: list[tuple[str, str] | str] = []
        for term in correction.terms:
            source = self._overrides.get(term.name, term.source)
            try:
                topic, field = parse_source(source)
                channels.append((self.resolve_topic_name(topic), field))
            except RegressorSourceError as err:
                channels.append(f'{err}: give it one with interference_sources '
                                f'{term.name}=TOPIC[:FIELD]')
        return InUse(correction, path, channels)

    def _buffer(self, in_use: InUse) -> LatestRegressors:
        """Return an empty buffer for the channels of ``in_use``."""
        terms = in_use.correction.terms
        return LatestRegressors([t.name for t in terms], [t.delay_s for t in terms],
                                float(self.param('regressor_timeout_s')))

    # -- interference channels ----------------------------------------------------------------

    def _look_at_graph(self) -> None:
        """Subscribe to the channels' topics whose type the graph now shows."""
        wanted = {c[0] for c in self._in_use.channels if isinstance(c, tuple)}
        missing = wanted - set(self._channel_subscriptions)
        if not missing:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in sorted(missing):
            kinds = types.get(topic, [])
            if not kinds:
                continue
            try:
                package, kind, name = kinds[0].split('/')
                msg_type = getattr(importlib.import_module(f'{package}.{kind}'), name)
            except (ImportError, AttributeError, ValueError):
                self._channel_errors[topic] = f'{topic}: type {kinds[0]} is not installed here'
                continue
            self._channel_subscriptions[topic] = batch_subscription(
                self, msg_type, topic,
                lambda msgs, topic=topic: self._on_channel(topic, msgs), self._in_qos)
            self.get_logger().info(f'interference channel {topic} ({kinds[0]}) subscribed')

    def _on_channel(self, topic: str, msgs: list) -> None:
        """Buffer the values of every term whose channel is a field of ``topic``."""
        routes = [(term.name, channel[1]) for term, channel in
                  zip(self._in_use.correction.terms, self._in_use.channels)
                  if isinstance(channel, tuple) and channel[0] == topic]
        now = self.get_clock().now().nanoseconds * 1e-9
        for msg in msgs:
            header = getattr(msg, 'header', None)
            stamp = now if header is None else stamp_to_seconds(header.stamp)
            for name, field in routes:
                try:
                    value = field_value(msg, field)
                except RegressorSourceError as err:
                    self._channel_errors[topic] = str(err)
                    continue
                self._regressors.update(name, stamp, value)

    # -- stream -----------------------------------------------------------------------------

    def _on_temperatures(self, which: str, msgs: list) -> None:
        for msg in msgs:
            self._temperatures.update(which, stamp_to_seconds(msg.header.stamp),
                                      msg.temperature)

    def _on_readings(self, msgs: list) -> None:
        """Correct a batch of readings.

        See :func:`~magcal_node.ros.node_support.batch_subscription`.
        """
        stamps, raw, covariance = field_readings(msgs)
        correction = self._in_use.correction
        expected = correction.result.frame_id
        kept = []
        for i, (msg, value) in enumerate(zip(msgs, raw)):
            if not np.all(np.isfinite(value)):
                self._counts['readings_nonfinite'] += 1
                continue
            frame = msg.header.frame_id
            self._frame_seen = frame
            if expected and frame and frame != expected:
                self._counts['readings_other_frame'] += 1
                continue
            kept.append(i)
        index = np.array(kept, dtype=int)
        if not index.size:
            return
        self._last_stamp = float(stamps[index[-1]])
        out, substituted = correct_stream(correction, raw[index], covariance[index],
                                          stamps[index], self._temperatures, self._regressors)
        self._counts['readings_temperature_substituted'] += int(np.count_nonzero(substituted))
        if out.regressor_substituted is not None:
            self._counts['readings_regressor_substituted'] += int(np.count_nonzero(
                out.regressor_substituted.any(axis=1)))
        output_frame = correction.frame_id
        for k, i in enumerate(index):
            header = msgs[i].header
            self._pub.publish(field_msg(header.stamp, output_frame or header.frame_id,
                                        out.field[k], out.covariance[k]))
        self._counts['readings_corrected'] += len(index)

    # -- service ----------------------------------------------------------------------------

    def _on_load(self, request, response):
        try:
            path = request.path
            if not path:
                response.success = False
                response.message = 'no path given: the calibration file to load'
                return response
            candidate = self._prepare(path)
            new_frame = candidate.correction.result.frame_id
            current = self._frame_seen or self._in_use.correction.result.frame_id
            if new_frame and current and new_frame != current:
                response.success = False
                response.message = (f'{path}: a calibration of sensor frame {new_frame!r}, '
                                    f'the readings are of {current!r}: refused, '
                                    f'{self._in_use.path} stays in use')
                return response
            self._in_use = candidate
            self._regressors = self._buffer(candidate)
            self._channel_errors.clear()
            if candidate.correction.terms and not hasattr(self, '_graph_timer'):
                self._graph_timer = self.create_timer(
                    GRAPH_PERIOD_S, self._look_at_graph,
                    clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._look_at_graph()
            self._loads += 1
            result = candidate.correction.result
            response.success = True
            response.message = (f'{path} in use ({result.model}/{result.method}, frame '
                                f'{new_frame or "(any)"})')
            self.get_logger().info(response.message)
        except MagcalError as err:
            response.success = False
            response.message = f'{err}: refused, {self._in_use.path} stays in use'
        except Exception as err:  # noqa: BLE001 - a service callback must never raise
            response.success = False
            response.message = (f'internal error: {type(err).__name__}: {err}; '
                                f'{self._in_use.path} stays in use')
        if not response.success:
            self.get_logger().warning(f'load_calibration: {response.message}')
        return response

    # -- diagnostics ------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        correction = self._in_use.correction
        result = correction.result
        age = age_s(result.created)
        values: dict[str, object] = {
            'calibration_file': self._in_use.path, 'calibration_created': result.created or '',
            'calibration_age_s': '' if age is None else age, 'model': result.model,
            'method': result.method, 'calibration_frame_id': result.frame_id,
            'output_frame': self._output_frame,
            'output_frame_id': correction.frame_id or self._frame_seen,
            'calibrations_loaded': self._loads, **self._counts}
        problems = []
        level = OK
        for which in TEMPERATURES:
            key = f'temperature_{which}_age_s'
            if not correction.uses_temperature[which]:
                values[key] = 'not used'
                continue
            stamp = self._last_stamp
            age = None if stamp is None else self._temperatures.age_s(which, stamp)
            values[key] = 'none received' if age is None else age
            if stamp is not None and self._temperatures.fresh(which, stamp) is None:
                ref = (result.reference_temperature_sensor if which == 'sensor'
                       else result.reference_temperature_electronics)
                what = 'missing' if age is None else f'stale ({age:.1f} s)'
                problems.append(f'temperature/{which} {what}: reference {ref:g} degC used, '
                                f'covariance widened for {correction.temperature_std_C:g} '
                                'degC')
                level = WARN
        for message in self._regressor_problems(correction):
            problems.append(message)
            level = WARN
        values.update(self._regressor_values(correction))
        if self._counts['readings_other_frame']:
            problems.append(f'{self._counts["readings_other_frame"]} readings of another frame '
                            f'than {result.frame_id!r} not corrected')
            level = ERROR if not self._counts['readings_corrected'] else WARN
        if self._last_stamp is None and not problems:
            problems.append('waiting for magnetic_field')
            level = WARN
        message = '; '.join(problems) or (
            f'correcting with {self._in_use.path} ({describe_age(age)} old)')
        self._diagnostics.publish(level, message, values, hardware_id=self._frame_seen)

    def _regressor_values(self, correction: Correction) -> dict[str, object]:
        """Return each interference channel's age [s] at the last reading, for the values."""
        out: dict[str, object] = {}
        for term, channel in zip(correction.terms, self._in_use.channels):
            key = f'regressor_{term.name}_age_s'
            stamp = self._last_stamp
            age = (None if stamp is None
                   else self._regressors.age_s(term.name, stamp - term.delay_s))
            out[key] = 'none received' if age is None else age
            out[f'regressor_{term.name}_topic'] = (
                channel[0] + ':' + channel[1] if isinstance(channel, tuple) else '')
        return out

    def _regressor_problems(self, correction: Correction) -> list[str]:
        """Return what to warn of each stale, missing or unreadable interference channel."""
        problems = []
        stamp = self._last_stamp
        for term, channel in zip(correction.terms, self._in_use.channels):
            share = float(np.linalg.norm(term.coefficient)) * term.value_std * 1e9
            shown = f'{share:.0f}' if share >= 100.0 else f'{share:.3g}'
            used = (f'reference {term.reference_value:g} {term.unit} used, covariance '
                    f'widened for {shown} nT')
            if isinstance(channel, str):
                problems.append(f'regressor {term.name}: {channel}; {used}')
                continue
            error = self._channel_errors.get(channel[0])
            if error is not None:
                problems.append(f'regressor {term.name}: {error}; {used}')
                continue
            if stamp is None:
                continue
            at = stamp - term.delay_s
            age = self._regressors.age_s(term.name, at)
            if age is None or age > self._regressors.timeout_s or not math.isfinite(age):
                what = 'missing' if age is None else f'stale ({age:.1f} s)'
                if channel[0] not in self._channel_subscriptions:
                    what += ', its topic not on the graph'
                problems.append(f'regressor {term.name} ({channel[0]}:{channel[1]}) {what}: '
                                f'{used}')
        return problems


def main(args: list[str] | None = None) -> int:
    """Run the node until shutdown; return a process exit code."""
    return run_node(MagnetometerCorrector, 'magnetometer_corrector', args)


if __name__ == '__main__':
    sys.exit(main())
