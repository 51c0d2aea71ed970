"""The input of a fit in operation: :class:`OperationData`, and the attitude at a stamp.

See :mod:`.operation.fit` for the model. Quaternions are x, y, z, w (scalar last), body to
world; stamps in seconds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from typing import Optional, Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from ..errors import InputDataError
from ..models.interference import Regressor

#: Largest interval [s] between two attitudes that a reading may be interpolated across.
MAX_GAP_S = 0.5
#: A quaternion whose norm is further than this from 1 is refused.
UNIT_TOLERANCE = 1e-3
#: Fewest readings a fit in operation accepts.
MIN_READINGS = 20


@dataclasses.dataclass
class OperationData:
    """Readings with their attitude, field model and regressor channels (see module doc).

    raw (N, 3) sensor frame [T] (or counts with ``units='counts'``); time (N,) [s];
    attitude (N, 4) x y z w, body to world, at each reading's stamp; field_world (N, 3)
    [T] ENU; regressors: raw channel series (interpolated at ``t - tau`` by the fit);
    temperature_sensor / temperature_electronics (N,) [degC]; attitude_std_rad [rad] per
    axis, the white part of its error (independent from reading to reading);
    field_model_std_T [T] per component, the prior of a constant world-frame error of the
    field model; noise_std raw units (None: estimated).
    """

    raw: NDArray[np.float64]
    time: NDArray[np.float64]
    attitude: NDArray[np.float64]
    field_world: NDArray[np.float64]
    regressors: Sequence[Regressor] = ()
    temperature_sensor: Optional[NDArray[np.float64]] = None
    temperature_electronics: Optional[NDArray[np.float64]] = None
    attitude_std_rad: float = 0.0
    field_model_std_T: float = 0.0
    noise_std: Optional[float] = None
    frame_id: str = ''
    reference_frame_id: str = 'base_link'
    units: str = 'T'
    #: The attitude's slow bias, a Gauss-Markov process estimated with the rest
    #: (:mod:`.nuisance`): its 1-sigma per axis [rad] (one value, or three: the
    #: axes of ``attitude_bias_frame``; 0: none), its time constant [s] (inf: constant) and
    #: its frame, 'world' (an AHRS's tilt and heading) or 'body'. A constant body-frame bias
    #: cannot be told from the mounting: it widens the matrix's covariance (not its bound).
    attitude_bias_std_rad: Union[float, Sequence[float]] = 0.0
    attitude_bias_time_s: float = math.inf
    attitude_bias_frame: str = 'world'

    @property
    def n_samples(self) -> int:
        """Return the number of readings."""
        return int(np.shape(self.raw)[0])

    def digest(self) -> str:
        """Return the sha256 (hex) of the arrays, names and units."""
        sha = hashlib.sha256()
        sha.update(self.units.encode())
        for name in ('raw', 'time', 'attitude', 'field_world', 'temperature_sensor',
                     'temperature_electronics'):
            value = getattr(self, name)
            if value is not None:
                sha.update(name.encode())
                sha.update(memoryview(np.ascontiguousarray(value, dtype=float)).cast('B'))
        for reg in self.regressors:
            sha.update(reg.name.encode())
            sha.update(memoryview(np.ascontiguousarray(reg.time, dtype=float)).cast('B'))
            sha.update(memoryview(np.ascontiguousarray(reg.value, dtype=float)).cast('B'))
        return sha.hexdigest()


def check_quaternions(quaternions: ArrayLike, what: str = 'attitude') -> NDArray[np.float64]:
    """Return ``quaternions`` as an (M, 4) array, or raise naming the first bad one.

    A norm within :data:`UNIT_TOLERANCE` of 1 is accepted as it is (scipy's rotations
    normalize); a larger deviation or a non-finite component is refused.
    """
    q = np.asarray(quaternions, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise InputDataError(f'{what} quaternions must have shape (M, 4) (x, y, z, w), '
                             f'got {q.shape}')
    finite = np.all(np.isfinite(q), axis=1)
    if not np.all(finite):
        first = int(np.flatnonzero(~finite)[0])
        raise InputDataError(f'{what} quaternion {first} is not finite ({q[first].tolist()})')
    norm = np.sqrt(np.einsum('ij,ij->i', q, q))
    bad = np.abs(norm - 1.0) > UNIT_TOLERANCE
    if np.any(bad):
        first = int(np.flatnonzero(bad)[0])
        raise InputDataError(f'{what} quaternion {first} is not a unit quaternion (norm '
                             f'{norm[first]:.6g}; {int(np.count_nonzero(bad))} of {q.shape[0]})')
    return q


def slerp_attitude(time_s: ArrayLike, quaternions_xyzw: ArrayLike, at_s: ArrayLike,
                   max_gap_s: float = MAX_GAP_S) -> NDArray[np.float64]:
    """Return the attitude (M, 4) x y z w slerped at the stamps ``at_s`` [s].

    ``time_s`` (K,) increasing [s] and ``quaternions_xyzw`` (K, 4) are the attitude samples.
    Raises :class:`InputDataError` naming the gap when the attitude does not cover a stamp
    (before its first or after its last sample, or between two samples more than
    ``max_gap_s`` apart), and for a non-unit or non-finite quaternion.
    """
    t = np.asarray(time_s, dtype=float)
    at = np.asarray(at_s, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise InputDataError('attitude stamps must be a non-empty 1-D array')
    q = check_quaternions(quaternions_xyzw)
    if q.shape[0] != t.size:
        raise InputDataError(f'{t.size} attitude stamps for {q.shape[0]} quaternions')
    if not np.all(np.isfinite(t)):
        raise InputDataError('attitude stamps are not all finite')
    if at.ndim != 1 or not np.all(np.isfinite(at)):
        raise InputDataError('reading stamps must be a finite 1-D array')
    if t.size > 1 and np.any(np.diff(t) <= 0.0):
        first = int(np.flatnonzero(np.diff(t) <= 0.0)[0])
        raise InputDataError(f'attitude stamps are not increasing (at {t[first]:.6f} s, '
                             f'sample {first})')
    if at.size == 0:
        return np.empty((0, 4))
    lo, hi = float(np.min(at)), float(np.max(at))
    if lo < t[0] or hi > t[-1]:
        raise InputDataError(
            f'the attitude ({t[0]:.3f} s to {t[-1]:.3f} s) does not cover the readings '
            f'({lo:.3f} s to {hi:.3f} s): a gap of {max(t[0] - lo, 0.0):.3f} s before and '
            f'{max(hi - t[-1], 0.0):.3f} s after')
    if t.size == 1:
        return np.repeat(Rotation.from_quat(q).as_quat(), at.size, axis=0)
    index = np.clip(np.searchsorted(t, at, side='right') - 1, 0, t.size - 2)
    gaps = t[index + 1] - t[index]
    inside = (at > t[index]) & (at < t[index + 1])
    wide = inside & (gaps > max_gap_s)
    if np.any(wide):
        k = int(np.argmax(np.where(wide, gaps, -1.0)))
        raise InputDataError(
            f'the attitude has a gap of {gaps[k]:.3f} s (from {t[index[k]]:.3f} s to '
            f'{t[index[k] + 1]:.3f} s, longer than {max_gap_s:g} s) with '
            f'{int(np.count_nonzero(wide))} readings in it')
    return Slerp(t, Rotation.from_quat(q))(at).as_quat()


def body_reference(attitude: NDArray[np.float64],
                   field_world: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``R(q)^T B_world`` (N, 3): the field model in the body frame [T]."""
    return Rotation.from_quat(attitude).inv().apply(field_world)


def finite_number(value, name: str, positive: bool = False) -> float:
    """Return ``value`` as a finite float (> 0 with ``positive``, else >= 0) or raise."""
    try:
        out = float(value)
    except (TypeError, ValueError) as err:
        raise InputDataError(f'{name} must be a number, got {value!r}') from err
    if not math.isfinite(out) or out < 0.0 or (positive and out == 0.0):
        raise InputDataError(f'{name} must be {"positive" if positive else "non-negative"} '
                             f'and finite, got {value!r}')
    return out
