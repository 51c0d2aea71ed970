"""Read an ArduPilot DataFlash log (``.bin``) through ``pymavlink`` as a vehicle log.

Topics: the log's message names, ``NAME/<instance>`` for a message with an instance column
(``MAG/0``, ``BAT/0``, ``GPS/0``) and for the older numbered messages (``MAG``, ``MAG2``,
``MAG3`` are ``MAG/0``, ``MAG/1``, ``MAG/2``; ``BAT2`` is ``BAT/1``). ``MAG``, ``MAG2`` and
``MAG[1]`` are accepted as aliases. What each gives:

- ``MAG/N``: the magnetometer, milligauss -> T (1 mG = 1e-7 T), with ArduPilot's corrections
  undone (below); ``frame_id`` ``MAG/N``.
- ``ATT``: the attitude, ``Roll``, ``Pitch``, ``Yaw`` [deg] of the FRD body in the NED world
  (``R = Rz(yaw) Ry(pitch) Rx(roll)``), converted to ENU/FLU quaternions (x, y, z, w).
- ``BAT/N``: the battery current ``Curr`` [A]; any numeric field as ``MSG:FIELD``
  (``RCOU:C3``, ``CTUN:ThO``).
- ``GPS/N``: ``Lat``, ``Lng`` [deg] and ``Alt`` [m, MSL].

Time is ``TimeUS`` (or the oldest logs' ``TimeMS``) -> s, the autopilot's boot clock.

What the MAG reader undoes, from AP_Compass (``AP_Compass_Backend::correct_field``) and
AP_Logger's ``Write_Compass_instance``: the logged ``MagX..Z`` is the driver's field after
``rotate_field`` (board and ``COMPASS_ORIENTn`` rotation into the body frame), then
``mag = S D (m + ofs) + mot`` with ``ofs`` = ``COMPASS_OFSn_*``, ``S`` = ``COMPASS_SCALEn``
(only when within 0.85..1.4, as ``have_scale_factor``), ``D`` the symmetric matrix of
``COMPASS_DIAn_*`` (diagonal; zero means 1) and ``COMPASS_ODIn_*`` (off-diagonal), and ``mot``
the motor compensation logged as ``MOfsX..Z`` (``MOX..Z`` in newer logs; with
``COMPASS_MOTCT`` 2 recomputed as ``COMPASS_MOTn`` times the BAT/0 current where that agrees
with the logged whole milligauss). The reader returns
``m = (S D)^-1 (mag - mot) - ofs``, with each parameter's value at the reading's time (the
``PARM`` messages). The logged ``OfsX..Z`` (whole milligauss) are checked against the
parameters; where they disagree (offsets learnt in flight without a ``PARM`` message) the
logged offsets are used. Since ArduPilot 4.0 MAG instance N is the compass of priority N
(``COMPASS_PRIOn_ID``), whose parameters are those of the ``COMPASS_DEV_IDn`` with that id.

What it cannot undo: the rotation into the body frame (the readings stay in ArduPilot's
rotated frame, so a fitted mounting is the error of ``COMPASS_ORIENT``/``AHRS_ORIENTATION``,
not the sensor's mounting on the board); the truncation of the logged field, offsets and
motor terms to whole milligauss (100 nT: the reader takes each truncated value for the
middle of its interval, which removes the 50 nT bias of the truncation and leaves its 29 nT
rms; a logged motor term it cannot recompute keeps, under a steady load, up to 50 nT of its
truncation in the fitted offsets); the averaging of the driver's samples between two
log entries; a heater compensation (``HAL_HEATER_MAG_OFFSET`` boards); and firmware before
about 3.6, which added the motor term before ``D`` (the order matters only when ``mot`` is not
zero).
"""

from __future__ import annotations

import datetime
import os
import re
from typing import Optional

import numpy as np

from .files import check_readable_file
from .vehicle_log import (
    AttitudeError, check_quaternions, enu_flu_from_euler_ned, LogTopicError, Series, sorted_series,
    VehicleLog, VehicleLogError)

#: Milligauss to tesla.
TESLA_PER_MILLIGAUSS = 1e-7

#: ``have_scale_factor``'s range of a usable ``COMPASS_SCALEn``.
SCALE_RANGE = (0.85, 1.4)

_GPS_EPOCH = datetime.date(1980, 1, 6)
_KIND_BY_BASE = {'MAG': 'magnetometer', 'ATT': 'attitude', 'BAT': 'scalar', 'CURR': 'scalar',
                 'GPS': 'position'}
