"""What a vehicle records, as named time series: the common face of bags, ULogs and DataFlash.

A rosbag2 bag (:mod:`.bag_series`), a PX4 ULog (:mod:`.ulog`) and an ArduPilot DataFlash log
(:mod:`.dataflash`) each open (:func:`.vehicle_sources.open_vehicle_log`) as a
:class:`VehicleLog` whose topics have names (a bag's
topics, ``sensor_mag/0``, ``MAG/0``), so that ``magcal fit SOURCE --topic --attitude
--current --position`` mean the same for the three. Each reader returns :class:`Series`:

- a magnetometer: ``values`` (N, 3) raw readings [T] in the sensor's own frame (``frame_id``);
- an attitude: ``values`` (N, 4) quaternions (x, y, z, w) mapping body (FLU) vectors into the
  world frame (ENU), REP-103/105, whatever the log's convention (:func:`enu_flu_from_ned_frd`);
- a scalar channel (a current [A], a throttle, any numeric field ``TOPIC:FIELD``): (N,);
- a position: (N, 3) geodetic latitude [deg], longitude [deg], altitude [m].

Times are seconds (float64), increasing. The readers leave the readings in their frame;
the attitude conversion from NED/FRD is::

    R_enu_flu = T_enu_ned @ R_ned_frd @ T_frd_flu,
    T_enu_ned = [[0, 1, 0], [1, 0, 0], [0, 0, -1]],  T_frd_flu = diag(1, -1, -1)

so a heading (NED yaw) psi is an ENU yaw of 90 deg - psi: a vehicle heading north has ENU
yaw +90 deg, one that yaws 90 deg to the east (NED yaw +90) turns by -90 deg about ENU up.
"""

from __future__ import annotations

import abc
import dataclasses
import datetime
import math
import os
import pathlib
from typing import Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import SourceError

#: World ENU from world NED, and body FRD from body FLU (both their own inverse).
T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_FRD_FLU = np.diag([1.0, -1.0, -1.0])

#: A quaternion whose norm is further than this from 1 is refused (float32 logs are ~1e-7).
UNIT_TOLERANCE = 1e-3

KINDS = ('magnetometer', 'attitude', 'scalar', 'position')


class VehicleLogError(SourceError):
    """A vehicle log (ULog, DataFlash, a bag's topics) that cannot give what was asked."""


class LogTopicError(VehicleLogError):
    """A topic that is not in the log, is of another type, or is one of several to choose."""


class AttitudeError(VehicleLogError):
    """An attitude series that cannot be used: NaN or non-unit quaternions, no samples."""


@dataclasses.dataclass(frozen=True)
class Series:
    """One named time series of a log (see the module docstring for ``values`` by kind).

    ``time`` [s] is increasing; ``unit`` is the SI unit of ``values`` (``'T'``, ``'1'``,
    ``'A'``, ``'deg,deg,m'``); ``source`` says where exactly it was read
    (``battery_status/0:current_a``); ``note`` what the reader did to the logged values
    (e.g. the DataFlash corrections it undid).
    """

    name: str
    kind: str
    time: NDArray[np.float64]
    values: NDArray[np.float64]
    unit: str
    source: str = ''
    frame_id: str = ''
    note: str = ''

    def __len__(self) -> int:
        """Return the number of samples."""
        return len(self.time)


class VehicleLog(abc.ABC):
    """A log opened for reading: its topics by name and type, and readers of series.

    Subclasses implement :meth:`topics` ({name: type}), :meth:`kind_of` (which of
    :data:`KINDS` a topic can give) and the ``read_*`` methods; the module functions
    :func:`magnetometer`, :func:`attitude`, :func:`scalar` and :func:`position` choose the
    topic and check it.
    """

    #: ``'bag'``, ``'ulog'`` or ``'dataflash'``.
    format: str = ''

    def __init__(self, path: str | os.PathLike) -> None:
        """Remember the log's path (subclasses open it)."""
        self.path = pathlib.Path(path)

    @property
    def where(self) -> str:
        """Return the log's path as a message prefix."""
        return str(self.path)

    @abc.abstractmethod
    def topics(self) -> dict[str, str]:
        """Return {topic name: message type} of the log."""

    @abc.abstractmethod
    def kind_of(self, topic: str) -> set[str]:
        """Return the kinds of series (of :data:`KINDS`) ``topic`` can give without a field."""

    @abc.abstractmethod
    def read_magnetometer(self, topic: str) -> Series:
        """Return the raw readings of magnetometer ``topic``."""

    @abc.abstractmethod
    def read_attitude(self, topic: str) -> Series:
        """Return the attitude of ``topic`` as ENU/FLU quaternions (x, y, z, w)."""

    @abc.abstractmethod
    def read_scalar(self, topic: str, field: Optional[str]) -> Series:
        """Return the numeric ``field`` of ``topic`` (None: the topic type's current)."""

    @abc.abstractmethod
    def read_position(self, topic: str) -> Series:
        """Return the geodetic positions of ``topic``."""

    def utc_date(self) -> Optional[datetime.date]:
        """Return the UTC date the log was recorded, if the log says (GPS time), else None."""
        return None

    def resolve(self, topic: str) -> str:
        """Return the log's name for ``topic`` (aliases such as ``MAG2`` -> ``MAG/1``)."""
        return topic

    def default_topic(self, kind: str) -> Optional[str]:
        """Return the topic of ``kind`` the autopilot itself uses, when it has several."""
        return None

    def topics_of_kind(self, kind: str) -> list[str]:
        """Return the sorted topics that can give a series of ``kind``."""
        return sorted(name for name in self.topics() if kind in self.kind_of(name))


