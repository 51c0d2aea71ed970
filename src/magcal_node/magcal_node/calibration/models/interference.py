"""Stray fields of the vehicle's own currents: the interference terms of a calibration.

A regressor channel ``u_k`` (a battery or motor current [A], a throttle [1], a magnetorquer
current [A], any scalar a vehicle logs) adds a field proportional to it at the sensor, after a
delay ``tau_k`` (the logging and filtering lag between the channel and the readings)::

    raw(t) = A B_ref(t) + b + sum_k c_k u_k(t - tau_k)                      [raw units]

``c_k`` is a 3-vector in the sensor frame, raw units (tesla, or counts) per unit of ``u_k``.
The corrector subtracts it before the linear model: ``calibrated = M (raw - b - sum c_k u_k)``.
Pure numpy.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any, Mapping, Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclasses.dataclass(frozen=True)
class Regressor:
    """One regressor channel as recorded: its samples in time.

    ``name`` is the channel's identifier in parameter names (``c_<name>_x``, ``tau_<name>``),
    ``source`` where it was read (``/battery_state:current``, ``battery_status.current_a``),
    ``unit`` the SI unit of ``value`` (``'A'``, ``'1'`` for a throttle in 0-1).
    ``time`` [s] is increasing.
    """

    name: str
    source: str
    unit: str
    time: NDArray[np.float64]
    value: NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class InterferenceTerm:
    """A fitted interference term: ``raw += coefficient * u(t - delay_s)``.

    ``coefficient`` and ``coefficient_std`` are (3,) in the sensor frame [raw unit / unit];
    ``delay_s`` and ``delay_std_s`` [s] (``delay_std_s`` is NaN when the delay was held, not
    estimated); ``reference_value`` is what the corrector assumes for a stale or missing
    channel (the fit's mean of ``u``) and ``value_std`` the spread of ``u`` over the fit, whose
    share ``|c| value_std`` widens a reading's covariance then.
    """

    name: str
    source: str
    unit: str
    coefficient: NDArray[np.float64]
    coefficient_std: NDArray[np.float64]
    delay_s: float = 0.0
    delay_std_s: float = math.nan
    reference_value: float = 0.0
    value_std: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """Return the calibration file's mapping of this term (plain Python, SI)."""
        return {'name': self.name, 'source': self.source, 'unit': self.unit,
                'coefficient': [float(v) for v in self.coefficient],
                'coefficient_std': [float(v) for v in self.coefficient_std],
                'delay_s': float(self.delay_s), 'delay_std_s': float(self.delay_std_s),
                'reference_value': float(self.reference_value),
                'value_std': float(self.value_std)}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> 'InterferenceTerm':
        """Return the term of a calibration file's mapping (see :meth:`to_dict`)."""
        return cls(name=str(doc['name']), source=str(doc.get('source', '')),
                   unit=str(doc.get('unit', '')),
                   coefficient=np.asarray(doc['coefficient'], dtype=float).reshape(3),
                   coefficient_std=np.asarray(doc.get('coefficient_std', [math.nan] * 3),
                                              dtype=float).reshape(3),
                   delay_s=float(doc.get('delay_s', 0.0)),
                   delay_std_s=float(doc.get('delay_std_s', math.nan)),
                   reference_value=float(doc.get('reference_value', 0.0)),
                   value_std=float(doc.get('value_std', 0.0)))


def channel_name(source: str) -> str:
    """Return an identifier for a regressor read from ``source`` (``/battery_state:current``).

    Lower case, letters, digits and underscores only: ``battery_state_current``.
    """
    name = re.sub(r'[^0-9a-zA-Z]+', '_', source).strip('_').lower()
    return name or 'u'


def regressor_at(time_s: ArrayLike, value: ArrayLike, at_s: ArrayLike,
                 fill: Optional[float] = None) -> NDArray[np.float64]:
    """Return the regressor sampled at ``at_s`` [s] by linear interpolation.

    Outside the recorded span the value is ``fill`` when given, else NaN (the caller decides
    whether that is an error, a dropped sample, or a stale channel).
    """
    t = np.asarray(time_s, dtype=float)
    u = np.asarray(value, dtype=float)
    q = np.asarray(at_s, dtype=float)
    outside = math.nan if fill is None else float(fill)
    return np.interp(q, t, u, left=outside, right=outside)
