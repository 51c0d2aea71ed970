"""The interference channels of a calibration in service: where they are read, and their values.

Shared by the ``magnetometer_corrector`` node (live, from its buffer of each channel's
messages) and ``magcal apply`` (offline, from a CSV column or a bag topic), so that both
correct a reading with the same value of each channel (no ROS here).

A term of a calibration (:class:`~magcal_node.calibration.models.interference.InterferenceTerm`)
names its channel's ``source``: ``TOPIC`` (a ``sensor_msgs/BatteryState``, whose ``current``
[A] is taken) or ``TOPIC:FIELD`` (a numeric field of any message, dotted for a nested one,
``[i]`` for an element of an array: ``/motors:current[2]``). A reading stamped ``t`` takes
its channel at ``t - tau`` (the term's delay): linear interpolation between the samples
either side, the latest sample held after the last one. The channel is *stale* there when
the latest sample at or before ``t - tau`` is more than ``timeout_s`` older, and *missing*
when there is none: the corrector then takes the term's ``reference_value`` and widens the
covariance (:mod:`magcal_node.deploy.correction`).
"""

from __future__ import annotations

import math
import re
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..calibration.errors import MagcalError

#: Default: a channel whose latest sample is this much [s] older than the instant a reading
#: needs it for is stale.
REGRESSOR_TIMEOUT_S = 1.0
#: The field a bare ``TOPIC`` source takes (``sensor_msgs/BatteryState``'s battery current).
DEFAULT_FIELD = 'current'
#: How long [s] a buffer keeps samples beyond the largest delay and the timeout.
BUFFER_MARGIN_S = 5.0

_TOPIC = re.compile(r'^[~/]?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$')
_FIELD = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?)*$')
_PART = re.compile(r'([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?')


class RegressorSourceError(MagcalError):
    """A channel source that is no ``TOPIC[:FIELD]``, or a message without that field."""


def parse_source(source: str) -> tuple[str, str]:
    """Return ``(topic, field)`` of ``TOPIC[:FIELD]`` (the field defaults to ``current``).

    Raises RegressorSourceError for a source that is no ROS topic name (a log's channel,
    ``battery_status.current_a``, needs a topic given for it).
    """
    topic, _, field = str(source).partition(':')
    field = field or DEFAULT_FIELD
    if not _TOPIC.match(topic):
        raise RegressorSourceError(f'{source!r} is no ROS topic (TOPIC[:FIELD])')
    if not _FIELD.match(field):
        raise RegressorSourceError(f'{source!r}: {field!r} is no message field (a name, '
                                   'dotted for a nested one, [i] for an array element)')
    return topic, field


def field_value(msg: Any, field: str) -> float:
    """Return the numeric ``field`` of a message (dotted, ``[i]`` indices) as a float.

    Duck-typed: rclpy messages and rosbags' deserialised ones alike. Raises
    RegressorSourceError naming the field when the message has no such numeric field.
    """
    value = msg
    for part in field.split('.'):
        name, index = _PART.fullmatch(part).groups()
        if not hasattr(value, name):
            raise RegressorSourceError(f'{type(msg).__name__} has no field {field!r}')
        value = getattr(value, name)
        if index is not None:
            try:
                value = value[int(index)]
            except (IndexError, TypeError) as err:
                raise RegressorSourceError(f'{field!r}: {err}') from err
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise RegressorSourceError(f'{type(msg).__name__}.{field} is no number '
                                   f'({type(value).__name__})')
    return float(value)


