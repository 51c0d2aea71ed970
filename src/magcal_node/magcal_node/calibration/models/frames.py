"""Frames of a calibration: the polar split ``M = R K`` of the fitted matrix.

A vector fit's ``M`` maps a raw reading (sensor frame, after the offset) into the reference
(coil) frame. Its polar decomposition ``M = R K`` separates

* ``K``, symmetric positive definite: the soft-iron and scale correction in the sensor's own
  frame (dimensionless for tesla readings, tesla per count for counts);
* ``R``, orthogonal: the mounting of the sensor in the reference frame. ``det R = -1`` when
  the sensor's axes form a left-handed set in the reference frame (an axis wired reversed);
  then ``R`` is an improper rotation and has no quaternion.

A scalar fit's upper-triangular ``M`` maps to the same symmetric ``K`` through the same
decomposition; its ``R`` is a gauge choice, not a measurement.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import linalg
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation


@dataclasses.dataclass(frozen=True)
class PolarSplit:
    """``M = rotation @ soft_iron``, with the mounting rotation in the forms tools read."""

    #: (3, 3) orthogonal matrix, sensor frame to reference frame.
    rotation: NDArray[np.float64]
    #: (3, 3) symmetric positive definite correction in the sensor frame.
    soft_iron: NDArray[np.float64]

    @property
    def proper(self) -> bool:
        """Return True when ``rotation`` is a proper rotation (determinant +1)."""
        return bool(np.linalg.det(self.rotation) > 0.0)

    @property
    def quaternion_xyzw(self) -> NDArray[np.float64] | None:
        """Return the rotation as a unit quaternion (x, y, z, w), or None when improper."""
        if not self.proper:
            return None
        return Rotation.from_matrix(self.rotation).as_quat()

    @property
    def roll_pitch_yaw(self) -> NDArray[np.float64] | None:
        """Return the rotation as roll, pitch, yaw [rad] (ROS fixed-axis xyz), or None.

        ROS convention (REP 103, tf2 ``setRPY``): ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
        """
        if not self.proper:
            return None
        return Rotation.from_matrix(self.rotation).as_euler('xyz')

    @property
    def angle(self) -> float:
        """Return the rotation angle of ``rotation`` [rad] (of ``-rotation`` when improper)."""
        proper = self.rotation if self.proper else -self.rotation
        return float(Rotation.from_matrix(proper).magnitude())


def nearest_axis_permutation(rotation: ArrayLike) -> tuple[NDArray[np.float64], float]:
    """Return the signed axis permutation ``P`` nearest an orthogonal matrix, and the angle [rad].

    ``P`` has one entry of +-1 in each row and column (column i: where sensor axis i points
    in the reference frame); the angle is that of the rotation ``R P^T`` between them, so an
    improper ``R`` is matched with an improper ``P`` when it is near one.
    """
    r = np.asarray(rotation, dtype=float)
    rows, cols = linear_sum_assignment(-np.abs(r))
    permutation = np.zeros((3, 3))
    permutation[rows, cols] = np.where(r[rows, cols] < 0.0, -1.0, 1.0)
    between = r @ permutation.T
    if np.linalg.det(between) < 0.0:   # R and P of opposite handedness: never "near"
        return permutation, math.pi
    return permutation, float(Rotation.from_matrix(between).magnitude())


def polar_split(matrix: ArrayLike) -> PolarSplit:
    """Return the polar split ``M = R K`` of a (3, 3) calibration matrix.

    Raises ValueError for a matrix that is not (3, 3), not finite or singular.
    """
    m = np.asarray(matrix, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError('the calibration matrix must be a finite 3x3 matrix')
    if abs(float(np.linalg.det(m))) <= 1e-300:
        raise ValueError('the calibration matrix is singular')
    rotation, soft_iron = linalg.polar(m, side='right')
    soft_iron = 0.5 * (soft_iron + soft_iron.T)
    return PolarSplit(rotation=rotation, soft_iron=soft_iron)
