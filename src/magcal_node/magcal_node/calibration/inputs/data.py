"""Samples to calibrate from: the :class:`CalibrationData` container.

Everything is held as float64 numpy arrays, one row per sample. Raw readings are in tesla, or
in raw counts when ``units == 'counts'`` (then the fitted matrix carries tesla per count).
Reference fields are always tesla, temperatures degrees Celsius, times seconds. The file
readers (CSV, bag, journal) are in :mod:`magcal_node.ingest.sources`.
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputDataError
from ..units import canonical_unit

#: Optional per-sample columns of :class:`CalibrationData` and their expected dimensionality.
_OPTIONAL_VECTORS = ('reference_vector',)
_OPTIONAL_SCALARS = ('reference_scalar', 'time', 'temperature_sensor',
                     'temperature_electronics', 'raw_std', 'reference_std')


@dataclasses.dataclass
class CalibrationData:
    """Raw magnetometer samples with their optional references, temperatures and times.

    Attributes
    ----------
    raw : (N, 3) array
        Raw readings, tesla (or counts when ``units == 'counts'``).
    reference_vector : (N, 3) array or None
        The true field of each sample [T] (e.g. a coil's commanded field).
    reference_scalar : (N,) array or None
        The true modulus of each sample [T] (e.g. an Overhauser magnetometer).
    time : (N,) array or None
        Sample time [s].
    temperature_sensor, temperature_electronics : (N,) array or None
        Sensor and electronics temperatures [degC] (T_S and T_A of the seed's eq. 7).
    raw_std : (N,) array or None
        Standard deviation of the noise of each raw component of each sample, in the unit of
        ``raw`` (e.g. a step mean's std / sqrt(n)). None: the fit estimates one noise level.
    reference_std : (N,) array or None
        Standard deviation of ``reference_scalar`` [T] (e.g. the scalar magnetometer's
        variance / n, for a step mean of n of its readings). With ``raw_std``, a scalar fit
        weighs each residual by both noises and bounds the parameters (CRLB) with them.
    frame_id : str
        The sensor frame the readings are expressed in.
    reference_frame_id : str
        The frame the reference vectors are expressed in (the coil's ``FieldCommand`` frame),
        '' when unknown or when there are none.
    units : str
        ``'T'`` or ``'counts'``: what ``raw`` holds (the loaders convert other units to tesla).
    source_units : str or None
        The unit the raw readings were read in before conversion (e.g. ``'uT'``), if known.

    Rows with a non-finite value in any given column are dropped (``n_dropped`` counts them);
    more than half of them non-finite is refused with :class:`InputDataError`.
    """

    raw: NDArray[np.float64]
    reference_vector: Optional[NDArray[np.float64]] = None
    reference_scalar: Optional[NDArray[np.float64]] = None
    time: Optional[NDArray[np.float64]] = None
    temperature_sensor: Optional[NDArray[np.float64]] = None
    temperature_electronics: Optional[NDArray[np.float64]] = None
    raw_std: Optional[NDArray[np.float64]] = None
    reference_std: Optional[NDArray[np.float64]] = None
    frame_id: str = ''
    reference_frame_id: str = ''
    units: str = 'T'
    source_units: Optional[str] = None
    n_dropped: int = dataclasses.field(default=0, init=False)

    def __post_init__(self) -> None:
        """Validate shapes and units, convert to float64 and drop non-finite rows."""
        self.raw = _as_float(self.raw, 'raw')
        if self.raw.ndim != 2 or self.raw.shape[1] != 3:
            raise InputDataError(f'raw must have shape (N, 3), got {self.raw.shape}')
        n = self.raw.shape[0]
        if n == 0:
            raise InputDataError('raw holds no samples')
        unit = canonical_unit(self.units)
        if unit not in ('T', 'counts'):
            raise InputDataError(
                f"units must be 'T' or 'counts' (convert other units to tesla first), "
                f'got {self.units!r}')
        self.units = unit
        if self.source_units is not None:
            self.source_units = canonical_unit(self.source_units)
        finite = np.isfinite(self.raw).all(axis=1)
        for name in _OPTIONAL_VECTORS + _OPTIONAL_SCALARS:
            value = getattr(self, name)
            if value is None:
                continue
            value = _as_float(value, name)
            expected = (n, 3) if name in _OPTIONAL_VECTORS else (n,)
            if value.shape != expected:
                raise InputDataError(
                    f'{name} must have shape {expected} like raw, got {value.shape}')
            setattr(self, name, value)
            finite &= np.isfinite(value) if value.ndim == 1 else np.isfinite(value).all(axis=1)
        for name in ('frame_id', 'reference_frame_id'):
            if not isinstance(getattr(self, name), str):
                raise InputDataError(f'{name} must be a string, '
                                     f'got {type(getattr(self, name)).__name__}')
        n_bad = n - int(np.count_nonzero(finite))
        if n_bad:
            if 2 * n_bad > n:
                raise InputDataError(
                    f'{n_bad} of {n} samples have non-finite values (more than half): '
                    'refusing to calibrate from them')
            for name in ('raw',) + _OPTIONAL_VECTORS + _OPTIONAL_SCALARS:
                value = getattr(self, name)
                if value is not None:
                    setattr(self, name, value[finite])
        self.n_dropped = n_bad
        if self.raw_std is not None and not np.all(self.raw_std > 0.0):
            raise InputDataError('raw_std must be positive for every sample')
        if self.reference_std is not None:
            if self.reference_scalar is None:
                raise InputDataError('reference_std is the std of reference_scalar, which is '
                                     'not given')
            if not np.all(self.reference_std >= 0.0):
                raise InputDataError('reference_std must not be negative')
        if self.reference_scalar is not None and not np.all(self.reference_scalar > 0.0):
            raise InputDataError('reference_scalar must be positive for every sample')

    @property
    def n_samples(self) -> int:
        """Number of (finite) samples kept."""
        return int(self.raw.shape[0])

    @property
    def is_counts(self) -> bool:
        """True when ``raw`` holds raw counts rather than tesla."""
        return self.units == 'counts'

    def digest(self) -> str:
        """Return the sha256 (hex) of the kept arrays, names and units."""
        sha = hashlib.sha256()
        sha.update(self.units.encode())
        for name in ('raw',) + _OPTIONAL_VECTORS + _OPTIONAL_SCALARS:
            value = getattr(self, name)
            if value is not None:
                sha.update(name.encode())
                sha.update(memoryview(np.ascontiguousarray(value)).cast('B'))
        return sha.hexdigest()

    def subset(self, keep: ArrayLike) -> 'CalibrationData':
        """Return the samples selected by ``keep`` (a boolean mask or indices), every column kept.

        Per-sample columns are indexed; everything else (frame, units, the count of non-finite
        rows dropped on construction) is carried over unchanged.
        """
        index = np.asarray(keep)
        if index.dtype == bool and index.shape != (self.n_samples,):
            raise InputDataError(f'subset: a mask of {index.shape} for {self.n_samples} samples')
        out = dataclasses.replace(self, **{
            name: None if getattr(self, name) is None else getattr(self, name)[index]
            for name in ('raw',) + _OPTIONAL_VECTORS + _OPTIONAL_SCALARS})
        out.n_dropped = self.n_dropped
        return out

    def span(self, name: str) -> Optional[tuple[float, float]]:
        """Return (min, max) of the scalar column ``name``, or None when it is absent."""
        value = getattr(self, name)
        if value is None:
            return None
        return float(np.min(value)), float(np.max(value))


def _as_float(value: ArrayLike, name: str) -> NDArray[np.float64]:
    if np.iscomplexobj(value):             # (numpy would drop the imaginary parts, warning)
        raise InputDataError(f'{name} must be real numbers, got complex ones')
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputDataError(f'{name} must be numeric: {err}') from None
