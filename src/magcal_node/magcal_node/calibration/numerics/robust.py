"""Robust weighting shared by every estimator: Huber IRLS weights, a cut, direction balance.

Residuals are first normalized by their noise standard deviation; a robust scale (MAD) of the
normalized residuals sets the Huber threshold and the rejection cut:

* ``|z| <= HUBER_K * s``: weight 1;
* ``HUBER_K * s < |z| <= REJECT_K * s``: Huber weight ``HUBER_K * s / |z|``;
* ``|z| > REJECT_K * s``: weight 0, the sample is *rejected* (counted in the result).

The Huber iteration only finds the outliers. The estimators then refit the inliers plainly
(weight 1 inside :func:`rejection_cut`, 0 beyond it, re-judged on the plain fit's own noise
level until the set of inliers settles), so on clean data the robust fit *is* the plain fit,
with its full efficiency, and with outliers it is the plain fit of the clean samples.
"""

from __future__ import annotations

import functools
import math
from typing import Optional

import numpy as np
from numpy.typing import NDArray
from scipy import special

#: Huber threshold in robust scales.
HUBER_K = 2.5
#: Residuals beyond this many robust scales get weight zero (rejected).
REJECT_K = 5.0
#: On clean Gaussian data, the chance that a fit loses any residual to the final cut.
REJECT_ALPHA = 0.01
#: MAD to Gaussian standard deviation.
MAD_TO_STD = 1.482602218505602
#: A direction cell may hold at most this many times the median occupied cell's weight.
BALANCE_CAP = 4.0


def robust_scale(z: NDArray[np.float64]) -> float:
    """Return the MAD-based standard deviation of ``z`` (about zero: residuals are centred)."""
    if z.size == 0:
        return 0.0
    return robust_scale_abs(np.abs(z).ravel())   # a fresh array: partitioned in place


def robust_scale_abs(a: NDArray[np.float64]) -> float:
    """Return :func:`robust_scale` of residuals from their absolute values ``a`` (1-D).

    ``a`` is partitioned in place (its order is lost): pass a temporary.
    """
    if a.size == 0:
        return 0.0
    half = a.size // 2
    if a.size % 2:
        a.partition(half)
        return float(MAD_TO_STD * a[half])
    a.partition([half - 1, half])
    return float(MAD_TO_STD * 0.5 * (a[half - 1] + a[half]))


#: Relative margin by which :func:`inside_cut` must clear its threshold to decide.
CUT_MARGIN = 1e-9


def inside_cut(a: NDArray[np.float64], factor: float, floor: float) -> Optional[bool]:
    """Decide ``max(a) <= factor * max(robust_scale_abs(a), floor)`` by counting, or None.

    ``a`` are absolute residuals (1-D, left unchanged). The MAD's median is not found by
    partitioning: counting the values below ``max(a) / (factor MAD_TO_STD)`` (raised, then
    lowered, by :data:`CUT_MARGIN`) tells on which side of it the median lies, which decides
    the comparison whenever the median is not within the margin of it (on clean data it is
    far above, with outliers far below). None when the count cannot tell (or ``a`` is empty
    or not finite): the caller then takes the MAD itself.
    """
    if a.size == 0:
        return None
    largest = float(a.max())
    if not math.isfinite(largest):
        return None
    if largest <= factor * floor:
        return True
    n, half = a.size, a.size // 2
    t = largest / (factor * MAD_TO_STD)
    # the median is at least t_hi when at most the lower middle rank is below it
    if int(np.count_nonzero(a < t * (1.0 + CUT_MARGIN))) <= (half if n % 2 else half - 1):
        return True
    # and below t_lo when both middle ranks are
    if int(np.count_nonzero(a < t * (1.0 - CUT_MARGIN))) >= half + 1:
        return False
    return None


def median(values: NDArray[np.float64], overwrite: bool = False) -> float:
    """Return the median of the finite values of a 1-D array (``np.median``'s value).

    Partitions a copy, as ``np.median`` does, and returns its middle element or the mean of
    its two middle elements (``(a + b) / 2``, the same rounding), without ``np.median``'s
    argument handling (tens of microseconds of a small fit's fixed cost). ``overwrite``:
    partition ``values`` itself (a temporary of the caller's, float64) instead of a copy.
    """
    a = values.ravel() if overwrite else np.array(values, dtype=float).ravel()
    size = a.size
    if size == 0:
        return float(np.median(a))           # numpy's NaN (with its warning)
    half = size // 2
    if size % 2:
        a.partition(half)
        return float(a[half])
    a.partition([half - 1, half])
    return float((a[half - 1] + a[half]) / 2.0)


def rejection_cut(n: int) -> float:
    """Return the final rejection cut, in noise standard deviations, for ``n`` residuals.

    ``REJECT_K``, raised for large ``n`` so that the chance that any of ``n`` clean Gaussian
    residuals falls beyond it stays below ``REJECT_ALPHA`` (5.0 up to about 10^4 residuals,
    5.7 at 3 10^6). A fit whose residuals all fall inside it is the plain fit.
    """
    return _rejection_cut(max(int(n), 1))


