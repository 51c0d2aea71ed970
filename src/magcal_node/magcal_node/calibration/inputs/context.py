"""The resolved request one estimator works on: :class:`FitContext`."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Optional

import numpy as np
from numpy.typing import NDArray

from ..numerics.robust import median
from ..warning_codes import FitWarning
from .data import CalibrationData


@dataclasses.dataclass
class FitContext:
    """A validated fit request: data, model and method resolved, references in tesla.

    ``field`` is the per-sample modulus [T] a modulus fit matches (None for a vector fit),
    ``field_value`` its median [T] (or the median reference-vector modulus); ``noise_std``
    the given raw noise std (raw units) or None; ``prior`` maps a parameter name to its
    (value, std) in the parameter's units; the three ``tref_*`` are eq. 7's reference
    temperatures [degC] and time [s]; ``warnings`` the input's warnings so far.
    """

    data: CalibrationData
    model: str
    method: str
    robust: bool
    field: Optional[NDArray[np.float64]]
    field_value: float
    noise_std: Optional[float]
    prior: dict[str, tuple[float, float]]
    rcond: float
    max_iterations: int
    tolerance: float
    tref_sensor: float
    tref_electronics: float
    tref_time: Optional[float]
    intervals: Any
    warnings: list[FitWarning]
    #: Per-sample std [T] of the scalar reference, when it adds to ``raw_std``'s noise.
    reference_std_T: Optional[NDArray[np.float64]] = None
    #: True when the modulus is the constant ``field`` argument, not per-sample references.
    field_given: bool = False
    #: Returns ``data.digest()``, possibly computed beside the fit (see ``fitting.fit``).
    digest: Optional[Callable[[CalibrationData], str]] = None
    #: Figures of ``data.raw`` computed once per fit (:meth:`raw_rows`, :meth:`raw_median`),
    #: each kept with the array it belongs to (a context replaced with other data, e.g. a
    #: screened subset, computes its own).
    cache: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    def _cached(self, key: str, compute: Callable[[], Any]) -> Any:
        raw = self.data.raw
        entry = self.cache.get(key)
        if entry is None or entry[0] is not raw:
            entry = (raw, compute())
            self.cache[key] = entry
        return entry[1]

    def raw_rows(self) -> NDArray[np.float64]:
        """Return ``data.raw`` as contiguous (3, N) rows (made once per fit; do not write)."""
        return self._cached('rows', lambda: np.ascontiguousarray(self.data.raw.T))

    def raw_median(self) -> float:
        """Return the median modulus of the raw readings (raw units; computed once per fit)."""
        def compute() -> float:
            raw = self.data.raw
            modulus = np.einsum('ij,ij->i', raw, raw)
            return median(np.sqrt(modulus, out=modulus), overwrite=True)
        return self._cached('median', compute)

    @property
    def rel(self) -> NDArray[np.float64]:
        """Per-sample raw noise std up to the common level (``raw_std``, or ones)."""
        d = self.data
        if d.raw_std is None:
            return np.ones(d.n_samples)
        return d.raw_std

    def modulus_gain(self, gain: NDArray[np.float64],
                     rows: slice = slice(None)) -> NDArray[np.float64]:
        """Return ``gain`` with the scalar reference's noise folded in (``rows`` of the data).

        A modulus residual ``|B| - F`` takes the raw noise through the sensor's gain ``g``
        [T per raw unit] and the reference's with gain 1, so its std is
        ``sqrt((g raw_std)^2 + ref_std^2) = rel * sqrt(g^2 + (ref_std / raw_std)^2)``: the
        estimators' ``rel * gain`` is then the residual's std, whatever the sensor's gains.
        """
        if self.reference_std_T is None:
            return gain
        ratio = self.reference_std_T[rows] / self.data.raw_std[rows]
        return np.sqrt(gain ** 2 + ratio ** 2)

    def with_reference_noise(self, fun: Callable) -> Callable:
        """Wrap a modulus residual ``fun(m, jac) -> (r, J, g)`` to return :meth:`modulus_gain`."""
        if self.reference_std_T is None:
            return fun

        def wrapped(m, jac):
            r, j, g = fun(m, jac)
            return r, j, self.modulus_gain(g)
        return wrapped

    @property
    def rounding_floor(self) -> float:
        """The lowest noise level the fit believes, in the units of ``raw / rel``.

        1e-12 of the raw readings' size: double precision resolves them to about 1e-16, so
        the residuals of exact data are rounding, while no magnetometer comes near 1e-12 (a
        fluxgate's 10 pT in 50 uT is 2e-7).
        """
        d = self.data
        size = self.raw_median()
        if d.raw_std is None:
            return 1e-12 * size                  # rel is all ones: its median is exactly 1
        return 1e-12 * float(size / np.median(self.rel))

    def lazy_rounding_floor(self):
        """Return :attr:`rounding_floor` as a :class:`.solver.NoiseFloor` (computed if needed).

        Its bound from above is 1e-12 of the largest raw modulus the axes' extremes allow
        (over the smallest ``raw_std``), so the median modulus is taken only when a noise
        level falls below that bound (noise-free data).
        """
        from ..numerics.solver import NoiseFloor

        extremes = self.cache.get('extremes')
        known = self.cache.get('median')
        if (extremes is None or extremes[0] is not self.data.raw
                or (known is not None and known[0] is self.data.raw)):
            return NoiseFloor.known(self.rounding_floor)    # (cheap once the median is)
        top, bottom = extremes[1]
        largest = math.sqrt(sum(max(t * t, b * b) for t, b in zip(top.tolist(),
                                                                  bottom.tolist())))
        if self.data.raw_std is not None:
            largest /= float(np.min(self.rel))
        upper = 1e-12 * largest * (1.0 + 1e-9)
        if not (math.isfinite(upper) and upper > 0.0):
            return NoiseFloor.known(self.rounding_floor)
        return NoiseFloor(lambda: self.rounding_floor, upper)

    @property
    def absolute_noise(self) -> Optional[float]:
        """The common noise level when it is known (raw_std counts as known with level 1)."""
        if self.noise_std is not None:
            return self.noise_std
        return 1.0 if self.data.raw_std is not None else None

    def prior_arrays(self, names) -> tuple[Optional[NDArray[np.float64]],
                                           Optional[NDArray[np.float64]]]:
        """Return the prior means and weights ``1 / std^2`` of ``names`` (None, None: none).

        A parameter without a prior has mean and weight 0 (parameter units, and their
        inverse square).
        """
        if not self.prior:
            return None, None
        mean = np.zeros(len(names))
        weight = np.zeros(len(names))
        for i, name in enumerate(names):
            if name in self.prior:
                mean[i], std = self.prior[name]
                weight[i] = 1.0 / std ** 2
        return mean, weight

    def prior_information(self, names) -> NDArray[np.float64]:
        """Return a unit of normalized information on every parameter that has a prior."""
        return np.diag([1.0 if name in self.prior else 0.0 for name in names])