# -- choosing topics -------------------------------------------------------------------------


def _listed(names: Sequence[str]) -> str:
    return ', '.join(names) if names else 'none'


def _choose(log: VehicleLog, topic: Optional[str], kind: str, what: str, option: str) -> str:
    """Return the topic of ``kind`` to read: ``topic`` checked, or the log's only one."""
    candidates = log.topics_of_kind(kind)
    if topic is None:
        if not candidates:
            found = ', '.join(f'{n} ({t})' for n, t in sorted(log.topics().items()))
            raise LogTopicError(f'{log.where}: no {what} in the log (it has '
                                f'{found or "no topics"})')
        if len(candidates) > 1 and log.default_topic(kind) in candidates:
            return str(log.default_topic(kind))
        if len(candidates) > 1:
            raise LogTopicError(f'{log.where}: several {what} topics: {_listed(candidates)}; '
                                f'pick one with {option}')
        return candidates[0]
    name = log.resolve(topic)
    topics = log.topics()
    if name not in topics:
        raise LogTopicError(f'{log.where}: no topic {topic} in the log ({what} topics: '
                            f'{_listed(candidates)})')
    if kind not in log.kind_of(name):
        raise LogTopicError(f'{log.where}: {option} {topic} is {topics[name]}, a type that '
                            f'gives no {what} (the {what} topics: {_listed(candidates)})')
    return name


def magnetometer(log: VehicleLog, topic: Optional[str] = None) -> Series:
    """Return the raw readings of ``topic`` (default: the log's only magnetometer).

    A log without raw magnetometer data raises :class:`LogTopicError` naming what it has.
    """
    series = log.read_magnetometer(_choose(log, topic, 'magnetometer',
                                           'raw magnetometer data', '--topic'))
    if not len(series):
        raise LogTopicError(f'{log.where}: {series.name} has no readings')
    return series


def attitude(log: VehicleLog, topic: Optional[str]) -> Series:
    """Return the attitude of ``topic`` (ENU/FLU xyzw), checked unit and finite."""
    series = log.read_attitude(_choose(log, topic, 'attitude', 'attitude', '--attitude'))
    if not len(series):
        raise AttitudeError(f'{log.where}: attitude topic {series.name} has no samples')
    return series


def position(log: VehicleLog, topic: Optional[str]) -> Series:
    """Return the positions of ``topic`` (latitude, longitude [deg], altitude [m])."""
    series = log.read_position(_choose(log, topic, 'position', 'position', '--position'))
    good = np.all(np.isfinite(series.values), axis=1)
    if not np.any(good):
        raise VehicleLogError(f'{log.where}: position topic {series.name} has no fix')
    return dataclasses.replace(series, time=series.time[good], values=series.values[good])


def split_channel(spec: str) -> tuple[str, Optional[str]]:
    """Split ``TOPIC[:FIELD]`` (``/battery_state``, ``BAT:Curr``) into (topic, field or None)."""
    topic, sep, field = str(spec).partition(':')
    if not topic or (sep and not field):
        raise LogTopicError(f'--current {spec!r}: expected TOPIC or TOPIC:FIELD')
    return topic, (field or None)


def scalar(log: VehicleLog, spec: str) -> Series:
    """Return the channel ``TOPIC[:FIELD]`` (no field: the topic type's current [A])."""
    topic, field = split_channel(spec)
    name = log.resolve(topic)
    topics = log.topics()
    if name not in topics:
        raise LogTopicError(f'{log.where}: no topic {topic} in the log (topics: '
                            f'{_listed(sorted(topics))})')
    if field is None and 'scalar' not in log.kind_of(name):
        raise LogTopicError(f'{log.where}: {topic} is {topics[name]}, which has no current: '
                            f'name a numeric field as {topic}:FIELD (current topics: '
                            f'{_listed(log.topics_of_kind("scalar"))})')
    series = log.read_scalar(name, field)
    good = np.isfinite(series.values)
    if not np.any(good):
        raise VehicleLogError(f'{log.where}: {series.source} has no finite value')
    return dataclasses.replace(series, time=series.time[good], values=series.values[good])


# -- time and frames -------------------------------------------------------------------------


