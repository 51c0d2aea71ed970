"""Read a rosbag2 bag's topics as the named series of a :class:`~.vehicle_log.VehicleLog`.

The topics keep their names (``/imu/mag``, ``/imu/data``, ``/battery_state``). What each type
gives:

- ``sensor_msgs/MagneticField`` (not ``*/calibrated``): the raw readings [T], header stamps,
  ``frame_id`` from the messages (one frame per topic);
- attitude, a quaternion (x, y, z, w) body -> world, REP-103/105 (ENU world, FLU body):
  ``sensor_msgs/Imu`` (``orientation``; refused when ``orientation_covariance[0] == -1``,
  REP-145's "no orientation"), ``geometry_msgs/QuaternionStamped``,
  ``geometry_msgs/PoseStamped`` and ``nav_msgs/Odometry`` (``pose.orientation``);
  ``px4_msgs/msg/VehicleAttitude`` as the uXRCE-DDS bridge records it: ``q`` = (w, x, y, z)
  FRD -> NED, converted to ENU/FLU (:func:`~.vehicle_log.enu_flu_from_ned_frd`); it has no
  header: its ``timestamp_sample`` [us] is used when it is wall-clock time, else the bag's
  receive time (PX4's boot clock is not the ROS clock of the other topics);
- ``sensor_msgs/BatteryState``: ``current`` [A] (ROS: negative while discharging; taken as
  recorded);
- ``sensor_msgs/NavSatFix``: latitude, longitude [deg], altitude [m] (``status < 0``: no fix);
- any numeric field of any message as ``TOPIC:FIELD`` (``/motors:data[2]``,
  ``/esc/status:current``), stamped by its header, or by the receive time without one.

The definitions of the recorded types travel in the bag (a ``px4_msgs`` bag decodes without
``px4_msgs`` installed). MagneticField, Imu, QuaternionStamped and PoseStamped are decoded by
the vectorised CDR view of :func:`~.bag_types.decode_stamped` (a one-hour 100 Hz log is
720 000 of them); BatteryState through its leading float32 fields; the rest through rosbags.
"""

from __future__ import annotations

import os
import re
import struct
from typing import Iterable, Optional

import numpy as np

from .bag_types import decode_stamped, MAGNETIC_FIELD, typestore_from_connections
from .bags import _open_reader, _reason, CALIBRATED_SUFFIX, check_bag_path
from .errors import CorruptBagError
from .vehicle_log import (
    attitude_reset_note, AttitudeError, check_quaternions, enu_flu_from_ned_frd, LogTopicError,
    Series, sorted_series, VehicleLog)

IMU = 'sensor_msgs/msg/Imu'
QUATERNION_STAMPED = 'geometry_msgs/msg/QuaternionStamped'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
ODOMETRY = 'nav_msgs/msg/Odometry'
PX4_VEHICLE_ATTITUDE = 'px4_msgs/msg/VehicleAttitude'
BATTERY_STATE = 'sensor_msgs/msg/BatteryState'
NAV_SAT_FIX = 'sensor_msgs/msg/NavSatFix'

ATTITUDE_TYPES = (IMU, QUATERNION_STAMPED, POSE_STAMPED, ODOMETRY, PX4_VEHICLE_ATTITUDE)

#: (number of float64 after the header, slice of the quaternion) of the fast-path types.
_FAST_ATTITUDE = {IMU: (37, slice(0, 4)), QUATERNION_STAMPED: (4, slice(0, 4)),
                  POSE_STAMPED: (7, slice(3, 7))}

#: Microseconds after which a PX4 timestamp is wall-clock time (2000-01-01 UTC).
_EPOCH_US = 946684800 * 10**6


