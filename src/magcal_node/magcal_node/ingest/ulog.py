"""Read a PX4 ULog (``.ulg``) through ``pyulog`` as a :class:`~.vehicle_log.VehicleLog`.

Topics are named ``<uORB topic>/<instance>`` (``sensor_mag/0``, ``sensor_mag/1``,
``battery_status/0``); a name without the instance means instance 0. What each gives:

- ``sensor_mag/N``: the raw magnetometer, fields ``x, y, z`` [gauss] -> T (1 G = 1e-4 T),
  in the frame the driver publishes (PX4's driver layer applies the sensor's fixed board
  rotation; the calibration ``CAL_MAGn_*`` and ``SENS_BOARD_ROT`` are not applied);
  ``frame_id`` is the topic name.
- a topic with ``q[0..3]`` (``vehicle_attitude``, ``vehicle_attitude_groundtruth``,
  ``estimator_attitude``): the attitude, ``q`` = (w, x, y, z) rotating FRD body vectors into
  the NED world, converted to ENU/FLU (x, y, z, w) as :mod:`.vehicle_log` says. Where the
  estimator reset its attitude during the log (``quat_reset_counter`` steps; EKF2 does at a
  yaw alignment or a heading reset), the series' note says when and by how much
  (``delta_q_reset``): the attitude jumps there, which its slow bias model does not follow.
- ``battery_status/N``: the current ``current_a`` [A] (any field as ``battery_status/0:F``).
- ``vehicle_gps_position``, ``sensor_gps``, ``vehicle_global_position``: latitude and
  longitude [deg] and altitude (MSL) [m]: ``latitude_deg``/``longitude_deg``/
  ``altitude_msl_m`` where logged, else ``lat``/``lon``/``alt`` (integers are 1e-7 deg and
  mm, floats deg and m).
- any numeric field as ``TOPIC:FIELD`` (``actuator_outputs/0:output[0]``).

Time is ``timestamp_sample`` where the topic has it, else ``timestamp`` [us] -> s: the
readings and the attitude are on the same clock (PX4's boot time).
"""

from __future__ import annotations

import datetime
import os
from typing import Optional

import numpy as np

from .files import check_readable_file
from .vehicle_log import (
    attitude_reset_note, AttitudeError, check_quaternions, enu_flu_from_ned_frd, LogTopicError,
    Series, sorted_series, VehicleLog, VehicleLogError)

#: Gauss to tesla.
TESLA_PER_GAUSS = 1e-4

MAG_TOPICS = ('sensor_mag',)
CURRENT_TOPICS = {'battery_status': 'current_a'}
POSITION_TOPICS = ('vehicle_gps_position', 'sensor_gps', 'vehicle_global_position')
_QUATERNION = ('q[0]', 'q[1]', 'q[2]', 'q[3]')


class ULogError(VehicleLogError):
    """A ULog that cannot be read (the message names the file and the cause)."""


def _reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f'{type(err).__name__}: {text[0]}' if text else type(err).__name__


