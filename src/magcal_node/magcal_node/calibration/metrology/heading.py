"""The compass heading error a calibration leaves (numpy only).

A compass reads its heading from the horizontal field: ``psi = atan2(-B_east, B_north)`` in
the level frame. An error ``e`` of the calibrated field vector turns the heading by its
component along east (horizontal, perpendicular to the horizontal field) over the horizontal
intensity ``H = F cos(I)`` (``F`` the modulus, ``I`` the inclination)::

    d_psi = e . east / H                                                            [rad]

East is perpendicular to the whole field (to north and to down), so over all attitudes of the
sensor that share the field direction ``u`` in the sensor frame, ``east`` turns uniformly
about ``u`` and the mean of ``(e . east)^2`` is ``(tr C - u' C u) / 2`` for an error
covariance ``C``. The calibration's error covariance at ``u`` is ``C(u) = J(u) P J(u)'`` with
``P`` the fit's parameter covariance and ``J`` the Jacobian of ``M (raw - b)`` with respect to
the parameters at the raw reading of the field ``F u``. Averaged over directions ``u``
uniform on the sphere (every attitude equally likely)::

    sigma_psi^2 = mean_u [ (tr C(u) - u' C(u) u) / 2 ] / (F cos I)^2                [rad^2]

:func:`heading_error_deg` returns ``sigma_psi`` in degrees: the 1-sigma heading error of the
calibration itself, the same for every reading and not averaged away by filtering.
:func:`heading_noise_deg` gives the scatter of one reading from the fit's residual rms ``r``
(taken isotropic, so ``r`` along east): ``r / (F cos I)``. The three rotations a modulus fit
cannot see (the mounting) are not part of either: they are the robot's alignment, not the
sensor's calibration.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from ..errors import InputDataError
from ..models.catalog import is_orsted
from ..models.linear12 import LINEAR12_NAMES, linear_from_parameters
from ..result import CalibrationResult

#: Field directions the heading error is averaged over (a Fibonacci sphere).
DIRECTIONS = 400


def fibonacci_sphere(n: int) -> NDArray[np.float64]:
    """Return ``n`` unit vectors (n, 3) spread evenly over the sphere."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def horizontal_intensity(field_T: float, inclination_deg: float) -> float:
    """Return ``F cos(I)`` [T]; raise InputDataError where no heading exists (|I| >= 89.9)."""
    if not (field_T > 0.0 and math.isfinite(field_T)):
        raise InputDataError(f'the field modulus must be positive, got {field_T} T')
    if not abs(inclination_deg) < 89.9:
        raise InputDataError(f'inclination {inclination_deg} deg: at a magnetic pole the '
                             'horizontal field vanishes and a compass has no heading')
    return field_T * math.cos(math.radians(inclination_deg))


def calibrated_error_covariance(result: CalibrationResult, raw: NDArray[np.float64]
                                ) -> NDArray[np.float64]:
    """Return the calibration's error covariance (n, 3, 3) [T^2] at raw readings (n, 3).

    ``J P J'`` with ``J`` the Jacobian of ``M (raw - b)`` in the fit's parameters (linear
    models): ``d cal_i / d M_ij = (raw - b)_j``, ``d cal / d b = -M``. Parameters without a
    finite variance (held fixed, unobservable) count zero.
    """
    if is_orsted(result.model):
        raise InputDataError('the heading error is computed for the linear models only')
    if result.covariance is None:
        raise InputDataError('the fit has no covariance: no heading error can be given')
    names = list(result.parameter_names)
    matrix, offset = linear_from_parameters(result.parameters, names)
    d = np.atleast_2d(raw) - offset
    full = np.zeros((len(d), 3, len(LINEAR12_NAMES)))
    for i in range(3):
        full[:, i, 3 * i:3 * i + 3] = d                 # M row i times (raw - b)
    full[:, :, 9:] = -matrix
    jac = full[:, :, [LINEAR12_NAMES.index(n) for n in names]]
    cov = np.array(result.covariance, dtype=float)
    bad = ~np.isfinite(np.diag(cov))
    cov[bad, :] = 0.0
    cov[:, bad] = 0.0
    cov = np.nan_to_num(cov, nan=0.0, posinf=0.0, neginf=0.0)
    return np.einsum('nip,pq,njq->nij', jac, cov, jac)


def heading_error_deg(result: CalibrationResult, field_T: float, inclination_deg: float,
                      directions: int = DIRECTIONS) -> float:
    """Return the calibration's 1-sigma heading error [deg] (the module docstring's formula).

    ``field_T`` the site's modulus [T], ``inclination_deg`` its inclination (dip) [deg].
    """
    h = horizontal_intensity(field_T, inclination_deg)
    u = fibonacci_sphere(directions)
    raw = np.linalg.solve(np.asarray(result.matrix, dtype=float), (field_T * u).T).T \
        + np.asarray(result.offset, dtype=float)
    cov = calibrated_error_covariance(result, raw)
    along = np.einsum('ni,nij,nj->n', u, cov, u)
    east_var = 0.5 * (np.trace(cov, axis1=1, axis2=2) - along)
    return math.degrees(math.sqrt(max(float(np.mean(east_var)), 0.0)) / h)


def heading_noise_deg(result: CalibrationResult, field_T: float, inclination_deg: float
                      ) -> Optional[float]:
    """Return one reading's heading scatter [deg] from the residual rms (None without it)."""
    h = horizontal_intensity(field_T, inclination_deg)
    if not math.isfinite(result.residual_rms):
        return None
    return math.degrees(float(result.residual_rms) / h)
