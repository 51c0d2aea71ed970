"""The calibration node's attitude mode (``reference: attitude``): the ROS side.

One object the node holds (not a mixin): it declares the mode's parameters, subscribes to
the attitude, the position and the current channels with sensor-data QoS, converts their
messages at this edge (:mod:`magcal_node.ingest.attitude_messages`) and gives the numbers to
an :class:`~magcal_node.ingest.attitude_samples.AttitudeSamples`, which builds the
estimator's data and fits (:func:`~magcal_node.calibration.operation.fit_operation`).

The readings come from the node's own ``magnetic_field`` subscription (:meth:`add_readings`).
An attitude topic whose type is not given (``attitude_type: ''``) and a ``TOPIC:FIELD``
channel are subscribed once the graph shows their type; a topic of a type the mode cannot
read is an error the status and the fit's answer name. While readings arrive the mode asks
the node for a fit every ``fit_period_s`` (a candidate, as the coil's automatic fit is), so
the status can say what the vehicle must still do (:meth:`AttitudeSamples.guidance`).

The node's corrected stream (``magnetic_field/calibrated``) subtracts a committed fit's stray
field with the channels' latest values (:attr:`AttitudeMode.latest`).

Every input goes into the node's journal when it has one (kinds ``r``, ``q``, ``p``, ``u``,
see :mod:`magcal_node.ingest.journal`), and a node started again with it resumes.

Threads: the node's lock guards the samples and the journal. The subscription callbacks and
:meth:`data` take it; :meth:`status`, :meth:`reset` and :meth:`replay` are called with it
held.
"""

from __future__ import annotations

import importlib
import math
import threading
import time
from typing import Any, Callable, Optional

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy

from ...calibration.errors import MagcalError
from ...calibration.operation_nuisance import DEFAULT_BIAS_STD_DEG, DEFAULT_BIAS_TIME_S
from ...field.geomagnetic import parse_date, Site
from ...ingest.attitude_messages import (ATTITUDE_TYPES, attitude_of, attitude_type,
                                         AttitudeTypeError, BATTERY_STATE, Channel,
                                         NAV_SAT_FIX, parse_channel, position_of, stamp_of)
from ...ingest.attitude_samples import AttitudeSamples, READY
from ...ros.node_support import batch_subscription, declare_table, descriptor
from ...deploy.regressors import LatestRegressors

#: The attitude-mode parameters (read-only): (name, default, description[, range]).
ATTITUDE_PARAMETERS = (
    ('attitude_topic', 'imu/data',
     "reference 'attitude': the vehicle's attitude topic (body to world, ENU/FLU, REP-103)."),
    ('attitude_type', '',
     f'attitude: the type of attitude_topic, one of {", ".join(ATTITUDE_TYPES)} (short names '
     "such as Imu too; '': found on the graph)."),
    ('position_topic', '',
     "attitude: a sensor_msgs/msg/NavSatFix topic, IGRF-14 at each fix ('': at the site, "
     'site_latitude_deg, site_longitude_deg, site_altitude_m).'),
    ('attitude_std_deg', 0.3,
     "attitude: the attitude's 1-sigma error per axis [deg] the fit weighs readings with.",
     (0.0, 90.0)),
    ('field_model_std_T', 1.0e-7,
     "attitude: the field model's 1-sigma error per component [T] (IGRF-14 with no crustal "
     'field: about 1e-7).', (0.0, 1e-3)),
    ('attitude_bias_std_deg', [DEFAULT_BIAS_STD_DEG] * 3,
     "attitude: the attitude's slow bias, 1-sigma per world axis (east, north: tilt; up: "
     'heading) [deg], estimated with the rest (attitude_std_deg is then its white part).'),
    ('attitude_bias_time_s', DEFAULT_BIAS_TIME_S,
     'attitude: time constant of the attitude bias (a Gauss-Markov process) [s] (.inf: '
     'constant).'),
    ('max_attitude_gap_s', 0.5,
     'attitude: readings in a gap of the attitude longer than this [s] are left out.',
     (1e-3, 3600.0)),
    ('max_delay_s', 1.0,
     "attitude: the longest delay [s] of a current channel's stray field.", (0.0, 60.0)),
    ('estimate_delays', True, "attitude: estimate each channel's delay (false: held at 0)."),
    ('fit_period_s', 5.0,
     'attitude: fit what is held every this many wall seconds while readings arrive, for '
     'the guidance (0: only on request).', (0.0, 3600.0)),
)
#: The parameter of the current channels: TOPIC (a BatteryState current) or TOPIC:FIELD.
CURRENT_TOPICS = 'current_topics'
#: Wall seconds between looks at the graph for the types of topics not subscribed yet.
GRAPH_PERIOD_S = 0.5
#: A periodic fit waits this many times the last fit's duration after it (wall time).
FIT_DUTY = 4.0


