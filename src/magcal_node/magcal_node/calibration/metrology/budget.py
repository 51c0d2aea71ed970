"""The uncertainty budget of a calibration (GUM, JCGM 100): Type A, Type B, expanded.

A calibration is relative to its reference. A vector fit against a coil sees the field the coil
was *commanded* to make; the coil really makes ``B_true = (I + E) B_cmd + r`` with ``E`` its
coil-constant and non-orthogonality errors and ``r`` its residual field. The sensor
``raw = A B_true + b`` is then fitted as ``A_fit = A (I + E)`` and ``b_fit = b + A r``, so to
first order

- a coil-constant or axis-angle error moves ``M = A^-1`` one for one: ``dM = -E M``;
- a residual field moves the offset through ``M^-1``: ``db = M^-1 r``;
- a residual that drifts at ``d`` [T/s] over a session of ``T`` s moves the offset by its mean
  change, ``M^-1 d T / 2``.

A modulus fit against a scalar reference that reads ``F + a`` scales every gain: ``dM = M a / F``
(``linear12``), ``dS = -S a / F`` for the Ørsted sensitivities and their temperature and time
coefficients; the offsets and angles do not move. The modulus difference between the scalar
and the vector sensor positions (the gradient) acts the same way, and so does the error of a
field modulus given as the reference (a value or IGRF, the free mode: ``kind: modulus``).

Each Type B quantity ``q`` of standard uncertainty ``u(q)`` adds ``u(q)^2 J J^T`` (``J =
dp/dq``, closed form) to the parameters' covariance. The fit's own covariance (Type A) is split
in two: the statistical part at the noise floor, and the residual's excess over that floor
(model inadequacy: non-linearity, a drifting field, steps that did not settle), which is its own
line. The combined covariance is their sum; the expanded uncertainty is ``k`` times the combined
standard uncertainty, ``k = 2`` (about 95 % for a normal distribution).

The statistical noise of the reference (the coil's field noise, the scalar magnetometer's) is in
the fit's residual already and is not added again.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import numpy as np
from numpy.typing import NDArray

from ..errors import CertificateError
from ..inputs.data import CalibrationData
from ..models.catalog import is_orsted
from ..models.geometry import nonorthogonality_matrix
from ..models.linear12 import linear_from_parameters
from ..models.orsted import nonorthogonality_derivative
from ..result import CalibrationResult, reference_kind
from .certificate import Certificate, CoilCertificate, ModulusCertificate, ScalarCertificate

#: GUM coverage factor of the expanded uncertainty (about 95 % for a normal distribution).
COVERAGE_FACTOR = 2.0

STAT = 'stat'
INADEQUACY = 'model inadequacy'
COIL_CONSTANT = 'coil constant'
COIL_ANGLES = 'coil non-orthogonality'
COIL_RESIDUAL = 'coil residual field'
COIL_DRIFT = 'coil residual drift'
REFERENCE_ACCURACY = 'reference accuracy'
REFERENCE_GRADIENT = 'reference gradient'
FIELD_MODULUS = 'field modulus'


@dataclasses.dataclass
class Budget:
    """The uncertainty budget of the parameters of a fit (SI, the fit's parameter units).

    ``contributions`` maps each line of the budget to its covariance of the parameters, in
    the order they are printed; ``combined_covariance`` is their sum.
    """

    parameter_names: list[str]
    contributions: dict[str, NDArray[np.float64]]
    coverage_factor: float = COVERAGE_FACTOR
    notes: list[str] = dataclasses.field(default_factory=list)

    @property
    def combined_covariance(self) -> NDArray[np.float64]:
        """Return the combined covariance of the parameters (every line summed)."""
        return sum(self.contributions.values())  # type: ignore[return-value]

    @property
    def combined_std(self) -> NDArray[np.float64]:
        """Return the combined standard uncertainty of each parameter."""
        return _std(self.combined_covariance)

    @property
    def expanded_uncertainty(self) -> NDArray[np.float64]:
        """Return ``k`` times the combined standard uncertainty of each parameter."""
        return self.coverage_factor * self.combined_std

    def to_json_dict(self) -> dict[str, Any]:
        """Return the JSON keys ``budget``, ``combined_std``, ``expanded_uncertainty``..."""
        names = self.parameter_names
        per_line = {line: _std(cov) for line, cov in self.contributions.items()}
        combined, expanded = self.combined_std, self.expanded_uncertainty
        return {
            'budget': {n: {line: float(std[i]) for line, std in per_line.items()}
                       for i, n in enumerate(names)},
            'combined_std': {n: float(combined[i]) for i, n in enumerate(names)},
            'expanded_uncertainty': {n: float(expanded[i]) for i, n in enumerate(names)},
            'coverage_factor': float(self.coverage_factor),
            'budget_notes': list(self.notes),
        }


def _std(cov: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def coil_sensitivities(matrix: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """Return dp/dq of a vector linear12 fit (p: ``M`` row-major, then ``b``) per coil term.

    Keys: :data:`COIL_CONSTANT`, :data:`COIL_ANGLES`, :data:`COIL_RESIDUAL`; each value is a
    (12, 3) array whose column j is the change of the fitted parameters per unit of the
    coil's quantity j (coil-constant fraction, axis angle u_j [rad], residual field [T]).
    """
    matrix = np.asarray(matrix, dtype=float)
    inverse = np.linalg.inv(matrix)
    out = {key: np.zeros((12, 3)) for key in (COIL_CONSTANT, COIL_ANGLES, COIL_RESIDUAL)}
    # The coil makes P_c(u)^T diag(1 + e) per commanded tesla; its derivatives at the nominal.
    angle_terms = [d.T for d in nonorthogonality_derivative(np.zeros(3))]
    for j in range(3):
        constant = np.zeros((3, 3))
        constant[j, j] = 1.0
        out[COIL_CONSTANT][:9, j] = -(constant @ matrix).ravel()
        out[COIL_ANGLES][:9, j] = -(angle_terms[j] @ matrix).ravel()
        out[COIL_RESIDUAL][9:, j] = inverse[:, j]
    return out


def drift_sensitivity(matrix: NDArray[np.float64], reference: NDArray[np.float64],
                      time: NDArray[np.float64],
                      weights: Optional[NDArray[np.float64]] = None) -> NDArray[np.float64]:
    """Return dp/dd (12, 3) of a vector linear12 fit for a residual drifting at ``d`` [T/s].

    The residual ``d (t - t0)`` from the first sample's time ``t0`` reaches the sensor as
    ``M^-1 d (t - t0)``; the fit regresses it on ``[reference, 1]`` like the readings, so it
    moves the offset by its mean and ``M`` by whatever of it the field sequence's order
    correlates with a direction (``dM = -M dF M`` for the forward matrix ``F = M^-1``).
    ``weights`` are the samples' least-squares weights (default equal).
    """
    matrix = np.asarray(matrix, dtype=float)
    forward = np.linalg.inv(matrix)
    t = np.asarray(time, dtype=float)
    design = np.concatenate([np.asarray(reference, dtype=float), np.ones((t.size, 1))], axis=1)
    root = np.ones(t.size) if weights is None else np.sqrt(np.asarray(weights, dtype=float))
    out = np.zeros((12, 3))
    for j in range(3):
        seen = np.outer(t - t.min(), forward[:, j])
        coef = np.linalg.lstsq(design * root[:, None], seen * root[:, None], rcond=None)[0]
        out[:9, j] = (-matrix @ coef[:3].T @ matrix).ravel()
        out[9:, j] = coef[3]
    return out


def scalar_sensitivity(result: CalibrationResult) -> NDArray[np.float64]:
    """Return dp/da [1/T] of a modulus fit for a reference modulus read ``a`` too high."""
    field = result.field
    if field is None or not math.isfinite(field) or field <= 0.0:
        raise CertificateError("a scalar or modulus certificate needs the fit's field "
                               'modulus, and this calibration has none')
    p = np.asarray(result.parameters, dtype=float)
    names = result.parameter_names
    if is_orsted(result.model):
        scaled = [i for i, n in enumerate(names) if n.split('_')[0] in ('S0', 'SA', 'SS', 'St')]
        sign = -1.0
    else:
        scaled = [i for i, n in enumerate(names) if n.startswith('M_')]
        sign = 1.0
    jac = np.zeros(p.size)
    jac[scaled] = sign * p[scaled] / field
    return jac


def build_budget(result: CalibrationResult, certificate: Certificate,
                 duration_s: Optional[float] = None,
                 coverage_factor: float = COVERAGE_FACTOR,
                 data: Optional[CalibrationData] = None) -> Budget:
    """Return the budget of a successful fit with a covariance and its reference certificate.

    The residual drift line comes from ``data`` (the fitted samples, with their times and
    reference vectors: :func:`drift_sensitivity`, offsets and ``M``) when given; else from
    ``duration_s`` [s], the session's length (default: the fit's ``time_span``), as the
    offsets' mean change only, with a note; without either it is left out, with a note. Raises
    :class:`CertificateError` when the certificate does not belong to the kind of fit (a coil
    for a vector fit, a scalar reference for a modulus fit).
    """
    if not result.success or result.covariance is None:
        raise CertificateError('a budget needs a successful fit with a covariance')
    kind = reference_kind(result)
    # A modulus fit is relative to a scalar magnetometer's readings or to a modulus given.
    if kind != certificate.kind and not (kind == 'scalar' and certificate.kind == 'modulus'):
        fit_kind = 'vector' if kind == 'coil' else 'modulus'
        wanted = 'scalar or modulus' if kind == 'scalar' else kind
        raise CertificateError(f'a {certificate.kind} certificate does not apply to a '
                               f'{fit_kind} fit (method {result.method}): give a '
                               f'{wanted} certificate')
    cov = np.asarray(result.covariance, dtype=float)
    lines = dict(_type_a(result, cov))
    notes: list[str] = []
    if isinstance(certificate, CoilCertificate):
        if result.model != 'linear12':
            raise CertificateError(f'a coil budget is for the linear12 model, not {result.model}')
        matrix, _ = linear_from_parameters(np.asarray(result.parameters), result.parameter_names)
        sens = coil_sensitivities(matrix)
        stds = {COIL_CONSTANT: certificate.coil_constant_std,
                COIL_ANGLES: certificate.nonorthogonality_std_rad,
                COIL_RESIDUAL: certificate.residual_field_std_T}
        if duration_s is None and result.time_span is not None:
            duration_s = float(result.time_span[1] - result.time_span[0])
        drift = certificate.residual_drift_std_T_per_s
        if data is not None and data.time is not None and data.reference_vector is not None:
            # all the samples given: the few a robust fit leaves out barely change it
            weights = None if data.raw_std is None else 1.0 / data.raw_std ** 2
            stds[COIL_DRIFT] = drift
            sens[COIL_DRIFT] = drift_sensitivity(matrix, data.reference_vector, data.time,
                                                 weights)
        elif duration_s is not None and math.isfinite(duration_s):
            if np.any(drift > 0.0):
                notes.append('the coil residual drift moves only the offsets here (the '
                             "samples' times are not at hand): the field sequence's order "
                             'may carry it into M as well')
            stds[COIL_DRIFT] = certificate.residual_drift_std_T_per_s * abs(duration_s) / 2.0
            sens[COIL_DRIFT] = sens[COIL_RESIDUAL]
        elif np.any(certificate.residual_drift_std_T_per_s > 0.0):
            notes.append('the coil residual drift is left out: the session length is unknown')
        for line, std in stds.items():
            jac = sens[line] * std[None, :]
            lines[line] = jac @ jac.T
    elif isinstance(certificate, ScalarCertificate):
        jac = scalar_sensitivity(result)
        for line, std in ((REFERENCE_ACCURACY, certificate.accuracy_std_T),
                          (REFERENCE_GRADIENT, certificate.gradient_std_T)):
            lines[line] = np.outer(jac, jac) * std ** 2
    elif isinstance(certificate, ModulusCertificate):
        jac = scalar_sensitivity(result)
        lines[FIELD_MODULUS] = np.outer(jac, jac) * certificate.modulus_std_T ** 2
    return Budget(list(result.parameter_names), lines, coverage_factor, notes)


def _type_a(result: CalibrationResult, cov: NDArray[np.float64]):
    """Yield the fit covariance split into the noise floor's part and the excess's part."""
    floor, rms = result.noise_floor, result.residual_rms
    share = 1.0
    if math.isfinite(floor) and math.isfinite(rms) and 0.0 < floor < rms:
        share = (floor / rms) ** 2
    yield STAT, cov * share
    yield INADEQUACY, cov * (1.0 - share)


def coil_matrix(constants: NDArray[np.float64], angles: NDArray[np.float64]
                ) -> NDArray[np.float64]:
    """Return the field [T] a coil makes per commanded tesla: ``P_c(u)^T diag(1 + e)``."""
    return nonorthogonality_matrix(angles).T @ np.diag(1.0 + np.asarray(constants))