#: The EKF's MSG texts that announce a jump of its attitude (a yaw alignment or reset, a
#: lane switch), EKF2 and EKF3 alike.
_ATTITUDE_EVENTS = re.compile(r'(EKF\d?|NavEKF\d).*(yaw align|yaw reset|lane switch)',
                              re.IGNORECASE)
_SKIP = {'FMT', 'FMTU', 'UNIT', 'MULT', 'PARM', 'MSG', 'FILE', 'ISBH', 'ISBD'}


def untruncate(values: np.ndarray) -> np.ndarray:
    """Return the mean of the values an ``(int16_t)`` cast truncated to ``values`` [mG].

    C truncates toward zero, so a logged ``n != 0`` stands for ``n + 0.5 sign(n)`` on average
    (a 50 nT bias per component if taken as is); a logged 0 stands for 0.
    """
    return values + 0.5 * np.sign(values)


class DataFlashError(VehicleLogError):
    """A DataFlash log that cannot be read (the message names the file and the cause)."""


def _reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f'{type(err).__name__}: {text[0]}' if text else type(err).__name__


def _split_numbered(name: str) -> tuple[str, int]:
    """Return (base, instance) of an old numbered message name: ``MAG2`` -> (``MAG``, 1)."""
    match = re.fullmatch(r'(MAG|BAT|GPS|IMU|BARO)(\d)', name)
    if match:
        return match.group(1), int(match.group(2)) - 1
    return name, 0