def _message_class(type_name: str) -> Any:
    """Return the message class of ``pkg/msg/Name`` (ImportError if not installed)."""
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def declare_attitude_parameters(node: Node) -> None:
    """Declare the attitude mode's parameters on ``node`` (read-only)."""
    declare_table(node, ATTITUDE_PARAMETERS)
    node.declare_parameter(CURRENT_TOPICS, Parameter.Type.STRING_ARRAY, descriptor(
        "attitude: the vehicle's current channels, each TOPIC (a sensor_msgs/msg/"
        'BatteryState: its current [A]) or TOPIC:FIELD (a numeric field of any message; one '
        "without a header is stamped with the node's clock on arrival), regressors of the "
        'stray field.', read_only=True))


def _current_topics(node: Node) -> list[str]:
    try:
        value = node.get_parameter(CURRENT_TOPICS).value
    except ParameterUninitializedException:
        return []
    return [str(v) for v in (value or []) if str(v).strip()]


def _site(node: Node) -> Optional[Site]:
    get = node.get_parameter
    latitude = float(get('site_latitude_deg').value)
    longitude = float(get('site_longitude_deg').value)
    if not (math.isfinite(latitude) and math.isfinite(longitude)):
        return None
    try:
        return Site(latitude, longitude, float(get('site_altitude_m').value))
    except ValueError as err:
        raise MagcalError(f'attitude mode: {err}') from err