def regressor_values(time_s: ArrayLike, value: ArrayLike, at_s: ArrayLike,
                     timeout_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return a channel's value and slope at each of ``at_s`` [s] (see the module docstring).

    ``time_s`` (increasing) and ``value`` are its samples. The value is interpolated between
    the samples either side of ``at_s``, held after the last; the slope [unit/s] is that
    segment's (0 where held). Both are NaN where the channel is stale or missing.
    """
    t = np.asarray(time_s, dtype=float)
    u = np.asarray(value, dtype=float)
    q = np.atleast_1d(np.asarray(at_s, dtype=float))
    out = np.full(q.shape, math.nan)
    slope = np.full(q.shape, math.nan)
    if t.size == 0:
        return out, slope
    i = np.searchsorted(t, q, side='right') - 1
    fresh = (i >= 0) & (q - t[np.maximum(i, 0)] <= timeout_s)
    inside = fresh & (i < t.size - 1)
    held = fresh & ~inside
    out[held] = u[i[held]]
    slope[held] = 0.0
    k = i[inside]
    step = (u[k + 1] - u[k]) / (t[k + 1] - t[k])
    slope[inside] = step
    out[inside] = u[k] + step * (q[inside] - t[k])
    return out, slope


class LatestRegressors:
    """A buffer of each interference channel's recent samples, by message stamp."""

    def __init__(self, names: Sequence[str], delays_s: Sequence[float] = (),
                 timeout_s: float = REGRESSOR_TIMEOUT_S) -> None:
        """Start empty for the channels ``names`` (their delays [s] set how long samples stay).

        ``timeout_s`` [s]: how much older than the instant it is wanted for the latest sample
        may be (see :func:`regressor_values`).
        """
        if not math.isfinite(timeout_s) or timeout_s < 0.0:
            raise RegressorSourceError(f'the regressor timeout must be >= 0 s, not {timeout_s}')
        self.timeout_s = float(timeout_s)
        self.names = list(names)
        largest = max([abs(float(d)) for d in delays_s] + [0.0])
        self.horizon_s = largest + self.timeout_s + BUFFER_MARGIN_S
        self._time: dict[str, list[float]] = {n: [] for n in self.names}
        self._value: dict[str, list[float]] = {n: [] for n in self.names}
        self._sorted = dict.fromkeys(self.names, True)
        self._newest = dict.fromkeys(self.names, -math.inf)
        #: The samples as arrays, made when asked for after an update.
        self._arrays: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        #: Samples taken per channel (non-finite ones are not).
        self.received = dict.fromkeys(self.names, 0)

    def update(self, name: str, stamp_s: float, value: float) -> None:
        """Take one sample of channel ``name`` (a non-finite stamp or value is ignored)."""
        if not (math.isfinite(stamp_s) and math.isfinite(value)):
            return
        times, values = self._time[name], self._value[name]
        if times and stamp_s < times[-1]:
            self._sorted[name] = False
        times.append(float(stamp_s))
        values.append(float(value))
        self._arrays.pop(name, None)
        self.received[name] += 1
        newest = self._newest[name] = max(self._newest[name], float(stamp_s))
        if len(times) > 64 and times[0] < newest - 2.0 * self.horizon_s:
            self._trim(name, newest - self.horizon_s)

    def _trim(self, name: str, oldest_s: float) -> None:
        self._sort(name)
        times = self._time[name]
        first = int(np.searchsorted(times, oldest_s))
        del times[:first]
        del self._value[name][:first]

    def _sort(self, name: str) -> None:
        if not self._sorted[name]:
            order = np.argsort(self._time[name], kind='stable')
            self._time[name] = [self._time[name][i] for i in order]
            self._value[name] = [self._value[name][i] for i in order]
            self._sorted[name] = True

    def samples(self, name: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return channel ``name``'s buffered stamps [s] (increasing) and values."""
        cached = self._arrays.get(name)
        if cached is None:
            self._sort(name)
            cached = self._arrays[name] = (np.array(self._time[name]),
                                           np.array(self._value[name]))
        return cached

    def values(self, stamps_s: ArrayLike, names: Sequence[str], delays_s: Sequence[float]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return channels ``names``' values and slopes (N, K) at ``stamps_s - delay``.

        NaN where a channel is stale or missing (or not buffered here at all).
        """
        stamps = np.atleast_1d(np.asarray(stamps_s, dtype=float))
        values = np.full((stamps.size, len(names)), math.nan)
        slopes = np.full_like(values, math.nan)
        for k, (name, delay) in enumerate(zip(names, delays_s)):
            if name in self._time:
                t, u = self.samples(name)
                values[:, k], slopes[:, k] = regressor_values(t, u, stamps - float(delay),
                                                              self.timeout_s)
        return values, slopes

    def age_s(self, name: str, at_s: float) -> Optional[float]:
        """Return how much [s] the latest sample at or before ``at_s`` is older (None: none)."""
        t, _ = self.samples(name)
        i = int(np.searchsorted(t, at_s, side='right')) - 1
        return None if i < 0 else float(at_s - t[i])