def sorted_series(series: Series) -> Series:
    """Return ``series`` in increasing time with repeated stamps dropped (the first kept)."""
    time = np.asarray(series.time, dtype=float)
    if len(time) and np.all(np.diff(time) > 0.0):
        return series
    order = np.argsort(time, kind='stable')
    time = time[order]
    keep = np.concatenate([[True], np.diff(time) > 0.0]) if len(time) else np.zeros(0, bool)
    return dataclasses.replace(series, time=time[keep], values=series.values[order][keep])


def check_quaternions(quaternions: ArrayLike, time: ArrayLike, where: str) -> NDArray:
    """Return the quaternions normalised; raise AttitudeError at a NaN or non-unit one.

    The message names the first bad sample (index, stamp [s], norm).
    """
    q = np.asarray(quaternions, dtype=float).reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~(np.abs(norm - 1.0) <= UNIT_TOLERANCE))
    if len(bad):
        i = int(bad[0])
        stamp = float(np.asarray(time, dtype=float)[i])
        what = 'a NaN' if not np.all(np.isfinite(q[i])) else f'a non-unit (norm {norm[i]:.6g})'
        raise AttitudeError(f'{where}: {what} quaternion at sample {i} (t = {stamp:.6f} s; '
                            f'{len(bad)} of {len(q)} bad)')
    return q / norm[:, None]


def enu_flu_from_ned_frd(quaternions_xyzw: ArrayLike) -> NDArray[np.float64]:
    """Return ENU/FLU quaternions (x, y, z, w) of NED/FRD ones (x, y, z, w).

    ``R_enu_flu = T_enu_ned @ R_ned_frd @ T_frd_flu`` (see the module docstring).
    """
    from scipy.spatial.transform import Rotation

    ned = Rotation.from_quat(np.asarray(quaternions_xyzw, dtype=float).reshape(-1, 4))
    enu = Rotation.from_matrix(T_ENU_NED) * ned * Rotation.from_matrix(T_FRD_FLU)
    return enu.as_quat()


def enu_flu_from_euler_ned(roll_deg: ArrayLike, pitch_deg: ArrayLike, yaw_deg: ArrayLike
                           ) -> NDArray[np.float64]:
    """Return ENU/FLU quaternions of NED/FRD Euler angles [deg] (ArduPilot's ATT).

    ``R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll)`` (intrinsic z-y'-x'', aerospace convention).
    """
    from scipy.spatial.transform import Rotation

    angles = np.stack([np.asarray(yaw_deg, dtype=float), np.asarray(pitch_deg, dtype=float),
                       np.asarray(roll_deg, dtype=float)], axis=-1).reshape(-1, 3)
    ned = Rotation.from_euler('ZYX', angles, degrees=True)
    return enu_flu_from_ned_frd(ned.as_quat())


def enu_yaw_deg(quaternions_xyzw: ArrayLike) -> NDArray[np.float64]:
    """Return the ENU yaw [deg] (body x from east, counter-clockwise about up) of ENU/FLU q."""
    from scipy.spatial.transform import Rotation

    forward = Rotation.from_quat(np.asarray(quaternions_xyzw, dtype=float).reshape(-1, 4)
                                 ).apply([1.0, 0.0, 0.0])
    return np.degrees(np.arctan2(forward[:, 1], forward[:, 0]))


def median_period(time: NDArray[np.float64]) -> float:
    """Return the median interval [s] of increasing stamps (NaN for fewer than two)."""
    return float(np.median(np.diff(time))) if len(time) > 1 else math.nan


def attitude_reset_note(time: NDArray[np.float64], counter: Optional[ArrayLike],
                        delta_w: Optional[ArrayLike] = None) -> str:
    """Return '' or '; ...' naming the attitude resets of a PX4 estimator's attitude.

    A reset is a step of ``counter`` (VehicleAttitude's ``quat_reset_counter``, one value
    per sample of ``time`` [s]); its size is the angle of the rotation whose w is ``delta_w``
    (``delta_q_reset[0]``, logged with it) [deg], where given.
    """
    if counter is None or len(counter) < 2:
        return ''
    steps = np.flatnonzero(np.diff(np.asarray(counter, dtype=np.int64)) != 0) + 1
    if not len(steps):
        return ''
    if delta_w is not None:
        w = np.abs(np.asarray(delta_w, dtype=np.float64)[steps])
        angles = [f'{math.degrees(2.0 * math.acos(min(1.0, v))):.2f} deg' for v in w]
    else:
        angles = ['size not logged'] * len(steps)
    shown = ', '.join(f'{time[k]:.3f} s ({a})' for k, a in list(zip(steps, angles))[:5])
    more = f' and {len(steps) - 5} more' if len(steps) > 5 else ''
    return (f'; the estimator reset its attitude {len(steps)} time'
            f'{"s" if len(steps) > 1 else ""} (quat_reset_counter) at {shown}{more}: the '
            'attitude jumps there, and readings near a reset may fit worse')
