"""Write a vehicle's series (magnetometer, attitude, currents, position) into a rosbag2 bag.

The inverse of :mod:`.bag_series` for the standard types: ``sensor_msgs/MagneticField``,
``sensor_msgs/Imu`` (orientation only; REP-145: the angular velocity and linear acceleration
covariances are ``-1``, "not given"), ``sensor_msgs/BatteryState`` (``current``) and
``sensor_msgs/NavSatFix``. Used to turn a log into a bag and by the benchmark's one-hour
log. MagneticField and Imu messages are encoded as CDR bytes by a numpy layout of the header
and the float64 fields (all messages of a topic share one ``frame_id``, so one length);
:mod:`.bag_types`' decoder reads them back, and the rosbags deserializer agrees (tests).
Units: T, s, A, deg and m.
"""

from __future__ import annotations

import os
import pathlib
from typing import Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .bag_series import BATTERY_STATE, IMU, NAV_SAT_FIX
from .bag_types import MAGNETIC_FIELD
from .bags import BagWriter

_ENCAPSULATION = b'\x00\x01\x00\x00'


def _split_stamps(time_s: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (sec, nanosec, nanoseconds) of stamps [s], rounded to the nanosecond."""
    ns = np.round(np.asarray(time_s, dtype=np.float64) * 1e9).astype(np.int64)
    return ns // 1_000_000_000, ns % 1_000_000_000, ns


def encode_stamped(time_s: ArrayLike, frame_id: str, values: ArrayLike) -> list[bytes]:
    """Return little-endian CDR messages: a std_msgs/Header, then float64 ``values`` (N, k)."""
    values = np.ascontiguousarray(values, dtype='<f8')
    n, k = values.shape
    sec, nanosec, _ = _split_stamps(time_s)
    text = frame_id.encode('utf-8') + b'\x00'
    body = 12 + len(text)
    offset = 4 + ((body + 7) // 8) * 8
    size = offset + 8 * k
    block = np.zeros((n, size), dtype=np.uint8)
    block[:, 0:4] = np.frombuffer(_ENCAPSULATION, dtype=np.uint8)
    block[:, 4:8] = sec.astype('<i4').view(np.uint8).reshape(n, 4)
    block[:, 8:12] = nanosec.astype('<u4').view(np.uint8).reshape(n, 4)
    block[:, 12:16] = np.frombuffer(np.array([len(text)], dtype='<u4').tobytes(), np.uint8)
    block[:, 16:16 + len(text)] = np.frombuffer(text, dtype=np.uint8)
    block[:, offset:] = values.view(np.uint8).reshape(n, 8 * k)
    data = block.tobytes()
    return [data[i * size:(i + 1) * size] for i in range(n)]


def magnetic_field_messages(time_s: ArrayLike, field_T: ArrayLike, frame_id: str,
                            variance_T2: float = 0.0) -> list[bytes]:
    """Return MagneticField messages of readings (N, 3) [T] with a diagonal covariance."""
    field = np.asarray(field_T, dtype=np.float64).reshape(-1, 3)
    covariance = np.zeros((len(field), 9))
    covariance[:, [0, 4, 8]] = variance_T2
    return encode_stamped(time_s, frame_id, np.hstack([field, covariance]))


def imu_messages(time_s: ArrayLike, quaternions_xyzw: ArrayLike, frame_id: str,
                 orientation_variance_rad2: float = 0.0) -> list[bytes]:
    """Return Imu messages with only the orientation (x, y, z, w) given."""
    quat = np.asarray(quaternions_xyzw, dtype=np.float64).reshape(-1, 4)
    n = len(quat)
    values = np.zeros((n, 37))
    values[:, :4] = quat
    values[:, [4, 8, 12]] = orientation_variance_rad2
    values[:, 16] = -1.0  # angular_velocity_covariance[0]: not given
    values[:, 28] = -1.0  # linear_acceleration_covariance[0]: not given
    return encode_stamped(time_s, frame_id, values)


def battery_messages(time_s: ArrayLike, current_A: ArrayLike, typestore) -> list[bytes]:
    """Return BatteryState messages with ``current`` [A] (other fields NaN or unknown)."""
    cls = typestore.types[BATTERY_STATE]
    header_cls = typestore.types['std_msgs/msg/Header']
    time_cls = typestore.types['builtin_interfaces/msg/Time']
    sec, nanosec, _ = _split_stamps(time_s)
    out = []
    nan = float('nan')
    for s, ns, current in zip(sec.tolist(), nanosec.tolist(), np.asarray(current_A).tolist()):
        msg = cls(header=header_cls(stamp=time_cls(sec=s, nanosec=ns), frame_id='battery'),
                  voltage=nan, temperature=nan, current=float(current), charge=nan,
                  capacity=nan, design_capacity=nan, percentage=nan, power_supply_status=2,
                  power_supply_health=0, power_supply_technology=0, present=True,
                  cell_voltage=np.zeros(0, np.float32),
                  cell_temperature=np.zeros(0, np.float32), location='', serial_number='')
        out.append(typestore.serialize_cdr(msg, BATTERY_STATE))
    return out


def nav_sat_fix_messages(time_s: ArrayLike, positions: ArrayLike, typestore) -> list[bytes]:
    """Return NavSatFix messages of (N, 3) latitude, longitude [deg], altitude [m]."""
    cls = typestore.types[NAV_SAT_FIX]
    status_cls = typestore.types['sensor_msgs/msg/NavSatStatus']
    header_cls = typestore.types['std_msgs/msg/Header']
    time_cls = typestore.types['builtin_interfaces/msg/Time']
    sec, nanosec, _ = _split_stamps(time_s)
    out = []
    for s, ns, (lat, lon, alt) in zip(sec.tolist(), nanosec.tolist(),
                                      np.asarray(positions, dtype=float).tolist()):
        msg = cls(header=header_cls(stamp=time_cls(sec=s, nanosec=ns), frame_id='gps'),
                  status=status_cls(status=0, service=1), latitude=lat, longitude=lon,
                  altitude=alt, position_covariance=np.zeros(9),
                  position_covariance_type=0)
        out.append(typestore.serialize_cdr(msg, NAV_SAT_FIX))
    return out


def write_vehicle_bag(path: str | os.PathLike, *, magnetometer: tuple,
                      attitude: Optional[tuple] = None, currents: Sequence[tuple] = (),
                      position: Optional[tuple] = None, storage: str = 'mcap') -> pathlib.Path:
    """Write a bag with the given series, each ``(topic, time [s], values[, frame_id])``.

    ``magnetometer`` values (N, 3) [T]; ``attitude`` (N, 4) ENU/FLU xyzw as Imu;
    ``currents`` (N,) [A] as BatteryState; ``position`` (N, 3) as NavSatFix. Messages are
    written in stamp order, received at their stamp.
    """
    streams: list[tuple[str, str, np.ndarray, list[bytes]]] = []
    with BagWriter(path, storage) as writer:
        store = writer.typestore
        topic, time, values, *frame = magnetometer
        streams.append((topic, MAGNETIC_FIELD, np.asarray(time),
                        magnetic_field_messages(time, values, frame[0] if frame else 'mag')))
        if attitude is not None:
            topic, time, values, *frame = attitude
            streams.append((topic, IMU, np.asarray(time),
                            imu_messages(time, values, frame[0] if frame else 'base_link')))
        for topic, time, values, *_ in currents:
            streams.append((topic, BATTERY_STATE, np.asarray(time),
                            battery_messages(time, values, store)))
        if position is not None:
            topic, time, values, *_ = position
            streams.append((topic, NAV_SAT_FIX, np.asarray(time),
                            nav_sat_fix_messages(time, values, store)))
        for topic, msgtype, _, _ in streams:
            writer.add_topic(topic, msgtype)
        stamps = np.concatenate([_split_stamps(s[2])[2] for s in streams])
        which = np.concatenate([np.full(len(s[2]), i) for i, s in enumerate(streams)])
        index = np.concatenate([np.arange(len(s[2])) for s in streams])
        order = np.argsort(stamps, kind='stable')
        for k in order.tolist():
            stream = streams[int(which[k])]
            writer.write(stream[0], int(stamps[k]), stream[3][int(index[k])])
    return pathlib.Path(path)
