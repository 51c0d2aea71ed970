"""Shared helpers of the calibration tests: import path, sphere designs, known truths."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
try:
    import magcal_node  # noqa: F401
except ImportError:  # running from a source checkout without the workspace installed
    sys.path.insert(0, _PACKAGE_ROOT)
# The fit tests import the design module beside them (noisy_design.py); with
# --import-mode=importlib pytest does not put this directory on sys.path itself.
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
# and the test tree's shared modules (sphere_lattice.py) one level up
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from sphere_lattice import fibonacci as _fibonacci  # noqa: E402

#: Repository root (src/magcal_node/test/calibration -> four levels up).
REPO_ROOT = os.path.dirname(os.path.dirname(_PACKAGE_ROOT))
REALDATA = os.path.join(os.path.dirname(REPO_ROOT), 'shared', 'realdata')


@pytest.fixture
def fibonacci():
    """Return the function n -> n near-uniform unit vectors (Fibonacci lattice)."""
    return _fibonacci


@pytest.fixture
def linear_truth() -> tuple[np.ndarray, np.ndarray]:
    """Return a realistic (M, b): scale errors ~1e-3, angles ~1e-3 rad, offsets ~300 nT [T]."""
    matrix = np.array([[1.0 + 1.2e-3, 0.8e-3, -0.5e-3],
                       [-1.1e-3, 1.0 - 0.9e-3, 1.3e-3],
                       [0.6e-3, -0.7e-3, 1.0 + 0.4e-3]])
    offset = np.array([320e-9, -180e-9, 95e-9])
    return matrix, offset


@pytest.fixture
def sphere_directions() -> np.ndarray:
    """200 near-uniform directions in a shuffled order."""
    return _fibonacci(200)[np.random.default_rng(2024).permutation(200)]


@pytest.fixture
def realdata() -> str:
    """Return the directory of the shared real data sets (beside the repository)."""
    return REALDATA
