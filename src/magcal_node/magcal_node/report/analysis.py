"""The numbers of a calibration report: residuals, correlations and the coefficient table.

Pure numpy (no matplotlib, no ROS). Residuals are those the fit minimises: for a vector fit
(reference vectors) the components of ``calibrated - reference`` [T], otherwise the modulus
error ``|calibrated| - F`` [T]. Coefficients are given in SI and in human units (nT, ppm,
arcsec).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from ..calibration import CalibrationData, CalibrationResult
from ..calibration.errors import InputDataError, MagcalError
from ..calibration.models.catalog import describe_parameter
from ..calibration.models.linear12 import linear_from_parameters
from ..calibration.presentation.precision import angle_unit

UT = 1e6   # uT per T
NT = 1e9   # nT per T
ARCSEC = math.degrees(1.0) * 3600.0

#: Temperature columns: attribute, file stem, label, CSV column.
TEMPERATURES = (
    ('temperature_sensor', 'residual_temperature_sensor', 'sensor temperature', 'temp_sensor'),
    ('temperature_electronics', 'residual_temperature_electronics', 'electronics temperature',
     'temp_electronics'),
)


class ReportError(MagcalError):
    """An output folder or inputs the report cannot be written from (one-line message)."""


# --------------------------------------------------------------------------------------------
# residuals


@dataclasses.dataclass
class Residuals:
    """The calibrated samples and their residuals, as the report plots them.

    Attributes
    ----------
    kind : 'vector' or 'scalar'
        ``vector``: ``values`` (N, 3) = calibrated - reference [T]; ``scalar``: ``values`` (N,)
        = |calibrated| - F [T].
    values : array [T]
    calibrated : (N, 3) array [T]
    field : (N,) array [T]
        The reference modulus F of each sample.
    directions : (N, 3) array
        The directions the fit's coverage counts: the reference vectors for a vector fit, else
        the calibrated field.
    """

    kind: str
    values: NDArray[np.float64]
    calibrated: NDArray[np.float64]
    field: NDArray[np.float64]
    directions: NDArray[np.float64]

    @property
    def usable(self) -> bool:
        """True when the calibration gave a finite field for every sample."""
        return bool(np.all(np.isfinite(self.calibrated)))

    @property
    def flat(self) -> NDArray[np.float64]:
        """Every residual value as one 1-D array [T] (3N components for a vector fit)."""
        return np.ravel(self.values)


def compute_residuals(data: CalibrationData, result: CalibrationResult,
                      field: Optional[float] = None) -> Residuals:
    """Apply ``result`` to ``data`` and return the residuals the report shows.

    A vector residual needs reference vectors and a vector fit (a scalar fit does not know the
    sensor's rotation, so comparing its output with reference vectors would show that
    rotation). The reference modulus F is, first to last: ``field`` [T], the data's
    ``reference_scalar``, the modulus of its ``reference_vector``, the field the fit used.
    A failed fit (NaN parameters) gives NaN calibrated values (``usable`` False) and the
    directions of the reference vectors, or else of the raw readings.
    """
    if data.units != result.units:
        raise InputDataError(
            f'the calibration is for raw readings in {result.units} but the data were read '
            f'in {data.units} (use --units {"counts" if result.units == "counts" else "T"} '
            'or a unit such as uT)')
    calibrated = result.calibrate(data.raw, time=data.time,
                                  temperature_sensor=data.temperature_sensor,
                                  temperature_electronics=data.temperature_electronics)
    if field is not None:
        modulus = np.full(data.n_samples, float(field))
    elif data.reference_scalar is not None:
        modulus = data.reference_scalar
    elif data.reference_vector is not None:
        modulus = np.linalg.norm(data.reference_vector, axis=1)
    elif result.field:
        modulus = np.full(data.n_samples, float(result.field))
    else:
        raise InputDataError('no reference field in the data or the calibration: give the '
                             'field modulus with --field (e.g. --field 50uT)')
    if data.reference_vector is not None and result.method == 'vector':
        return Residuals('vector', calibrated - data.reference_vector, calibrated, modulus,
                         data.reference_vector)
    values = np.linalg.norm(calibrated, axis=1) - modulus
    directions = calibrated
    if not np.all(np.isfinite(calibrated)):
        directions = data.reference_vector if data.reference_vector is not None else data.raw
    return Residuals('scalar', values, calibrated, modulus, directions)


def correlation_matrix(covariance: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the correlation matrix of a covariance (NaN where a variance is not positive)."""
    cov = np.asarray(covariance, dtype=float)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide='ignore', invalid='ignore'):
        corr = cov / np.outer(sd, sd)
    corr[~np.isfinite(corr)] = np.nan
    bad = ~(sd > 0.0)
    corr[bad, :] = np.nan
    corr[:, bad] = np.nan
    return np.clip(corr, -1.0, 1.0)


