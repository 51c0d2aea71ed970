"""Rotation and non-orthogonality matrices shared by the models and the simulated sensor."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def nonorthogonality_matrix(u: ArrayLike) -> NDArray[np.float64]:
    """Return the lower-triangular matrix P of the seed's eq. 6 for angles u1..u3 [rad].

    P maps a field in an orthonormal frame to the sensor's three (non-orthogonal) axes::

        P = [[1,         0,         0                           ],
             [-sin(u1),  cos(u1),   0                           ],
             [sin(u2),   sin(u3),   sqrt(1 - sin2(u2) - sin2(u3))]]
    """
    u1, u2, u3 = np.asarray(u, dtype=float).reshape(3)
    s2, s3 = np.sin(u2), np.sin(u3)
    return np.array([
        [1.0, 0.0, 0.0],
        [-np.sin(u1), np.cos(u1), 0.0],
        [s2, s3, np.sqrt(1.0 - s2 * s2 - s3 * s3)],
    ])


def rotation_matrix_zyx(angles: ArrayLike) -> NDArray[np.float64]:
    """Return R = Rz(rz) Ry(ry) Rx(rx) for ``angles = (rx, ry, rz)`` [rad]."""
    # Imported here: scipy.spatial costs a process about 0.6 s of CPU at its start, and the
    # processes that need only the function above (the scalar reference, the corrector)
    # should not pay for it.
    from scipy.spatial.transform import Rotation

    rx, ry, rz = np.asarray(angles, dtype=float).reshape(3)
    return Rotation.from_euler('ZYX', [rz, ry, rx]).as_matrix()
