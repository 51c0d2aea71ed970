"""Sequences of field vectors for a three-axis Helmholtz coil calibration (SI: tesla).

The F'SATI calibration (seed paper, section 2) applies 200 field vectors of constant modulus
50 uT that cover the whole sphere, and asks that the positions which expose the
non-orthogonality errors most are among them. This module builds such a sequence:

1. ``steps`` directions on a golden (Fibonacci) spiral, which is near-uniform on the sphere,
   rotated by a random rotation drawn from ``rng_seed`` (so two seeds give two different point
   sets and one always gives the same one);
2. each of the 18 *special* directions (``+-x``, ``+-y``, ``+-z``, then the 45 degree
   diagonals of the xy, xz and yz planes) replaces the spiral point nearest to it, so the
   set keeps its near-uniform spacing;
3. the directions keep the spiral's order (a continuous path over the sphere) and are scaled
   to ``field_T``.

With fewer than 18 steps the sequence is the first ``steps`` special directions (the axes
first). Everything here is pure numpy: no ROS.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

#: The golden angle [rad]: the azimuth increment of the Fibonacci spiral.
GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


def special_directions() -> NDArray[np.float64]:
    """Return the 18 unit vectors that expose sensitivity and non-orthogonality errors.

    Order: +x, -x, +y, -y, +z, -z, then the diagonals (+-1, +-1) / sqrt(2) of the xy, xz
    and yz planes. Shape (18, 3), dimensionless.
    """
    axes = [sign * np.eye(3)[i] for i in range(3) for sign in (1.0, -1.0)]
    diagonals = []
    for i, j in ((0, 1), (0, 2), (1, 2)):
        for si, sj in ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)):
            v = np.zeros(3)
            v[i], v[j] = si, sj
            diagonals.append(v / np.sqrt(2.0))
    return np.array(axes + diagonals)


def fibonacci_directions(count: int) -> NDArray[np.float64]:
    """Return ``count`` unit vectors on a golden spiral from the north pole to the south pole.

    Point k has ``z = 1 - (2k + 1) / count`` and azimuth ``k * GOLDEN_ANGLE``: every point
    stands for the same area of the sphere. Shape (count, 3).
    """
    if count < 1:
        raise ValueError(f'a spiral needs at least one point, not {count}')
    k = np.arange(count, dtype=float)
    z = 1.0 - (2.0 * k + 1.0) / count
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = k * GOLDEN_ANGLE
    return np.column_stack((r * np.cos(phi), r * np.sin(phi), z))


def direction_sequence(steps: int, rng_seed: int = 0,
                       include_special: bool = True) -> NDArray[np.float64]:
    """Return ``steps`` unit vectors, near-uniform on the sphere, deterministic in ``rng_seed``.

    See the module docstring for the construction. With ``include_special`` false the
    sequence is the rotated spiral alone. Shape (steps, 3).
    """
    if steps < 1:
        raise ValueError(f'a sequence needs at least one step, not {steps}')
    special = special_directions()
    if include_special and steps <= len(special):
        return special[:steps].copy()
    rng = np.random.default_rng(rng_seed)
    rotation = Rotation.random(random_state=rng)
    points = rotation.apply(fibonacci_directions(steps))
    if include_special:
        free = np.ones(steps, dtype=bool)
        for direction in special:
            cosines = np.where(free, points @ direction, -np.inf)
            nearest = int(np.argmax(cosines))
            points[nearest] = direction
            free[nearest] = False
    return points


def field_sequence(steps: int = 200, field_T: float = 50e-6, rng_seed: int = 0,
                   include_special: bool = True) -> NDArray[np.float64]:
    """Return the commanded field vectors [T] of a calibration sequence, shape (steps, 3).

    Every vector has modulus ``field_T`` [T]; directions as :func:`direction_sequence`.
    """
    if not field_T > 0.0:
        raise ValueError(f'the field modulus must be positive, not {field_T} T')
    return field_T * direction_sequence(steps, rng_seed, include_special)


def covering_angle(directions: NDArray[np.float64], probes: NDArray[np.float64]) -> float:
    """Return the largest angle [rad] from any probe direction to its nearest direction.

    With many probes spread over the sphere this estimates the covering radius of
    ``directions``: the widest gap a calibration leaves uncovered.
    """
    d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    p = probes / np.linalg.norm(probes, axis=1, keepdims=True)
    nearest = np.max(np.clip(p @ d.T, -1.0, 1.0), axis=1)
    return float(np.max(np.arccos(nearest)))