class DataFlashLog(VehicleLog):
    """An ArduPilot DataFlash log opened with pymavlink's DFReader."""

    format = 'dataflash'

    def __init__(self, path: str | os.PathLike) -> None:
        """Open ``path``, read its formats and ``PARM`` messages."""
        super().__init__(check_readable_file(path, 'DataFlash log', DataFlashError))
        from pymavlink import DFReader

        try:
            self._df = DFReader.DFReader_binary(str(self.path), zero_time_base=False)
        except Exception as err:  # noqa: BLE001 - pymavlink raises several kinds on a bad file
            raise DataFlashError(f'{self.where}: not a readable DataFlash log '
                                 f'({_reason(err)})') from err
        self._columns: dict[str, dict[str, np.ndarray]] = {}
        self._topics: dict[str, tuple[str, Optional[int]]] = {}
        for type_id, fmt in self._df.formats.items():
            name = fmt.name
            if name in _SKIP or not self._df.counts[type_id]:
                continue
            instance_field = getattr(fmt, 'instance_field', None)
            if instance_field is None:
                base, number = _split_numbered(name)
                key = f'{base}/{number}' if base in ('MAG', 'BAT', 'GPS') else name
                self._topics[key] = (name, None)
                continue
            if name in _KIND_BY_BASE:
                for value in np.unique(self._read(name)[instance_field]).tolist():
                    self._topics[f'{name}/{int(value)}'] = (name, int(value))
            else:
                self._topics[name] = (name, None)
        self._params = self._read_params()

    # -- raw access ------------------------------------------------------------------------

    def _read(self, name: str) -> dict[str, np.ndarray]:
        """Return every message ``name`` as columns (cached)."""
        if name in self._columns:
            return self._columns[name]
        fmt = self._df.formats[self._df.name_to_id[name]]
        rows: list[list] = []
        try:
            self._df.rewind()
            while True:
                msg = self._df.recv_match(type=name)
                if msg is None:
                    break
                rows.append([getattr(msg, column) for column in fmt.columns])
        except Exception as err:  # noqa: BLE001 - a truncated log raises several kinds
            raise DataFlashError(f'{self.where}: message {len(rows) + 1} of {name} does not '
                                 f'read ({_reason(err)})') from err
        columns = {}
        for j, column in enumerate(fmt.columns):
            values = [row[j] for row in rows]
            try:
                columns[column] = np.asarray(values, dtype=np.float64)
            except (TypeError, ValueError):
                columns[column] = np.asarray(values, dtype=object)
        self._columns[name] = columns
        return columns

    def _read_params(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Return {parameter: (times [s], values)} of the ``PARM`` messages."""
        if 'PARM' not in self._df.name_to_id:
            return {}
        parm = self._read('PARM')
        time = self._time(parm)
        params: dict[str, tuple[list, list]] = {}
        for t, name, value in zip(time.tolist(), parm['Name'].tolist(), parm['Value'].tolist()):
            entry = params.setdefault(str(name), ([], []))
            entry[0].append(t)
            entry[1].append(float(value))
        return {k: (np.asarray(v[0]), np.asarray(v[1])) for k, v in params.items()}

    def param(self, name: str, at_s: np.ndarray, default: float) -> np.ndarray:
        """Return parameter ``name`` in effect at each time ``at_s`` [s] (first value before)."""
        if name not in self._params:
            return np.full(len(at_s), float(default))
        times, values = self._params[name]
        index = np.clip(np.searchsorted(times, at_s, side='right') - 1, 0, len(values) - 1)
        return values[index]

    @staticmethod
    def _time(columns: dict[str, np.ndarray]) -> np.ndarray:
        if 'TimeUS' in columns:
            return columns['TimeUS'] * 1e-6
        return columns['TimeMS'] * 1e-3

    def _rows(self, topic: str) -> dict[str, np.ndarray]:
        name, instance = self._topics[topic]
        columns = self._read(name)
        if instance is None:
            return columns
        fmt = self._df.formats[self._df.name_to_id[name]]
        keep = columns[fmt.instance_field] == instance
        return {k: v[keep] for k, v in columns.items()}

    # -- VehicleLog ------------------------------------------------------------------------

    def topics(self) -> dict[str, str]:
        """Return {topic: DataFlash message name}."""
        return {key: name for key, (name, _) in self._topics.items()}

    def kind_of(self, topic: str) -> set[str]:
        """Return what ``topic`` gives (by its message name)."""
        if topic not in self._topics:
            return set()
        base = _split_numbered(self._topics[topic][0])[0]
        kind = _KIND_BY_BASE.get(base)
        return {kind} if kind else set()

    def resolve(self, topic: str) -> str:
        """Return the topic name of ``MAG``, ``MAG2``, ``MAG[1]``, ``BAT``, ``GPS``."""
        match = re.fullmatch(r'([A-Z0-9_]+)\[(\d+)\]', topic)
        if match:
            topic = f'{match.group(1)}/{match.group(2)}'
        name, _, number = topic.partition('/')
        if (topic not in self._topics and number.isdigit() and name in self._topics
                and self._instance_field(name)):
            self._topics[topic] = (name, int(number))  # an instance of another message
        if topic in self._topics or '/' in topic:
            return topic
        base, number = _split_numbered(topic)
        candidate = f'{base}/{number}'
        return candidate if candidate in self._topics else topic

    def default_topic(self, kind: str) -> Optional[str]:
        """Return ``GPS/0`` for the position (ArduPilot's first GPS)."""
        return 'GPS/0' if kind == 'position' and 'GPS/0' in self._topics else None

    def read_magnetometer(self, topic: str) -> Series:
        """Return the readings of ``MAG/N`` with ArduPilot's corrections undone [T]."""
        rows = self._rows(topic)
        time = self._time(rows)
        priority = int(topic.rsplit('/', 1)[1])
        suffix, state_note = self._state_suffix(priority, time)
        logged = untruncate(np.stack([rows['MagX'], rows['MagY'], rows['MagZ']], axis=1))
        mot_names = ('MOfsX', 'MOfsY', 'MOfsZ') if 'MOfsX' in rows else ('MOX', 'MOY', 'MOZ')
        logged_motor = np.stack([rows.get(c, np.zeros(len(time))) for c in mot_names], axis=1)
        motor, recomputed = self._motor_offsets(suffix, time, logged_motor)
        offsets = np.stack([self.param(f'COMPASS_OFS{suffix}_{a}', time, 0.0) for a in 'XYZ'],
                           axis=1)
        logged_offsets = np.stack([rows['OfsX'], rows['OfsY'], rows['OfsZ']], axis=1)
        learnt = np.any(np.abs(np.trunc(offsets) - logged_offsets) > 1.0, axis=1)
        offsets[learnt] = untruncate(logged_offsets[learnt])
        diag = np.stack([self.param(f'COMPASS_DIA{suffix}_{a}', time, 1.0) for a in 'XYZ'],
                        axis=1)
        diag[np.all(diag == 0.0, axis=1)] = 1.0
        odi = np.stack([self.param(f'COMPASS_ODI{suffix}_{a}', time, 0.0) for a in 'XYZ'],
                       axis=1)
        scale = self.param(f'COMPASS_SCALE{suffix}', time, 0.0)
        scale = np.where((scale >= SCALE_RANGE[0]) & (scale <= SCALE_RANGE[1]), scale, 1.0)
        matrix = np.empty((len(time), 3, 3))
        matrix[:, 0] = np.stack([diag[:, 0], odi[:, 0], odi[:, 1]], axis=1)
        matrix[:, 1] = np.stack([odi[:, 0], diag[:, 1], odi[:, 2]], axis=1)
        matrix[:, 2] = np.stack([odi[:, 1], odi[:, 2], diag[:, 2]], axis=1)
        matrix *= scale[:, None, None]
        raw = np.linalg.solve(matrix, (logged - motor)[:, :, None])[:, :, 0] - offsets
        note = (f'MAG {topic}: undid COMPASS_OFS{suffix}, DIA{suffix}, ODI{suffix}, '
                f'SCALE{suffix} and the logged motor offsets{state_note}; left in the '
                'body-rotated frame of ArduPilot')
        if np.any(learnt):
            note += f'; {int(np.sum(learnt))} readings used the logged (learnt) offsets'
        if np.any(recomputed):
            note += (f'; the motor offsets of {int(np.sum(recomputed))} readings recomputed as '
                     f'COMPASS_MOT{suffix} x the BAT/0 current')
        return sorted_series(Series(topic, 'magnetometer', time, raw * TESLA_PER_MILLIGAUSS,
                                    'T', f'{topic}:MagX,MagY,MagZ', topic, note))

    def _motor_offsets(self, suffix: str, time: np.ndarray, logged: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
        """Return (motor offsets [mG] at each reading, mask of those recomputed).

        With ``COMPASS_MOTCT`` 2 (current) the offset is ``COMPASS_MOTn * current``, the
        current the battery monitor last gave (BAT/0 held to the reading's time): that is
        exact where its truncation equals the logged value (a steady current would otherwise
        leave the truncation's error, up to 50 nT, in the offsets). Elsewhere (throttle or
        per-motor compensation, a current logged out of step) the logged value is taken for
        the middle of its milligauss.
        """
        motor = untruncate(logged)
        recomputed = np.zeros(len(time), dtype=bool)
        if 'BAT/0' not in self._topics or not np.any(logged):
            return motor, recomputed
        current_type = self.param('COMPASS_MOTCT', time, 0.0) == 2.0
        if not np.any(current_type):
            return motor, recomputed
        battery = self._rows('BAT/0')
        if 'Curr' not in battery or not len(battery['Curr']):
            return motor, recomputed
        bat_time = self._time(battery)
        index = np.searchsorted(bat_time, time, side='right') - 1
        held = np.where(index >= 0, battery['Curr'][index.clip(0)], np.nan)
        factor = np.stack([self.param(f'COMPASS_MOT{suffix}_{a}', time, 0.0) for a in 'XYZ'],
                          axis=1)
        estimate = factor * held[:, None]
        recomputed = current_type & np.all(np.abs(np.trunc(estimate) - logged) <= 0.0,
                                           axis=1) & np.isfinite(held)
        motor[recomputed] = estimate[recomputed]
        return motor, recomputed

    def _state_suffix(self, priority: int, time: np.ndarray) -> tuple[str, str]:
        """Return the parameter suffix ('', '2', '3') of the compass of ``priority``."""
        state = priority
        note = ''
        prio = f'COMPASS_PRIO{priority + 1}_ID'
        if prio in self._params:
            dev_id = self.param(prio, time[:1], 0.0)[0]
            for s, name in enumerate(('COMPASS_DEV_ID', 'COMPASS_DEV_ID2', 'COMPASS_DEV_ID3')):
                if dev_id and name in self._params and self.param(name, time[:1], 0.0)[0] \
                        == dev_id:
                    state = s
                    note = f' (priority {priority + 1} is device id {int(dev_id)})'
                    break
        return ('' if state == 0 else str(state + 1)), note

    def read_attitude(self, topic: str) -> Series:
        """Return ATT roll, pitch, yaw [deg] (NED/FRD) as ENU/FLU quaternions."""
        rows = self._rows(topic)
        if not all(c in rows for c in ('Roll', 'Pitch', 'Yaw')):
            raise LogTopicError(f'{self.where}: {topic} has no Roll, Pitch, Yaw columns')
        time = self._time(rows)
        angles = np.stack([rows['Roll'], rows['Pitch'], rows['Yaw']], axis=1)
        bad = np.flatnonzero(~np.all(np.isfinite(angles), axis=1))
        if len(bad):
            i = int(bad[0])
            raise AttitudeError(f'{self.where}: {topic}: a NaN attitude (Roll, Pitch, Yaw) at '
                                f'sample {i} (t = {time[i]:.6f} s; {len(bad)} of {len(time)} '
                                'bad)')
        quat = check_quaternions(enu_flu_from_euler_ned(*angles.T), time,
                                 f'{self.where}: {topic}')
        note = 'ArduPilot ATT NED/FRD Euler to ENU/FLU xyzw' + self._attitude_events()
        return sorted_series(Series(topic, 'attitude', time, quat, '1', f'{topic}:Roll,Pitch,Yaw',
                                    'base_link', note))

    def _attitude_events(self) -> str:
        """Return '' or '; ...' naming the EKF's attitude jumps its MSG texts announce.

        ArduPilot's EKF says so when it aligns or resets its yaw ("EKF3 IMU0 yaw aligned",
        "... emergency yaw reset") and when it switches lanes ("EKF3 lane switch 1"): the
        attitude it logs (ATT) jumps there.
        """
        if 'MSG' not in self._df.name_to_id:
            return ''
        rows = self._read('MSG')
        events = [(t, str(text).strip()) for t, text in zip(self._time(rows).tolist(),
                                                            rows['Message'].tolist())
                  if _ATTITUDE_EVENTS.search(str(text))]
        if not events:
            return ''
        shown = ', '.join(f'"{text}" at {t:.3f} s' for t, text in events[:5])
        more = f' and {len(events) - 5} more' if len(events) > 5 else ''
        return (f'; the EKF aligned, reset or switched its attitude {len(events)} time'
                f'{"s" if len(events) > 1 else ""} (MSG: {shown}{more}): the attitude jumps '
                'there, and readings near one may fit worse')

    def _instance_field(self, name: str) -> Optional[str]:
        return getattr(self._df.formats[self._df.name_to_id[name]], 'instance_field', None)

    def read_scalar(self, topic: str, field: Optional[str]) -> Series:
        """Return ``field`` of ``topic`` (default the battery current ``Curr`` [A]).

        A message logged for several instances (``ESC``) needs one: ``ESC/2:Curr``.
        """
        rows = self._rows(topic)
        instance_field = self._instance_field(self._topics[topic][0])
        if self._topics[topic][1] is None and instance_field:
            instances = np.unique(rows[instance_field]).astype(int).tolist()
            if len(instances) > 1:
                raise LogTopicError(f'{self.where}: {topic} is logged for instances '
                                    f'{", ".join(map(str, instances))}: name one, as '
                                    f'{topic}/{instances[0]}:{field or "FIELD"}')
        field = field or 'Curr'
        if field not in rows or rows[field].dtype == object:
            numeric = [k for k, v in rows.items() if v.dtype != object and k != 'TimeUS']
            raise LogTopicError(f'{self.where}: {topic} has no numeric field {field} (fields: '
                                f'{", ".join(numeric)})')
        unit = 'A' if field == 'Curr' else '1'
        return sorted_series(Series(topic, 'scalar', self._time(rows),
                                    rows[field].astype(np.float64), unit, f'{topic}:{field}'))

    def read_position(self, topic: str) -> Series:
        """Return GPS Lat, Lng [deg] and Alt [m]; samples without a 3-D fix are NaN."""
        rows = self._rows(topic)
        values = np.stack([rows['Lat'], rows['Lng'], rows['Alt']], axis=1).astype(np.float64)
        if 'Status' in rows:
            values[rows['Status'] < 3] = np.nan
        return sorted_series(Series(topic, 'position', self._time(rows), values, 'deg,deg,m',
                                    f'{topic}:Lat,Lng,Alt'))

    def utc_date(self) -> Optional[datetime.date]:
        """Return the date of the first GPS fix (GPS week and milliseconds)."""
        for topic in sorted(t for t in self._topics if self.kind_of(t) == {'position'}):
            rows = self._rows(topic)
            if 'GWk' not in rows:
                continue
            valid = np.flatnonzero(rows['GWk'] > 0)
            if len(valid):
                i = int(valid[0])
                return _GPS_EPOCH + datetime.timedelta(weeks=float(rows['GWk'][i]),
                                                       milliseconds=float(rows['GMS'][i]))
        return None