class ULogLog(VehicleLog):
    """A PX4 ULog opened with pyulog (only the topics magcal can use are parsed at first)."""

    format = 'ulog'

    def __init__(self, path: str | os.PathLike) -> None:
        """Check ``path`` and read its formats; the data are parsed on first use."""
        super().__init__(check_readable_file(path, 'ULog', ULogError))
        header = self._parse(None, header_only=True)
        self._formats = {name: [f[2] for f in fmt.fields]
                         for name, fmt in header.message_formats.items()}
        wanted = [name for name, fields in self._formats.items() if self._kinds(name, fields)]
        self._ulog = self._parse(wanted)
        self._data = {f'{d.name}/{d.multi_id}': d for d in self._ulog.data_list}

    def _parse(self, names, header_only: bool = False):
        from pyulog import ULog

        try:
            return ULog(str(self.path), message_name_filter_list=names,
                        parse_header_only=header_only)
        except Exception as err:  # noqa: BLE001 - pyulog raises several kinds on a bad file
            raise ULogError(f'{self.where}: not a readable ULog ({_reason(err)})') from err

    @staticmethod
    def _kinds(name: str, fields) -> set[str]:
        kinds = set()
        if name in MAG_TOPICS:
            kinds.add('magnetometer')
        if all(q in fields for q in _QUATERNION) or 'q' in fields:
            kinds.add('attitude')
        if name in CURRENT_TOPICS:
            kinds.add('scalar')
        if name in POSITION_TOPICS:
            kinds.add('position')
        return kinds

    def topics(self) -> dict[str, str]:
        """Return {``name/instance``: uORB topic} of the parsed topics."""
        return {key: data.name for key, data in self._data.items()}

    def kind_of(self, topic: str) -> set[str]:
        """Return what ``topic`` gives (see the module docstring)."""
        data = self._data.get(topic)
        return self._kinds(data.name, list(data.data)) if data is not None else set()

    def resolve(self, topic: str) -> str:
        """Return ``topic`` with its instance (``vehicle_attitude`` -> ``vehicle_attitude/0``).

        A topic magcal does not parse at first (``actuator_outputs``) is parsed now.
        """
        name = topic.strip('/')
        if '/' not in name:
            name = f'{name}/0'
        if name not in self._data and name.rsplit('/', 1)[0] in self._formats:
            extra = self._parse([name.rsplit('/', 1)[0]])
            for data in extra.data_list:
                self._data.setdefault(f'{data.name}/{data.multi_id}', data)
        return name

    def default_topic(self, kind: str) -> Optional[str]:
        """Return ``vehicle_attitude/0`` and the first GPS of :data:`POSITION_TOPICS`."""
        names = {'attitude': ('vehicle_attitude',), 'position': POSITION_TOPICS}.get(kind, ())
        for name in names:
            if f'{name}/0' in self._data:
                return f'{name}/0'
        return None

    def _time(self, topic: str) -> np.ndarray:
        data = self._data[topic].data
        stamps = data.get('timestamp_sample')
        if stamps is None or not np.all(stamps > 0):
            stamps = data['timestamp']
        return np.asarray(stamps, dtype=np.float64) * 1e-6

    def read_magnetometer(self, topic: str) -> Series:
        """Return ``sensor_mag/N`` x, y, z [G] as tesla."""
        data = self._data[topic].data
        field = np.stack([data['x'], data['y'], data['z']], axis=1).astype(np.float64)
        return sorted_series(Series(topic, 'magnetometer', self._time(topic),
                                    field * TESLA_PER_GAUSS, 'T', f'{topic}:x,y,z', topic,
                                    'sensor_mag [G] * 1e-4; no calibration applied'))

    def read_attitude(self, topic: str) -> Series:
        """Return ``q`` (w, x, y, z; FRD -> NED) as ENU/FLU (x, y, z, w)."""
        data = self._data[topic].data
        time = self._time(topic)
        names = _QUATERNION if _QUATERNION[0] in data else ('q',)
        if len(names) == 1:
            raise AttitudeError(f'{self.where}: {topic} has no q[0..3] fields')
        wxyz = np.stack([data[n] for n in names], axis=1).astype(np.float64)
        wxyz = check_quaternions(wxyz, time, f'{self.where}: {topic}')
        quat = enu_flu_from_ned_frd(wxyz[:, [1, 2, 3, 0]])
        note = 'PX4 q (w,x,y,z) FRD->NED to ENU/FLU xyzw' + attitude_reset_note(
            time, data.get('quat_reset_counter'), data.get('delta_q_reset[0]'))
        return sorted_series(Series(topic, 'attitude', time, quat, '1', f'{topic}:q',
                                    'base_link', note))

    def read_scalar(self, topic: str, field: Optional[str]) -> Series:
        """Return ``field`` of ``topic`` (default ``current_a`` of battery_status) as float."""
        data = self._data[topic]
        if field is None:
            field = CURRENT_TOPICS[data.name]
        if field not in data.data:
            numeric = [k for k, v in data.data.items()
                       if np.issubdtype(np.asarray(v).dtype, np.number) and k != 'timestamp']
            raise LogTopicError(f'{self.where}: {topic} has no field {field} (fields: '
                                f'{", ".join(numeric)})')
        values = np.asarray(data.data[field])
        if not np.issubdtype(values.dtype, np.number):
            raise LogTopicError(f'{self.where}: {topic}:{field} is not numeric')
        unit = 'A' if field.startswith('current') else '1'
        return sorted_series(Series(topic, 'scalar', self._time(topic),
                                    values.astype(np.float64), unit, f'{topic}:{field}'))

    def read_position(self, topic: str) -> Series:
        """Return latitude, longitude [deg] and altitude [m] of a GPS or position topic."""
        data = self._data[topic].data
        if 'latitude_deg' in data:
            lat, lon = data['latitude_deg'], data['longitude_deg']
            alt = data.get('altitude_msl_m', np.zeros(len(lat)))
        else:
            lat, lon, alt = data['lat'], data['lon'], data['alt']
            if np.issubdtype(np.asarray(lat).dtype, np.integer):
                lat, lon, alt = lat * 1e-7, lon * 1e-7, alt * 1e-3
        values = np.stack([lat, lon, alt], axis=1).astype(np.float64)
        fixed = ~np.all(values[:, :2] == 0.0, axis=1)  # no fix yet: 0, 0
        values[~fixed] = np.nan
        return sorted_series(Series(topic, 'position', self._time(topic), values,
                                    'deg,deg,m', f'{topic}:lat,lon,alt'))

    def utc_date(self) -> Optional[datetime.date]:
        """Return the UTC date of the first GPS fix with a time (``time_utc_usec``)."""
        for key in sorted(self._data):
            utc = self._data[key].data.get('time_utc_usec')
            if utc is None:
                continue
            valid = np.asarray(utc)[np.asarray(utc) > 946684800 * 10**6]
            if len(valid):
                return datetime.datetime.fromtimestamp(int(valid[0]) * 1e-6,
                                                       datetime.timezone.utc).date()
        return None
