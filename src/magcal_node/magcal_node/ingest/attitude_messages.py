"""The attitude mode's messages as plain numbers: attitude, position and regressor channels.

Duck-typed on the message fields (rclpy's messages, or the ones rosbags deserializes), as
:mod:`magcal_node.ingest.messages` is, so this module imports no ROS.

- Attitude (:data:`ATTITUDE_TYPES`): ``sensor_msgs/msg/Imu`` (its ``orientation``; a message
  whose ``orientation_covariance[0]`` is -1 has no orientation, REP-145),
  ``geometry_msgs/msg/QuaternionStamped``, ``geometry_msgs/msg/PoseStamped`` and
  ``nav_msgs/msg/Odometry``. Quaternions (x, y, z, w) map the body frame (``base_link``, FLU)
  into the world frame (ENU), REP-103/105.
- Position: ``sensor_msgs/msg/NavSatFix`` (latitude and longitude [deg], altitude [m]; a
  message whose status is ``STATUS_NO_FIX`` (-1) has none; a NaN altitude is taken as 0 m).
- Regressor channels (:func:`parse_channel`): ``TOPIC`` (a ``sensor_msgs/msg/BatteryState``:
  its ``current`` [A], negative while discharging as the message defines it, kept as it is) or
  ``TOPIC:FIELD``, a numeric field of any message, dotted for a nested one
  (``/esc/status:throttle``, ``/battery_state:voltage``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Optional

from ..calibration.models.interference import channel_name
from ..deploy.regressors import field_value, parse_source, RegressorSourceError
from .errors import SourceError

IMU = 'sensor_msgs/msg/Imu'
QUATERNION_STAMPED = 'geometry_msgs/msg/QuaternionStamped'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
ODOMETRY = 'nav_msgs/msg/Odometry'
NAV_SAT_FIX = 'sensor_msgs/msg/NavSatFix'
BATTERY_STATE = 'sensor_msgs/msg/BatteryState'
#: NavSatStatus.STATUS_NO_FIX.
NO_FIX = -1


class AttitudeTypeError(SourceError):
    """An attitude topic of a type the attitude mode does not read."""


def _imu(msg) -> Optional[Any]:
    if msg.orientation_covariance[0] == -1.0:
        return None
    return msg.orientation


#: The attitude types, each with the function that returns its orientation (or None).
ATTITUDE_TYPES: dict[str, Callable[[Any], Optional[Any]]] = {
    IMU: _imu,
    QUATERNION_STAMPED: lambda msg: msg.quaternion,
    POSE_STAMPED: lambda msg: msg.pose.orientation,
    ODOMETRY: lambda msg: msg.pose.pose.orientation,
}


def attitude_type(name: str) -> str:
    """Return the full type name of an attitude type (``Imu`` or ``sensor_msgs/Imu`` too).

    Raise :class:`AttitudeTypeError` naming the types there are for any other.
    """
    text = str(name).strip()
    for full in ATTITUDE_TYPES:
        package, _, short = full.split('/')
        if text in (full, f'{package}/{short}', short):
            return full
    raise AttitudeTypeError(f'attitude type {text!r} is not one of '
                            f'{", ".join(ATTITUDE_TYPES)}')


def stamp_of(msg, fallback_s: float = math.nan) -> float:
    """Return the header stamp of ``msg`` [s], or ``fallback_s`` for a message without one."""
    header = getattr(msg, 'header', None)
    if header is None:
        return fallback_s
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def attitude_of(msg, type_name: str) -> Optional[tuple[float, float, float, float]]:
    """Return the quaternion (x, y, z, w) of an attitude message, or None if it has none."""
    q = ATTITUDE_TYPES[type_name](msg)
    if q is None:
        return None
    return (float(q.x), float(q.y), float(q.z), float(q.w))


def position_of(msg) -> Optional[tuple[float, float, float]]:
    """Return (latitude [deg], longitude [deg], altitude [m]) of a NavSatFix, or None.

    None for ``STATUS_NO_FIX`` (-1) or a NaN latitude or longitude; ``STATUS_UNKNOWN`` (-2,
    Jazzy's default, left by drivers that do not fill it) with a position is taken.
    """
    status = getattr(getattr(msg, 'status', None), 'status', 0)
    if status == NO_FIX:
        return None
    values = (float(msg.latitude), float(msg.longitude), float(msg.altitude))
    if not all(math.isfinite(v) for v in values[:2]):
        return None
    return values


@dataclasses.dataclass(frozen=True)
class Channel:
    """A regressor channel's source: a topic and a field of its messages.

    ``name`` is its identifier in parameter names (``c_<name>_x``), ``source`` the text it was
    given as (``/battery_state:current``), ``unit`` the SI unit of the field (``'A'`` for a
    BatteryState current, ``'1'`` otherwise unless told).
    """

    topic: str
    field: str
    name: str
    source: str
    unit: str
    #: The type the topic must have ('' : any, found on the graph).
    type_name: str = ''

    def value_of(self, msg) -> float:
        """Return the channel's value in ``msg`` (NaN when the field is not a number).

        The corrector's reading of a field (:func:`magcal_node.deploy.regressors.field_value`).
        """
        try:
            return field_value(msg, self.field)
        except RegressorSourceError:
            return math.nan


def parse_channel(text: str) -> Channel:
    """Return the channel of ``TOPIC`` (a BatteryState's current) or ``TOPIC:FIELD``.

    Raise :class:`SourceError` (one line) for a source that is no ``TOPIC[:FIELD]``
    (:func:`magcal_node.deploy.regressors.parse_source`, the corrector's rule).
    """
    spec = str(text).strip()
    _, sep, given = spec.partition(':')
    try:
        if sep and not given.strip():
            raise RegressorSourceError(f'{spec!r} names no field after the colon')
        topic, field = parse_source(spec)
    except RegressorSourceError as err:
        raise SourceError(f'a current channel is TOPIC (a sensor_msgs/msg/BatteryState) or '
                          f'TOPIC:FIELD: {err}') from err
    if not sep:
        return Channel(topic=topic, field='current', name=channel_name(f'{topic}:current'),
                       source=f'{topic}:current', unit='A', type_name=BATTERY_STATE)
    field = field.strip()
    unit = 'A' if field.split('.')[-1] in ('current', 'current_a') else '1'
    return Channel(topic=topic, field=field, name=channel_name(f'{topic}:{field}'),
                   source=f'{topic}:{field}', unit=unit)
