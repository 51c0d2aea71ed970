"""Near-uniform unit vectors on the sphere for the tests' designs (a Fibonacci lattice)."""

from __future__ import annotations

import numpy as np


def fibonacci(n: int) -> np.ndarray:
    """Return n near-uniform unit vectors (n, 3) (Fibonacci lattice), in index order of z."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