class BagLog(VehicleLog):
    """A rosbag2 bag (directory, ``.mcap`` or ``.db3``) read topic by topic.

    :meth:`prefetch` reads several topics in one pass over the storage; a topic not
    prefetched is read when asked for. The bytes of a topic are dropped once decoded.
    """

    format = 'bag'

    def __init__(self, path: str | os.PathLike) -> None:
        """Check the bag and read its connections."""
        super().__init__(check_bag_path(path))
        reader = _open_reader(self.path)
        try:
            self._connections = list(reader.connections)
            self._count = int(reader.message_count)
        finally:
            reader.close()
        self._types = {c.topic: c.msgtype for c in self._connections}
        if not self._connections or self._count == 0:
            raise LogTopicError(f'{self.where}: the bag is empty (no messages)')
        self._raw: dict[str, tuple[list[bytes], np.ndarray]] = {}
        self._typestore = None

    # -- storage ---------------------------------------------------------------------------

    def prefetch(self, topics: Iterable[str]) -> None:
        """Read the messages of ``topics`` (those in the bag) in one pass over the storage."""
        wanted = [c for c in self._connections
                  if c.topic in set(topics) and c.topic not in self._raw]
        if not wanted:
            return
        raws: dict[str, list[bytes]] = {c.topic: [] for c in wanted}
        logs: dict[str, list[int]] = {c.topic: [] for c in wanted}
        reader = _open_reader(self.path)
        count = 0
        try:
            for conn, log_ns, data in reader.messages(connections=wanted):
                raws[conn.topic].append(data)
                logs[conn.topic].append(log_ns)
                count += 1
        except Exception as err:  # noqa: BLE001 - truncated chunks raise several kinds
            raise CorruptBagError(f'{self.where}: the storage is truncated or corrupted: '
                                  f'message {count + 1} does not read ({_reason(err)})') from err
        finally:
            reader.close()
        for conn in wanted:
            got = len(raws[conn.topic])
            if conn.msgcount and got != conn.msgcount:
                raise CorruptBagError(f'{self.where}: {conn.topic} has {conn.msgcount} messages '
                                      f'by its index but {got} could be read: the storage is '
                                      'truncated or corrupted')
            self._raw[conn.topic] = (raws[conn.topic], np.asarray(logs[conn.topic], np.int64))

    def _messages(self, topic: str) -> tuple[list[bytes], np.ndarray]:
        """Return the serialized messages of ``topic`` and drop them from the cache.

        A series is decoded once: holding a one-hour log's bytes after their decoding would
        double its memory (a second read of the topic reads the storage again).
        """
        self.prefetch([topic])
        raws, logs = self._raw.pop(topic)
        if not raws:
            raise LogTopicError(f'{self.where}: topic {topic} has no messages')
        return raws, logs

    def _store(self):
        if self._typestore is None:
            self._typestore = typestore_from_connections(self._connections, self.where)
        return self._typestore

    def _deserialize(self, topic: str) -> tuple[list, np.ndarray]:
        raws, logs = self._messages(topic)
        store = self._store()
        msgtype = self._types[topic]
        try:
            return [store.deserialize_cdr(data, msgtype) for data in raws], logs
        except Exception as err:  # noqa: BLE001 - a corrupted payload raises several kinds
            raise CorruptBagError(f'{self.where}: a message of {topic} does not decode: '
                                  f'{_reason(err)}') from err

    def _decode(self, topic: str, n_float64: int, reference, take=None):
        raws, _ = self._messages(topic)
        try:
            return decode_stamped(raws, n_float64, self._types[topic], reference, self._store(),
                                  take=take)
        except Exception as err:  # noqa: BLE001 - a corrupted payload raises several kinds
            raise CorruptBagError(f'{self.where}: a message of {topic} does not decode: '
                                  f'{_reason(err)}') from err

    # -- VehicleLog ------------------------------------------------------------------------

    def topics(self) -> dict[str, str]:
        """Return {topic: message type} of the bag."""
        return dict(self._types)

    def kind_of(self, topic: str) -> set[str]:
        """Return what ``topic`` gives, by its type."""
        msgtype = self._types.get(topic)
        if msgtype == MAGNETIC_FIELD and not topic.endswith(CALIBRATED_SUFFIX):
            return {'magnetometer'}
        if msgtype in ATTITUDE_TYPES:
            return {'attitude'}
        if msgtype == BATTERY_STATE:
            return {'scalar'}
        if msgtype == NAV_SAT_FIX:
            return {'position'}
        return set()

    def read_magnetometer(self, topic: str) -> Series:
        """Return the MagneticField readings [T] of ``topic``."""
        sec, nanosec, values, frame_ids = self._decode(
            topic, 12, lambda m: (m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z,
                                  *m.magnetic_field_covariance))
        frames = sorted({str(f) for f in frame_ids.tolist()})
        if len(frames) > 1:
            raise LogTopicError(f'{self.where}: {topic} carries readings in {len(frames)} '
                                f'frames ({", ".join(frames[:4])}): one sensor has one frame')
        time = sec.astype(np.float64) + nanosec.astype(np.float64) * 1e-9
        return sorted_series(Series(topic, 'magnetometer', time,
                                    np.ascontiguousarray(values[:, :3]), 'T',
                                    f'{topic}:magnetic_field', frames[0] if frames else ''))

    def read_attitude(self, topic: str) -> Series:
        """Return the attitude of ``topic`` as ENU/FLU quaternions (x, y, z, w)."""
        msgtype = self._types[topic]
        where = f'{self.where}: {topic}'
        note = f'{msgtype} orientation (ENU/FLU, REP-103)'
        frame = ''
        if msgtype in _FAST_ATTITUDE:
            n_float64, cut = _FAST_ATTITUDE[msgtype]
            sec, nanosec, values, frame_ids = self._decode(topic, n_float64,
                                                           _attitude_reference(msgtype),
                                                           take=min(cut.stop + 1, n_float64))
            time = sec.astype(np.float64) + nanosec.astype(np.float64) * 1e-9
            if msgtype == IMU and np.any(values[:, 4] == -1.0):
                first = int(np.flatnonzero(values[:, 4] == -1.0)[0])
                raise AttitudeError(f'{where}: sensor_msgs/Imu without orientation '
                                    f'(orientation_covariance[0] = -1 at message {first})')
            quat = values[:, cut]
            frame = str(frame_ids[0]) if len(frame_ids) else ''
        elif msgtype == ODOMETRY:
            msgs, _ = self._deserialize(topic)
            time = np.array([_stamp(m) for m in msgs], dtype=np.float64)
            quat = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                              m.pose.pose.orientation.z, m.pose.pose.orientation.w]
                             for m in msgs], dtype=np.float64).reshape(-1, 4)
            frame = msgs[0].header.frame_id
        else:
            msgs, logs = self._deserialize(topic)
            stamps = np.array([int(m.timestamp_sample or m.timestamp) for m in msgs],
                              dtype=np.float64)
            if np.all(stamps > _EPOCH_US):
                time = stamps * 1e-6
                note = 'px4_msgs VehicleAttitude q (w,x,y,z) FRD->NED, timestamp_sample'
            else:
                time = logs.astype(np.float64) * 1e-9
                note = ('px4_msgs VehicleAttitude q (w,x,y,z) FRD->NED, stamped by the receive '
                        'time of the bag (its timestamp is PX4 boot time)')
            wxyz = np.array([np.asarray(m.q, dtype=np.float64) for m in msgs]).reshape(-1, 4)
            wxyz = check_quaternions(wxyz, time, where)
            quat = enu_flu_from_ned_frd(wxyz[:, [1, 2, 3, 0]])
            if msgs and hasattr(msgs[0], 'quat_reset_counter'):
                note += attitude_reset_note(
                    time, [int(m.quat_reset_counter) for m in msgs],
                    [float(m.delta_q_reset[0]) for m in msgs]
                    if hasattr(msgs[0], 'delta_q_reset') else None)
        quat = check_quaternions(quat, time, where)
        return sorted_series(Series(topic, 'attitude', time, quat, '1', f'{topic}:orientation',
                                    frame or 'base_link', note))

    def read_scalar(self, topic: str, field: Optional[str]) -> Series:
        """Return ``field`` of ``topic`` (default: BatteryState ``current`` [A])."""
        msgtype = self._types[topic]
        if field is None or (msgtype == BATTERY_STATE and field == 'current'):
            time, current = self._battery_current(topic)
            return sorted_series(Series(topic, 'scalar', time, current, 'A',
                                        f'{topic}:current'))
        msgs, logs = self._deserialize(topic)
        values = np.empty(len(msgs))
        for i, msg in enumerate(msgs):
            values[i] = _field_value(msg, field, f'{self.where}: {topic}:{field}')
        if hasattr(msgs[0], 'header'):
            time = np.array([_stamp(m) for m in msgs], dtype=np.float64)
        else:
            time = logs.astype(np.float64) * 1e-9
        unit = 'A' if 'current' in field else '1'
        return sorted_series(Series(topic, 'scalar', time, values, unit, f'{topic}:{field}'))

    def _battery_current(self, topic: str) -> tuple[np.ndarray, np.ndarray]:
        """Return (header stamps [s], current [A]) read from BatteryState's leading floats.

        The CDR layout: header (stamp, frame_id), then float32 voltage, temperature, current;
        a message of another layout (big-endian) goes through the deserializer.
        """
        raws, _ = self._messages(topic)
        time = np.empty(len(raws))
        current = np.empty(len(raws))
        store = None
        for i, data in enumerate(raws):
            if data[:2] == b'\x00\x01' and len(data) >= 16:
                sec, nanosec, length = struct.unpack_from('<iII', data, 4)
                offset = 4 + ((12 + length + 3) // 4) * 4
                if offset + 12 <= len(data):
                    time[i] = sec + nanosec * 1e-9
                    current[i] = struct.unpack_from('<f', data, offset + 8)[0]
                    continue
            store = store or self._store()
            msg = store.deserialize_cdr(data, BATTERY_STATE)
            time[i] = _stamp(msg)
            current[i] = msg.current
        return time, current

    def read_position(self, topic: str) -> Series:
        """Return NavSatFix latitude, longitude [deg] and altitude [m] (no fix: NaN)."""
        msgs, _ = self._deserialize(topic)
        time = np.array([_stamp(m) for m in msgs], dtype=np.float64)
        values = np.array([[m.latitude, m.longitude, m.altitude] if m.status.status >= 0
                           else [np.nan] * 3 for m in msgs], dtype=np.float64).reshape(-1, 3)
        return sorted_series(Series(topic, 'position', time, values, 'deg,deg,m',
                                    f'{topic}:latitude,longitude,altitude'))


def _stamp(msg) -> float:
    return float(msg.header.stamp.sec) + float(msg.header.stamp.nanosec) * 1e-9


def _attitude_reference(msgtype: str):
    """Return the reference decoder (message -> float64 values) of a fast-path type."""
    if msgtype == IMU:
        return lambda m: (m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w,
                          *m.orientation_covariance, m.angular_velocity.x,
                          m.angular_velocity.y, m.angular_velocity.z,
                          *m.angular_velocity_covariance, m.linear_acceleration.x,
                          m.linear_acceleration.y, m.linear_acceleration.z,
                          *m.linear_acceleration_covariance)
    if msgtype == QUATERNION_STAMPED:
        return lambda m: (m.quaternion.x, m.quaternion.y, m.quaternion.z, m.quaternion.w)
    return lambda m: (m.pose.position.x, m.pose.position.y, m.pose.position.z,
                      m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                      m.pose.orientation.w)


def _field_value(msg, path: str, where: str) -> float:
    """Return the number at ``path`` (``a.b``, ``data[2]``) of a deserialized message."""
    value = msg
    for part in path.split('.'):
        match = re.fullmatch(r'([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?', part)
        if not match or not hasattr(value, match.group(1)):
            fields = ', '.join(f for f in getattr(value, '__dataclass_fields__', {})
                               if not f.startswith('__')) or 'none'
            raise LogTopicError(f'{where}: no field {part!r} (fields: {fields})')
        value = getattr(value, match.group(1))
        if match.group(2) is not None:
            try:
                value = value[int(match.group(2))]
            except (IndexError, TypeError) as err:
                raise LogTopicError(f'{where}: {part} is out of range') from err
    try:
        return float(value)
    except (TypeError, ValueError) as err:
        raise LogTopicError(f'{where}: is {type(value).__name__}, not a number') from err
