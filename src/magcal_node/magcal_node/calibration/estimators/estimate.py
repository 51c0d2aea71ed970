"""What one estimator returns: :class:`Estimate`, before :func:`~.fitting.fit` assembles it."""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np
from numpy.typing import NDArray

from ..inputs.context import FitContext
from ..warning_codes import FitWarning

#: Status of a fit refused because the data do not determine the parameters.
STATUS_UNDETERMINED = -3
#: Times the inliers of a robust fit's plain refit are re-judged at most.
REJUDGE_MAX = 3


@dataclasses.dataclass
class Estimate:
    """One estimator's outcome, in the raw units of the data.

    ``params`` are the values of ``names`` (the parameters' units), ``cov`` their covariance
    (None when it is not known) and ``crlb`` their Cramér-Rao bound; ``matrix`` and
    ``offset`` the linear map ``calibrated = matrix @ (raw - offset)`` [T]. ``accepted``
    marks the samples the fit kept, ``calibrated`` is every sample's calibrated field [T]
    (None for a failed fit), ``directions`` the field directions whose coverage is judged
    (None: the calibrated ones). ``vector`` is True for a fit against reference vectors;
    ``sigma_raw`` the raw noise std (raw units) behind ``crlb``, ``gain`` the per-sample
    gain of a modulus residual (None for a vector fit). ``warnings`` are the estimator's own.
    """

    success: bool
    status: int
    message: str
    model: str
    names: list[str]
    params: NDArray[np.float64]
    cov: Optional[NDArray[np.float64]]
    crlb: NDArray[np.float64]
    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    accepted: NDArray[np.bool_]
    calibrated: Optional[NDArray[np.float64]]
    directions: Optional[NDArray[np.float64]]
    vector: bool
    sigma_raw: float
    gain: Optional[NDArray[np.float64]]
    iterations: int
    converged: bool
    condition: float
    unobservable: list[str]
    evaluations: int = 0
    warnings: list[FitWarning] = dataclasses.field(default_factory=list)
    #: The coverage (0..1) of ``directions`` (the calibrated ones when None), if the
    #: estimator already has it from the same directions; None: the result computes it.
    coverage: Optional[float] = None

    @property
    def std(self) -> NDArray[np.float64]:
        """Return the standard deviation of each parameter (NaN without a covariance)."""
        return std_of(self.cov, len(self.names))


def failed(ctx: FitContext, names: Sequence[str], status: int, message: str,
           unobservable: list[str], *, iterations: int = 0, condition: float = math.inf,
           evaluations: int = 0, warnings: Sequence[FitWarning] = ()) -> Estimate:
    """Return the estimate of a fit that determined nothing: every number NaN."""
    p = len(names)
    nan = np.full(p, math.nan)
    return Estimate(success=False, status=status, message=message, model=ctx.model,
                    names=list(names), params=nan, cov=None, crlb=nan,
                    matrix=np.full((3, 3), math.nan), offset=np.full(3, math.nan),
                    accepted=np.ones(ctx.data.n_samples, dtype=bool), calibrated=None,
                    directions=ctx.data.reference_vector, vector=False, sigma_raw=math.nan,
                    gain=None, iterations=iterations, converged=False, condition=condition,
                    unobservable=unobservable, evaluations=evaluations,
                    warnings=list(warnings))


def std_of(cov: Optional[NDArray[np.float64]], p: int) -> NDArray[np.float64]:
    """Return the square roots of ``cov``'s diagonal (``p`` NaNs when ``cov`` is None)."""
    if cov is None:
        return np.full(p, math.nan)
    return np.sqrt(np.clip(cov.diagonal(), 0.0, None))
