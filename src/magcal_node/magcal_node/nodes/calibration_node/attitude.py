"""The calibration node's attitude mode (``reference: attitude``): the ROS side.

One object the node holds (not a mixin): it reads the mode's parameters into an
:class:`~magcal_node.ingest.attitude_samples.AttitudeSamples` (which builds the estimator's
data and fits, :func:`~magcal_node.calibration.operation.fit.fit_operation`) that the node's
engine (:class:`~magcal_node.calibrator.engine.CalibrationEngine`) holds, subscribes to the
attitude, the position and the current channels with sensor-data QoS, converts their
messages at this edge (:mod:`magcal_node.ingest.attitude_messages`) and gives the numbers to
the engine.

The readings come from the node's own ``magnetic_field`` subscription.
An attitude topic whose type is not given (``attitude_type: ''``) and a ``TOPIC:FIELD``
channel are subscribed once the graph shows their type; a topic of a type the mode cannot
read is an error the status and the fit's answer name. While readings arrive the mode asks
the engine for a fit every ``fit_period_s`` (a candidate, as the coil's automatic fit is),
so the status can say what the vehicle must still do (:meth:`AttitudeSamples.guidance`).

The node's corrected stream (``magnetic_field/calibrated``) subtracts a committed fit's stray
field with the channels' latest values (the engine keeps them).

Every input goes into the engine's journal when it has one (kinds ``r``, ``q``, ``p``, ``u``,
see :mod:`magcal_node.ingest.journal`), and a node started again with it resumes.
"""

from __future__ import annotations

import importlib
import math
from typing import Any, Optional

from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy

from ...calibration.errors import MagcalError
from ...calibration.operation.nuisance import (DEFAULT_ATTITUDE_STD_DEG, DEFAULT_BIAS_STD_DEG,
                                               DEFAULT_BIAS_TIME_S, DEFAULT_FIELD_MODEL_STD_T)
from ...calibrator.engine import CalibrationEngine
from ...field.geomagnetic import parse_date, Site
from ...ingest.attitude_messages import (ATTITUDE_TYPES, attitude_of, attitude_type,
                                         AttitudeTypeError, BATTERY_STATE, Channel,
                                         NAV_SAT_FIX, parse_channel, position_of, stamp_of)
from ...ingest.attitude_samples import AttitudeSamples
from ...ros.node_support import batch_subscription, ParameterRow

#: The attitude-mode parameters (read-only): (name, default, description[, range]).
ATTITUDE_PARAMETERS = (
    ParameterRow('attitude_topic', 'imu/data',
                 "reference 'attitude': the vehicle's attitude topic (body to world, ENU/FLU, "
                 'REP-103).'),
    ParameterRow('attitude_type', '',
                 f'attitude: the type of attitude_topic, one of {", ".join(ATTITUDE_TYPES)} '
                 "(short names such as Imu too; '': found on the graph)."),
    ParameterRow('position_topic', '',
                 "attitude: a sensor_msgs/msg/NavSatFix topic, IGRF-14 at each fix ('': at the "
                 'site, site_latitude_deg, site_longitude_deg, site_altitude_m).'),
    ParameterRow('attitude_std_deg', DEFAULT_ATTITUDE_STD_DEG,
                 "attitude: the attitude's 1-sigma error per axis [deg] the fit weighs "
                 'readings with.', range=(0.0, 90.0)),
    ParameterRow('field_model_std_T', DEFAULT_FIELD_MODEL_STD_T,
                 "attitude: the field model's 1-sigma error per component [T] (IGRF-14's own "
                 'and a typical crustal field: about 1.5e-7).', range=(0.0, 1e-3)),
    ParameterRow('attitude_bias_std_deg', [DEFAULT_BIAS_STD_DEG] * 3,
                 "attitude: the attitude's slow bias, 1-sigma per world axis (east, north: "
                 'tilt; up: heading) [deg], estimated with the rest (attitude_std_deg is then '
                 'its white part).'),
    ParameterRow('attitude_bias_time_s', DEFAULT_BIAS_TIME_S,
                 'attitude: time constant of the attitude bias (a Gauss-Markov process) [s] '
                 '(.inf: constant).'),
    ParameterRow('max_attitude_gap_s', 0.5,
                 'attitude: readings in a gap of the attitude longer than this [s] are left '
                 'out.', range=(1e-3, 3600.0)),
    ParameterRow('max_delay_s', 1.0,
                 "attitude: the longest delay [s] of a current channel's stray field.",
                 range=(0.0, 60.0)),
    ParameterRow('estimate_delays', True,
                 "attitude: estimate each channel's delay (false: held at 0)."),
    ParameterRow('fit_period_s', 5.0,
                 'attitude: fit what is held every this many wall seconds while readings '
                 'arrive, for the guidance (0: only on request).', range=(0.0, 3600.0)),
    ParameterRow('current_topics', Parameter.Type.STRING_ARRAY,
                 "attitude: the vehicle's current channels, each TOPIC (a sensor_msgs/msg/"
                 'BatteryState: its current [A]) or TOPIC:FIELD (a numeric field of any '
                 "message; one without a header is stamped with the node's clock on arrival), "
                 'regressors of the stray field.'),
)
#: Wall seconds between looks at the graph for the types of topics not subscribed yet.
GRAPH_PERIOD_S = 0.5