# --------------------------------------------------------------------------------------------
# coefficient table


@dataclasses.dataclass
class CoefficientRow:
    """One parameter in SI and in human units (``human_*`` NaN when there is no conversion)."""

    name: str
    description: str
    value: float
    std: float
    crlb: float
    unit: str
    human_value: float
    human_std: float
    human_crlb: float
    human_unit: str


def _human(name: str, counts: bool) -> tuple[float, float, str]:
    """Return (factor, shift, unit): human = (SI - shift) * factor for the parameter ``name``.

    Offsets in nT (counts stay counts), scales as ppm of their deviation from 1 (nT per count
    or counts per uT for counts), angles in arcsec, rates per degC or per hour.
    """
    group, _, index = name.partition('_')
    if group in ('b', 'b0'):
        return (1.0, 0.0, 'count') if counts else (NT, 0.0, 'nT')
    if group == 'M':
        if counts:
            return NT, 0.0, 'nT/count'
        diagonal = len(index) == 2 and index[0] == index[1]
        return 1e6, 1.0 if diagonal else 0.0, 'ppm (M-1)' if diagonal else 'ppm'
    if group == 'S0':
        return (1e-6, 0.0, 'count/uT') if counts else (1e6, 1.0, 'ppm (S-1)')
    if group == 'u':
        return ARCSEC, 0.0, 'arcsec'
    if group == 'bA':
        return (1.0, 0.0, 'count/degC') if counts else (NT, 0.0, 'nT/degC')
    if group == 'bt':
        return (3600.0, 0.0, 'count/h') if counts else (NT * 3600.0, 0.0, 'nT/h')
    if group in ('SA', 'SS'):
        return (1e-6, 0.0, 'count/uT/degC') if counts else (1e6, 0.0, 'ppm/degC')
    if group == 'St':
        return (1e-6 * 3600.0, 0.0, 'count/uT/h') if counts else (1e6 * 3600.0, 0.0, 'ppm/h')
    return math.nan, 0.0, ''


def coefficient_rows(result: CalibrationResult) -> list[CoefficientRow]:
    """Return the coefficient table: each parameter, its 1-sigma and CRLB, SI and human.

    Angles are in arcsec, in degrees when above about 1 degree.
    """
    counts = result.units == 'counts'
    rows = []
    for k, name in enumerate(result.parameter_names):
        factor, shift, unit = _human(name, counts)
        value, std, crlb = (float(result.parameters[k]), float(result.std[k]),
                            float(result.crlb_std[k]))
        if unit == 'arcsec':
            scale, unit = angle_unit([value * factor])
            factor *= scale
        rows.append(CoefficientRow(
            name=name, description=describe_parameter(name), value=value, std=std, crlb=crlb,
            unit=result.parameter_units[k] if k < len(result.parameter_units) else '',
            human_value=(value - shift) * factor, human_std=std * factor,
            human_crlb=crlb * factor, human_unit=unit))
    return rows


def offset_field_equivalent(result: CalibrationResult
                            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the offset as a field, ``M b`` [T], and its 1-sigma [T] (linear models).

    For raw counts this is the offset in tesla (``offset_T`` of ``magcal fit --json``); the
    1-sigma is propagated from the covariance (NaN without one).
    """
    p = np.asarray(result.parameters, dtype=float)
    names = result.parameter_names

    def field(q: NDArray[np.float64]) -> NDArray[np.float64]:
        matrix, offset = linear_from_parameters(q, names)
        return matrix @ offset

    value = field(p)
    if result.covariance is None:
        return value, np.full(3, math.nan)
    jac = np.empty((3, p.size))
    for k in range(p.size):   # exact: M b is bilinear, so central differences are exact
        step = max(abs(p[k]), 1e-30) * 1e-6
        up, down = p.copy(), p.copy()
        up[k] += step
        down[k] -= step
        jac[:, k] = (field(up) - field(down)) / (2.0 * step)
    cov = jac @ np.asarray(result.covariance, dtype=float) @ jac.T
    return value, np.sqrt(np.clip(np.diag(cov), 0.0, None))
