"""The autopilots' standard sensor orientations, and the one nearest a mounting rotation.

ArduPilot's ``COMPASS_ORIENT`` and PX4's ``CAL_MAGn_ROT`` name a sensor's mounting by an enum
of standard rotations (sensor to body). Pure numpy/scipy.
"""

from __future__ import annotations

import math
import re

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

# The autopilots' standard rotations, by enum value, as roll/pitch/yaw in degrees, read off
# the enumerator names of ArduPilot's libraries/AP_Math/rotations.h and PX4's
# src/lib/conversion/rotation.h (both mean R = Rz(yaw) Ry(pitch) Rx(roll), sensor to body).
_SHARED_ROTATIONS = (
    'NONE YAW_45 YAW_90 YAW_135 YAW_180 YAW_225 YAW_270 YAW_315 ROLL_180 ROLL_180_YAW_45 '
    'ROLL_180_YAW_90 ROLL_180_YAW_135 PITCH_180 ROLL_180_YAW_225 ROLL_180_YAW_270 '
    'ROLL_180_YAW_315 ROLL_90 ROLL_90_YAW_45 ROLL_90_YAW_90 ROLL_90_YAW_135 ROLL_270 '
    'ROLL_270_YAW_45 ROLL_270_YAW_90 ROLL_270_YAW_135 PITCH_90 PITCH_270 PITCH_180_YAW_90 '
    'PITCH_180_YAW_270 ROLL_90_PITCH_90 ROLL_180_PITCH_90 ROLL_270_PITCH_90 '
    'ROLL_90_PITCH_180 ROLL_270_PITCH_180 ROLL_90_PITCH_270 ROLL_180_PITCH_270 '
    'ROLL_270_PITCH_270 ROLL_90_PITCH_180_YAW_90 ROLL_90_YAW_270').split()
#: ArduPilot's 38 is implemented apart from its name; it is left out here.
ARDUPILOT_ROTATIONS = dict(enumerate(_SHARED_ROTATIONS)) | {
    39: 'PITCH_315', 40: 'ROLL_90_PITCH_315', 41: 'PITCH_7'}
PX4_ROTATIONS = dict(enumerate(_SHARED_ROTATIONS)) | {
    38: 'ROLL_90_PITCH_68_YAW_293', 39: 'PITCH_315', 40: 'ROLL_90_PITCH_315',
    41: 'ROLL_270_YAW_180', 42: 'ROLL_270_YAW_270', 43: 'PITCH_90_YAW_180',
    44: 'PITCH_9_YAW_180', 45: 'PITCH_45', 46: 'ROLL_270_YAW_225', 47: 'ROLL_270_YAW_315'}


def rotation_matrix(name: str) -> NDArray[np.float64]:
    """Return the matrix of a standard rotation named like ``ROLL_90_PITCH_180_YAW_90``."""
    angles = {'ROLL': 0.0, 'PITCH': 0.0, 'YAW': 0.0}
    for axis, degrees in re.findall(r'(ROLL|PITCH|YAW)_(\d+)', name):
        angles[axis] = float(degrees)
    return Rotation.from_euler('xyz', [angles['ROLL'], angles['PITCH'], angles['YAW']],
                               degrees=True).as_matrix()


def nearest_rotation(rotation: NDArray[np.float64], table: dict[int, str]
                     ) -> tuple[int, str, float]:
    """Return (enum value, name, angle away [deg]) of the standard rotation nearest it."""
    best = min(table, key=lambda k: angle_between(rotation, rotation_matrix(table[k])))
    return best, table[best], math.degrees(angle_between(rotation, rotation_matrix(table[best])))


def angle_between(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Return the angle [rad] of the rotation between the rotation matrices ``a`` and ``b``."""
    cos = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(math.acos(min(1.0, max(-1.0, cos))))
