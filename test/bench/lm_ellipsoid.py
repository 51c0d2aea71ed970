"""An independent sphere-then-ellipsoid Levenberg-Marquardt fit, as PX4 and ArduPilot describe it.

Written from the published description of the autopilots' compass calibration (no code of
theirs): step one fits a sphere, offsets o and radius R, minimizing ``R - |x + o|``; step two
keeps R and fits an ellipsoid, offsets plus a symmetric soft-iron matrix with three diagonal
and three off-diagonal terms, minimizing ``R - |S (x + o)|``; both by Levenberg-Marquardt.
The fitness is the rms of those residuals; the fit is refused when the fitness, the radius,
the diagonal or off-diagonal terms or the offsets are implausible. The optimizer is MINPACK's
Levenberg-Marquardt (``scipy.optimize.least_squares(method='lm')``).

The calibrated field is ``S (x + o)``, in the units of the readings scaled to radius R;
``offset`` is reported in the calibration library's convention (``raw - offset``), i.e. -o.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares


@dataclasses.dataclass
class EllipsoidFit:
    """The outcome of :func:`fit`: offsets, soft-iron matrix, radius, fitness, accepted."""

    offset: NDArray[np.float64]
    matrix: NDArray[np.float64]
    radius: float
    fitness: float
    accepted: bool
    reason: str

    def calibrate(self, raw: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return S (raw - offset) for each row of raw."""
        return (raw - self.offset) @ self.matrix.T


def _sphere_residual(p, x):
    d = x + p[:3]
    return p[3] - np.sqrt(np.einsum('ij,ij->i', d, d))


def _sphere_jacobian(p, x):
    d = x + p[:3]
    norm = np.sqrt(np.einsum('ij,ij->i', d, d))
    jac = np.empty((x.shape[0], 4))
    jac[:, :3] = -d / norm[:, None]
    jac[:, 3] = 1.0
    return jac


def _soft_iron(q):
    """Return the symmetric matrix of diagonals q[3:6] and off-diagonals q[6:9]."""
    return np.array([[q[3], q[6], q[7]], [q[6], q[4], q[8]], [q[7], q[8], q[5]]])


def _ellipsoid_residual(q, x, radius):
    y = (x + q[:3]) @ _soft_iron(q)
    return radius - np.sqrt(np.einsum('ij,ij->i', y, y))


def _ellipsoid_jacobian(q, x, radius):
    d = x + q[:3]
    s = _soft_iron(q)
    y = d @ s
    u = y / np.sqrt(np.einsum('ij,ij->i', y, y))[:, None]
    jac = np.empty((x.shape[0], 9))
    jac[:, :3] = -u @ s                      # S symmetric
    jac[:, 3:6] = -u * d
    jac[:, 6] = -(u[:, 0] * d[:, 1] + u[:, 1] * d[:, 0])
    jac[:, 7] = -(u[:, 0] * d[:, 2] + u[:, 2] * d[:, 0])
    jac[:, 8] = -(u[:, 1] * d[:, 2] + u[:, 2] * d[:, 1])
    return jac


def fit(raw: NDArray[np.float64], radius_range: tuple[float, float] = (0.0, np.inf),
        offset_max: float = np.inf, fitness_max: float = np.inf) -> EllipsoidFit:
    """Fit raw readings (N, 3): sphere first, then the ellipsoid with the sphere's radius."""
    x = np.asarray(raw, dtype=float)
    centre = x.mean(axis=0)
    p0 = np.concatenate([-centre, [float(np.mean(np.linalg.norm(x - centre, axis=1)))]])
    sphere = least_squares(_sphere_residual, p0, jac=_sphere_jacobian, args=(x,),
                           method='lm')
    radius = float(abs(sphere.x[3]))
    q0 = np.concatenate([sphere.x[:3], [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]])
    ellipsoid = least_squares(_ellipsoid_residual, q0, jac=_ellipsoid_jacobian,
                              args=(x, radius), method='lm')
    q = ellipsoid.x
    matrix = _soft_iron(q)
    fitness = float(np.sqrt(np.mean(ellipsoid.fun ** 2)))
    reason = ''
    if not fitness <= fitness_max:
        reason = f'fitness {fitness:.3g} above {fitness_max:.3g}'
    elif not radius_range[0] <= radius <= radius_range[1]:
        reason = f'radius {radius:.3g} outside {radius_range}'
    elif not np.all((np.diag(matrix) > 0.2) & (np.diag(matrix) < 5.0)):
        reason = 'diagonal terms outside (0.2, 5)'
    elif not np.all(np.abs(q[6:9]) < 1.0):
        reason = 'off-diagonal terms beyond 1'
    elif not np.all(np.abs(q[:3]) <= offset_max):
        reason = 'offsets beyond the limit'
    return EllipsoidFit(offset=-q[:3].copy(), matrix=matrix, radius=radius, fitness=fitness,
                        accepted=not reason, reason=reason or 'accepted')