def _message_class(type_name: str) -> Any:
    """Return the message class of ``pkg/msg/Name`` (ImportError if not installed)."""
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def _current_topics(node: Node) -> list[str]:
    """Return the channels of the ``current_topics`` parameter (none when it has no value)."""
    try:
        value = node.get_parameter('current_topics').value
    except ParameterUninitializedException:
        return []
    return [str(v) for v in (value or []) if str(v).strip()]


def _site(get) -> Optional[Site]:
    latitude = float(get('site_latitude_deg'))
    longitude = float(get('site_longitude_deg'))
    if not (math.isfinite(latitude) and math.isfinite(longitude)):
        return None
    try:
        return Site(latitude, longitude, float(get('site_altitude_m')))
    except ValueError as err:
        raise MagcalError(f'attitude mode: {err}') from err


class AttitudeMode:
    """The attitude mode of a calibration node: its subscriptions, feeding its engine."""

    def __init__(self, node: Node) -> None:
        """Read the parameters into :attr:`samples`; raise MagcalError (one line) for a bad one.

        Nothing is subscribed before :meth:`start`.
        """
        self._node = node
        get = lambda name: node.get_parameter(name).value  # noqa: E731
        try:
            channels = [parse_channel(text) for text in _current_topics(node)]
            kind = attitude_type(get('attitude_type')) if get('attitude_type') else ''
            date = parse_date(get('date')) if get('date') else None
        except ValueError as err:
            raise MagcalError(f'attitude mode: {err}') from err
        site = _site(get)
        self.position_topic = str(get('position_topic')).strip()
        if site is None and not self.position_topic:
            raise MagcalError('attitude mode needs a position: position_topic (a sensor_msgs/'
                              'msg/NavSatFix) or a site (site_latitude_deg, '
                              'site_longitude_deg)')
        self.samples = AttitudeSamples(
            channels, site=None if self.position_topic else site, date=date,
            attitude_std_rad=math.radians(float(get('attitude_std_deg'))),
            field_model_std_T=float(get('field_model_std_T')),
            attitude_bias_std_rad=[math.radians(float(v)) for v in get('attitude_bias_std_deg')],
            attitude_bias_time_s=float(get('attitude_bias_time_s')),
            max_gap_s=float(get('max_attitude_gap_s')), max_delay_s=float(get('max_delay_s')),
            estimate_delays=bool(get('estimate_delays')), frame_id=str(get('frame_id')))
        self.attitude_topic = node.resolve_topic_name(str(get('attitude_topic')))
        self._kind = kind
        self.attitude_type = ''
        self.error: Optional[str] = None
        self._engine: Optional[CalibrationEngine] = None
        self._pending: dict[str, Channel] = {}
        # reliable_input (a recorded session): every input kept, as the readings' are
        self._qos = (QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE)
                     if get('reliable_input') else qos_profile_sensor_data)
        self._fit_period_s = float(get('fit_period_s')) if bool(get('autofit')) else 0.0

    def start(self, engine: CalibrationEngine) -> None:
        """Subscribe to the topics, giving what they carry to ``engine`` (which holds samples)."""
        node = self._node
        self._engine = engine
        if self._kind:
            self._subscribe_attitude(self._kind)
        if self.position_topic:
            node.create_subscription(_message_class(NAV_SAT_FIX), self.position_topic,
                                     self._on_position, self._qos)
        for channel in self.samples.channels:
            if channel.type_name:
                self._subscribe_channel(channel, channel.type_name)
            else:
                self._pending[channel.topic] = channel
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        node.create_timer(GRAPH_PERIOD_S, self._look_at_graph, clock=wall)
        if self._fit_period_s > 0.0:
            node.create_timer(self._fit_period_s, engine.fit_if_new, clock=wall)
        self._look_at_graph()

    # -- subscriptions ----------------------------------------------------------------------

    def _subscribe_attitude(self, kind: str) -> None:
        self.attitude_type = kind
        batch_subscription(self._node, _message_class(kind), self.attitude_topic,
                           self._on_attitude, self._qos)

    def _subscribe_channel(self, channel: Channel, type_name: str) -> None:
        def on_message(msgs: list) -> None:
            now = self._node.get_clock().now().nanoseconds * 1e-9
            self._engine.add_channel_values(
                channel.name, [(stamp_of(msg, now), channel.value_of(msg)) for msg in msgs])

        batch_subscription(self._node, _message_class(type_name), channel.topic, on_message,
                           self._qos)

    def _look_at_graph(self) -> None:
        """Subscribe to the topics whose type the graph now shows; name the wrong types."""
        types = dict(self._node.get_topic_names_and_types())
        problems = []
        if not self.attitude_type:
            kinds = types.get(self.attitude_topic, [])
            readable = [k for k in kinds if k in ATTITUDE_TYPES]
            if readable:
                self._subscribe_attitude(readable[0])
            elif kinds:
                problems.append(str(AttitudeTypeError(
                    f'attitude topic {self.attitude_topic} is {", ".join(kinds)}, not one of '
                    f'{", ".join(ATTITUDE_TYPES)}')))
        elif types.get(self.attitude_topic) and self.attitude_type not in types[
                self.attitude_topic]:
            problems.append(f'attitude topic {self.attitude_topic} is '
                            f'{", ".join(types[self.attitude_topic])}, not the '
                            f'attitude_type {self.attitude_type}')
        for topic, channel in list(self._pending.items()):
            kinds = types.get(self._node.resolve_topic_name(topic), [])
            if kinds:
                try:
                    self._subscribe_channel(channel, kinds[0])
                    del self._pending[topic]
                except (ImportError, AttributeError, ValueError):
                    problems.append(f'current channel {channel.source}: type {kinds[0]} is '
                                    'not installed here')
        if self.position_topic:
            kinds = types.get(self._node.resolve_topic_name(self.position_topic), [])
            if kinds and NAV_SAT_FIX not in kinds:
                problems.append(f'position topic {self.position_topic} is {", ".join(kinds)}, '
                                f'not {NAV_SAT_FIX}')
        for channel in self.samples.channels:
            kinds = types.get(self._node.resolve_topic_name(channel.topic), [])
            if channel.type_name == BATTERY_STATE and kinds and BATTERY_STATE not in kinds:
                problems.append(f'current channel {channel.topic} is {", ".join(kinds)}, not '
                                f'{BATTERY_STATE} (give TOPIC:FIELD for a field of another '
                                'message)')
        error = '; '.join(problems) or None
        if error != self.error and error is not None:
            self._node.get_logger().error(error)
        self.error = error
        self._engine.set_source_problem(
            error, None if self.attitude_type else self.attitude_topic)

    def _on_attitude(self, msgs: list) -> None:
        kind = self.attitude_type
        self._engine.add_attitudes(
            [(stamp_of(msg), attitude_of(msg, kind),
              msg.child_frame_id if hasattr(msg, 'child_frame_id') else msg.header.frame_id)
             for msg in msgs])

    def _on_position(self, msg) -> None:
        self._engine.add_position(stamp_of(msg), position_of(msg))