class AttitudeMode:
    """The attitude mode of a calibration node: its subscriptions and its samples."""

    def __init__(self, node: Node, lock: threading.Lock, start_fit: Callable[[], Any],
                 fit_running: Callable[[], bool]) -> None:
        """Read the parameters, subscribe; raise MagcalError (one line) for a bad one.

        ``start_fit`` asks the node for a fit on its worker; ``fit_running`` says whether
        one runs.
        """
        self._node = node
        self._lock = lock
        self._start_fit = start_fit
        self._fit_running = fit_running
        get = lambda name: node.get_parameter(name).value  # noqa: E731
        try:
            channels = [parse_channel(text) for text in _current_topics(node)]
            kind = attitude_type(get('attitude_type')) if get('attitude_type') else ''
            date = parse_date(get('date')) if get('date') else None
        except ValueError as err:
            raise MagcalError(f'attitude mode: {err}') from err
        site = _site(node)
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
        #: The channels' recent values, for the node's corrected stream (the stray field
        #: subtracted at ``stamp - tau``, as the magnetometer_corrector does).
        self.latest = LatestRegressors([c.name for c in channels],
                                       [self.samples.max_delay_s] * len(channels))
        self.attitude_topic = node.resolve_topic_name(str(get('attitude_topic')))
        self.attitude_type = kind
        self.journal: Any = None
        self.error: Optional[str] = None
        self._pending: dict[str, Channel] = {}
        self._subscribed: list[Any] = []
        self._new_readings = 0
        self._fit_ended = -math.inf
        self._fit_took = 0.0
        # reliable_input (a recorded session): every input kept, as the readings' are
        self._qos = (QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE)
                     if get('reliable_input') else qos_profile_sensor_data)
        if kind:
            self._subscribe_attitude(kind)
        if self.position_topic:
            self._subscribed.append(node.create_subscription(
                _message_class(NAV_SAT_FIX), self.position_topic, self._on_position,
                self._qos))
        for channel in channels:
            if channel.type_name:
                self._subscribe_channel(channel, channel.type_name)
            else:
                self._pending[channel.topic] = channel
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._graph_timer = node.create_timer(GRAPH_PERIOD_S, self._look_at_graph, clock=wall)
        period = float(get('fit_period_s'))
        if period > 0.0 and bool(get('autofit')):
            node.create_timer(period, self._fit_if_new, clock=wall)
        self._look_at_graph()

    # -- subscriptions ----------------------------------------------------------------------

    def _subscribe_attitude(self, kind: str) -> None:
        self.attitude_type = kind
        batch_subscription(self._node, _message_class(kind), self.attitude_topic,
                           self._on_attitude, self._qos)

    def _subscribe_channel(self, channel: Channel, type_name: str) -> None:
        def on_message(msgs: list) -> None:
            now = self._node.get_clock().now().nanoseconds * 1e-9
            with self._lock:
                for msg in msgs:
                    stamp = stamp_of(msg, now)
                    value = channel.value_of(msg)
                    if self.journal is not None:
                        self.journal.record('u', channel.name, stamp, value)
                    self.samples.add_value(channel.name, stamp, value)
                    self.latest.update(channel.name, stamp, value)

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
        with self._lock:
            self.error = error

    def _on_attitude(self, msgs: list) -> None:
        kind = self.attitude_type
        with self._lock:
            for msg in msgs:
                stamp = stamp_of(msg)
                q = attitude_of(msg, kind)
                frame = (msg.child_frame_id if hasattr(msg, 'child_frame_id')
                         else msg.header.frame_id)
                if self.journal is not None:
                    self.journal.record('q', stamp, *(q or ()), frame)
                self.samples.add_attitude(stamp, q, frame)

    def _on_position(self, msg) -> None:
        stamp = stamp_of(msg)
        position = position_of(msg)
        with self._lock:
            if self.journal is not None:
                self.journal.record('p', stamp, *(position or ()))
            self.samples.add_position(stamp, position)

    def add_readings(self, msgs: list, stamps: np.ndarray, raw: np.ndarray) -> None:
        """Take a batch of the node's magnetometer readings (stamps [s], raw (N, 3) [T])."""
        with self._lock:
            for msg, stamp, value in zip(msgs, stamps, raw):
                frame_id = msg.header.frame_id
                if self.journal is not None:
                    self.journal.reading(stamp, value, frame_id)
                self.samples.add_reading(stamp, value, frame_id)
            self._new_readings += len(msgs)

    def _fit_if_new(self) -> None:
        """Ask for a fit when readings came since the last one and none is running.

        At most one fit per :data:`FIT_DUTY` times the last fit's duration, so that a long
        flight's fits leave the ingestion most of the CPU.
        """
        with self._lock:
            due = self._new_readings > 0 and self.samples.missing() is None
            rested = time.monotonic() - self._fit_ended >= FIT_DUTY * self._fit_took
        if due and rested and not self._fit_running():
            with self._lock:
                self._new_readings = 0
            self._start_fit()

    # -- the node's calls -------------------------------------------------------------------

    @property
    def readings(self) -> int:
        """Return the readings taken (kept or not)."""
        return self.samples.readings

    def data(self, model: str):
        """Return the estimator's data of what is held (MagcalError if not enough).

        A copy of the buffers is taken under the lock; the sorting, the slerp and IGRF run
        outside it, so the ingestion does not wait for them.
        """
        with self._lock:
            if self.error is not None:
                raise AttitudeTypeError(self.error)
            if not self.attitude_type and self.samples.readings:
                raise AttitudeTypeError(f'no attitude topic {self.attitude_topic} on the '
                                        'graph yet (attitude types: '
                                        f'{", ".join(ATTITUDE_TYPES)})')
            held = self.samples.snapshot()
        return held.data(temperatures=model != 'linear12')

    def fit(self, data, model: str, robust: bool):
        """Fit ``data`` (worker thread, without the lock); return the CalibrationResult."""
        start = time.monotonic()
        try:
            return self.samples.fit(model, robust, data=data)
        finally:
            with self._lock:
                self._fit_ended = time.monotonic()
                self._fit_took = self._fit_ended - start

    def replay(self, records) -> int:
        """Take a journal's records (lock held); return how many were taken."""
        return self.samples.replay(records)

    def reset(self) -> None:
        """Forget every sample (lock held)."""
        self.samples.reset()
        self._new_readings = 0

    def status(self, msg, state_message: str, result: Any) -> str:
        """Fill the status fields of the attitude mode; return the message (lock held)."""
        samples = self.samples
        cells = samples.coverage_cells()
        msg.coverage_cells = [int(c) for c in cells]
        msg.coverage = float(np.count_nonzero(cells)) / len(cells)
        msg.samples = samples.kept
        counts = samples.counts
        msg.samples_rejected = int(counts['other_frame'] + counts['non_finite']
                                   + counts['full'])
        msg.header.frame_id = samples.frame_id
        text = f'{state_message}; {samples.status_text()}'
        if self.error is not None:
            return f'{text}; error: {self.error}'
        missing = samples.missing()
        guidance = samples.guidance(result, cells)
        if guidance:
            return f'{text}; next: {"; ".join(guidance)}'
        if missing is not None:
            return f'{text}; waiting: {missing}'
        return f'{text}; {READY}'