@functools.lru_cache(maxsize=256)
def _rejection_cut(n: int) -> float:
    tail = float(-special.ndtri(REJECT_ALPHA / (2.0 * n)))
    return max(REJECT_K, tail)


def huber_weights(z: NDArray[np.float64], scale: float) -> NDArray[np.float64]:
    """Return Huber IRLS weights (0 beyond the rejection cut) of normalized residuals ``z``."""
    if not scale > 0.0:
        return np.ones_like(z)
    a = np.abs(z)
    limit = HUBER_K * scale
    w = np.ones_like(z)
    big = a > limit
    w[big] = limit / a[big]
    w[a > REJECT_K * scale] = 0.0
    return w


#: Samples per block of :func:`direction_cells` (keeps its temporaries small for any N).
CELL_BLOCK = 65536


def direction_cells(directions: NDArray[np.float64]) -> NDArray[np.intp]:
    """Return the cell (0..47) of each direction on the 48-cell equal-area grid.

    Six bands uniform in z (equal area on the sphere) times eight azimuth sectors.
    """
    return _blocked_cells(directions, None)


def direction_cells_of(directions: NDArray[np.float64],
                       modulus: NDArray[np.float64]) -> NDArray[np.intp]:
    """Return :func:`direction_cells` given the directions' moduli, which it overwrites.

    ``modulus`` must be ``np.sqrt(x * x + y * y + z * z)`` of the directions, evaluated in that
    order (as a caller that has it, e.g. a result's residual figures, computed it).
    """
    return _blocked_cells(directions, modulus)


def _blocked_cells(directions, modulus) -> NDArray[np.intp]:
    """Return the cells in blocks of :data:`CELL_BLOCK`, every temporary in one workspace."""
    n = directions.shape[0]
    cells = np.empty(n, dtype=np.intp)
    k = min(n, CELL_BLOCK)
    work = (np.empty(k), np.empty(k), np.empty(k, dtype=np.intp))
    for lo in range(0, n, CELL_BLOCK):
        hi = min(lo + CELL_BLOCK, n)
        _cells(directions[lo:hi], None if modulus is None else modulus[lo:hi],
               cells[lo:hi], work)
    return cells


def _cells(directions, modulus, band, work) -> None:
    """Write the cells of a block of directions into ``band`` (intp), with scratch ``work``.

    The expressions of the equal-area grid, evaluated in place (the same values).
    """
    b = directions.shape[0]
    x, y, z = directions[:, 0], directions[:, 1], directions[:, 2]
    s, sector = work[1][:b], work[2][:b]
    if modulus is None:
        c = np.multiply(x, x, out=work[0][:b])
        c += np.multiply(y, y, out=s)
        c += np.multiply(z, z, out=s)
        np.sqrt(c, out=c)
    else:
        c = modulus
    if not c.all():                        # a zero direction: its band from z / 1
        np.copyto(c, 1.0, where=c == 0.0)
    np.divide(z, c, out=c)
    np.maximum(c, -1.0, out=c)             # np.clip(c, -1, 1) without its wrapper
    np.minimum(c, 1.0, out=c)
    c += 1.0
    c *= 3.0
    np.copyto(band, c, casting='unsafe')   # c.astype(np.intp): truncation
    np.minimum(band, 5, out=band)
    np.arctan2(y, x, out=c)
    c += np.pi
    c *= 4.0 / np.pi
    np.copyto(sector, c, casting='unsafe')
    np.minimum(sector, 7, out=sector)
    band *= 8
    band += sector


def coverage(directions: NDArray[np.float64]) -> float:
    """Return the fraction (0..1) of the 48 equal-area cells holding at least one direction."""
    if directions.shape[0] == 0:
        return 0.0
    return cell_coverage(direction_cells(directions))


def cell_coverage(cells: NDArray[np.intp]) -> float:
    """Return :func:`coverage` of directions from their cells (:func:`direction_cells`)."""
    if cells.shape[0] == 0:
        return 0.0
    return float(np.count_nonzero(np.bincount(cells, minlength=48))) / 48.0


def balance_weights(directions: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return per-sample weights that keep a densely sampled direction from dominating.

    A cell holding more than ``BALANCE_CAP`` times the median occupied cell's count gets its
    samples down-weighted so that its total equals that cap. Near-uniform data never reaches
    the cap, so the weights are then all one (no cost on well-spread data).
    """
    return balance_cells(directions)[0]  # (the same weights)


def balance_cells(directions: NDArray[np.float64]
                  ) -> tuple[NDArray[np.float64], NDArray[np.intp], bool]:
    """Return (:func:`balance_weights`, :func:`direction_cells`, whether a cell is capped).

    The third is True exactly when some weight is below one.
    """
    cells = direction_cells(directions)
    counts = np.bincount(cells, minlength=48).astype(float)
    occupied = counts[counts > 0]
    cap = BALANCE_CAP * median(occupied)
    over = counts > cap
    if not over.any():                     # no cell over the cap: every weight is one
        return np.ones(cells.shape[0]), cells, False
    factor = np.where(over, cap / np.maximum(counts, 1.0), 1.0)
    return factor[cells], cells, True
