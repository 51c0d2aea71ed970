"""The noisy raw readings of the fit tests: a known linear truth seen at 50 uT with 1 nT noise."""

from __future__ import annotations

import numpy as np

#: The modulus of the tests' field [T].
FIELD = 50e-6
#: The white noise per raw axis [T].
NOISE = 1e-9


def noisy_raw(directions: np.ndarray, linear_truth: tuple[np.ndarray, np.ndarray],
              rng_seed: int = 0) -> np.ndarray:
    """Return raw readings [T] of ``FIELD * directions`` through the inverse of (M, b).

    ``raw = M^-1 B + b`` plus ``NOISE`` white noise drawn from ``default_rng(rng_seed)``.
    """
    matrix, offset = linear_truth
    rng = np.random.default_rng(rng_seed)
    clean = FIELD * directions @ np.linalg.inv(matrix).T + offset
    return clean + NOISE * rng.standard_normal(clean.shape)
