"""The mounting of a fit in operation: ``R`` of ``M = R K`` named as a standard orientation.

``R`` takes sensor axes to body axes (the body frame of the attitude, FLU in ROS). The
autopilots name a mounting by an enum of standard rotations (ArduPilot ``COMPASS_ORIENT``,
PX4 ``CAL_MAGn_ROT``, :mod:`.orientations`), sensor to an FRD body. Two conventions map ours
to theirs (``T = diag(1, -1, -1)`` between FLU and FRD):

* ``'frd'``: the sensor's readings are in an FRD-style sensor frame, as PX4's ``sensor_mag``
  and ArduPilot's ``MAG`` log them: ``R_autopilot = T R``;
* ``'flu'``: the sensor frame is a ROS (FLU-style) frame: ``R_autopilot = T R T``.

The cost of a candidate orientation is the fit's mean squared residual [T^2] with the
rotation replaced by that orientation (the soft-iron part ``K``, offsets and interference
kept): ``mean |R_s K y_i - B_i|^2`` with ``y_i`` the reading less offset and interference.
``ardupilot_orient`` and ``px4_rot`` are each table's own nearest (with its
``*_angle_off_deg``): the overall nearest, ``name``, may be in one table only.
As ArduPilot's compass calibrator and PX4's rotation auto-detection do, the confidence is the
second-best distinct orientation's cost over the best one's; both autopilots accept an
orientation when it is at least 2 (ArduPilot compares the variance of the implied earth field,
PX4 the summed distance to a reference magnetometer; here the field model is the reference).
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any, Optional

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..models.frames import polar_split
from ..models.orientations import (angle_between, ARDUPILOT_ROTATIONS, PX4_ROTATIONS,
                                   rotation_matrix)

#: FLU <-> FRD.
FLIP = np.diag([1.0, -1.0, -1.0])
#: The confidence ratio below which the autopilots refuse an orientation.
CONFIDENCE_MIN = 2.0
#: Two standard rotations closer than this [deg] are the same orientation.
SAME_DEG = 0.5


def sensor_convention(frame_id: str) -> str:
    """Return ``'frd'`` for an autopilot's sensor frame (``sensor_mag/0``, ``MAG``), else 'flu'."""
    return 'frd' if re.match(r'(sensor_mag|MAG)', frame_id or '') else 'flu'


def to_body(standard: NDArray[np.float64], convention: str) -> NDArray[np.float64]:
    """Return the sensor -> body (FLU) rotation of an autopilot's standard rotation."""
    if convention == 'frd':
        return FLIP @ standard
    return FLIP @ standard @ FLIP


