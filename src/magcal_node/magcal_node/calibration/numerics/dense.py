"""Small dense factorizations (9x9, 3x3) through LAPACK with little per-call overhead.

The estimators solve, invert and eigen-analyse matrices of 3 to 24 rows a few times per fit.
``numpy.linalg``'s wrappers (type resolution, an error-state context, a copy into Fortran
order) cost a few microseconds per call, more than the factorization itself; these call the
same LAPACK drivers (``dgesv`` for solve and inverse, ``dpotrf``, ``dsyevd`` with the lower
triangle, as numpy does) through ``scipy.linalg.lapack`` and raise
``numpy.linalg.LinAlgError`` where numpy would. A matrix that is not finite goes to numpy
itself, so that its behaviour there (NaN results or its error) is numpy's.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

LinAlgError = np.linalg.LinAlgError


def all_finite(a: NDArray[np.float64]) -> bool:
    """Return whether every element of ``a`` is finite (``np.isfinite(a).all()``).

    A finite sum says so in one reduction (a NaN or an infinity makes the sum non-finite);
    only a non-finite sum (which finite elements can also give, by overflow) is looked at
    element by element.
    """
    return math.isfinite(float(_ADD(a, axis=None))) or bool(np.isfinite(a).all())


_ADD = np.add.reduce
_finite = all_finite
_EYE: dict[int, NDArray[np.float64]] = {}


def identity(n: int) -> NDArray[np.float64]:
    """Return a read-only identity of size n (cached: ``dgesv`` copies its right side)."""
    eye = _EYE.get(n)
    if eye is None:
        eye = np.eye(n)
        eye.flags.writeable = False
        _EYE[n] = eye
    return eye


def solve(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the solution of ``a x = b`` by LU as numpy.linalg does (``dgesv``)."""
    if not (_finite(a) and _finite(b)):
        return np.linalg.solve(a, b)
    return solve_lapack(a, b)


def solve_lapack(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return :func:`solve` for a matrix the caller has checked (LAPACK's ``dgesv`` itself).

    numpy.linalg.solve calls the same driver and, like it, returns what it returns for a
    right-hand side that is not finite; only a singular matrix raises.
    """
    _, _, x, info = lapack.dgesv(a, b)
    if info > 0:
        raise LinAlgError('Singular matrix')
    if info < 0:
        return np.linalg.solve(a, b)
    return x


def inv(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the inverse of ``a`` as numpy.linalg does (``dgesv`` of the identity)."""
    if not _finite(a):
        return np.linalg.inv(a)
    _, _, x, info = lapack.dgesv(a, identity(a.shape[0]))
    if info > 0:
        raise LinAlgError('Singular matrix')
    if info < 0:
        return np.linalg.inv(a)
    return x


def cholesky(a: NDArray[np.float64], upper: bool = False) -> NDArray[np.float64]:
    """Return the Cholesky factor as numpy.linalg does (``dpotrf``; the other triangle 0)."""
    if not _finite(a):
        return np.linalg.cholesky(a, upper=upper)
    c, info = lapack.dpotrf(a, lower=not upper, clean=1)
    if info > 0:
        raise LinAlgError('Matrix is not positive definite')
    if info < 0:
        return np.linalg.cholesky(a, upper=upper)
    return c


def is_positive_definite(a: NDArray[np.float64]) -> bool:
    """Return whether ``numpy.linalg.cholesky(a)`` succeeds (a finite ``a`` only)."""
    _, info = lapack.dpotrf(a, lower=1, clean=0)
    if info < 0:
        try:
            np.linalg.cholesky(a)
        except LinAlgError:
            return False
        return True
    return info == 0


def eigh(a: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the eigenvalues (ascending) and eigenvectors as numpy.linalg does (``dsyevd``)."""
    if not _finite(a):
        return np.linalg.eigh(a)
    w, v, info = lapack.dsyevd(a, compute_v=1, lower=1)
    if info != 0:
        return np.linalg.eigh(a)
    return w, v