def orientation_costs(scatter: NDArray[np.float64], zz: float, bb: float,
                      candidates: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Return ``mean |R z - B|^2`` for each candidate R, from the moments of z and B.

    ``scatter`` is ``mean z B^T`` (3, 3), ``zz`` ``mean |z|^2``, ``bb`` ``mean |B|^2``.
    """
    return np.array([zz + bb - 2.0 * float(np.trace(r @ scatter)) for r in candidates])


def name_mounting(matrix: NDArray[np.float64], soft_corrected: NDArray[np.float64],
                  reference: NDArray[np.float64], weight: NDArray[np.float64],
                  convention: str, rotation: Optional[NDArray[np.float64]] = None
                  ) -> Optional[dict[str, Any]]:
    """Return the ``mounting`` mapping of a fit in operation (None for a singular matrix).

    ``soft_corrected`` (N, 3) holds ``M y_i`` (the calibrated field, body frame),
    ``reference`` the body-frame field model ``B_i`` [T], ``weight`` each sample's weight
    (0 for a rejected one). ``rotation``: the mounting in another gauge than the polar
    split's (the Ørsted model's ``M = R P^-1 S^-1``), ``M = rotation K`` with K not
    symmetric then.
    """
    try:
        split = polar_split(matrix)
    except ValueError:
        return None
    if rotation is not None:
        split = dataclasses.replace(split, rotation=np.asarray(rotation, float),
                                    soft_iron=np.asarray(rotation, float).T @ matrix)
    rotation = split.rotation
    z = soft_corrected @ rotation           # K y = R^T M y, row-wise
    total = float(np.sum(weight))
    scatter = (z * weight[:, None]).T @ reference / total
    zz = float(weight @ np.einsum('ij,ij->i', z, z)) / total
    bb = float(weight @ np.einsum('ij,ij->i', reference, reference)) / total
    names: list[tuple[str, Optional[int], Optional[int]]] = []
    mats: list[NDArray[np.float64]] = []
    for table, which in ((ARDUPILOT_ROTATIONS, 0), (PX4_ROTATIONS, 1)):
        for value, name in table.items():
            body = to_body(rotation_matrix(name), convention)
            for j, other in enumerate(mats):
                if math.degrees(angle_between(other, body)) < SAME_DEG:
                    ap, px = names[j][1], names[j][2]
                    names[j] = (names[j][0], value if which == 0 and ap is None else ap,
                                value if which == 1 and px is None else px)
                    break
            else:
                mats.append(body)
                names.append((name, value if which == 0 else None,
                              value if which == 1 else None))
    costs = orientation_costs(scatter, zz, bb, mats)
    order = np.argsort(costs)
    best, second = int(order[0]), int(order[1])
    best_cost = max(float(costs[best]), 1e-300)
    rpy = split.roll_pitch_yaw
    # each autopilot's own nearest (the overall best may be in one table only)
    ap_at = next(int(i) for i in order if names[int(i)][1] is not None)
    px_at = next(int(i) for i in order if names[int(i)][2] is not None)
    ardupilot, px4 = names[ap_at][1], names[px_at][2]
    return {
        'rotation': [[float(v) for v in row] for row in rotation],
        'rpy_deg': None if rpy is None else [float(v) for v in np.degrees(rpy)],
        'ardupilot_orient': ardupilot,
        'px4_rot': px4,
        'name': names[best][0],
        'angle_off_deg': math.degrees(angle_between(rotation, mats[best])),
        'confidence_ratio': float(costs[second]) / best_cost,
        'second_name': names[second][0],
        'convention': convention,
        'proper': split.proper,
        'ardupilot_angle_off_deg': math.degrees(angle_between(rotation, mats[ap_at])),
        'px4_angle_off_deg': math.degrees(angle_between(rotation, mats[px_at])),
    }


def rpy_matrix(rpy_deg) -> NDArray[np.float64]:
    """Return the rotation of roll, pitch, yaw [deg] (ROS fixed axes xyz)."""
    return Rotation.from_euler('xyz', rpy_deg, degrees=True).as_matrix()


def rotation_std_deg(matrix: NDArray[np.float64], covariance: NDArray[np.float64]
                     ) -> list[float]:
    """Return the 1-sigma [deg] of the polar split's rotation about each body axis.

    ``covariance`` (9, 9) is that of ``matrix`` (row-major); the rotation's small turn
    ``R0^T R(M)`` as a rotation vector, by central differences.
    """
    base = polar_split(matrix).rotation
    scale = np.sqrt(np.clip(np.diag(covariance), 1e-300, None)) * 1e-2
    jac = np.empty((3, 9))
    for i in range(9):
        step = np.zeros(9)
        step[i] = scale[i]
        turns = [Rotation.from_matrix(base.T @ polar_split(matrix + sign * step.reshape(3, 3))
                                      .rotation).as_rotvec() for sign in (1.0, -1.0)]
        jac[:, i] = (turns[0] - turns[1]) / (2.0 * scale[i])
    cov = base @ (jac @ covariance @ jac.T) @ base.T      # about the body axes
    return [float(math.degrees(math.sqrt(max(v, 0.0)))) for v in np.diag(cov)]
