"""A coarse text map of how much of the sphere of field directions a data set covers.

The map is the calibration library's 48-cell equal-area grid
(:func:`magcal_node.calibration.numerics.robust.direction_cells`): six bands uniform in z (equal
area on the sphere) times eight azimuth sectors of 45 degrees. It is drawn with the north band (z
near +1) on top and azimuth -180 degrees on the left, for example::

    lat +42..+90  |##..####|
    lat +19..+42  |########|
    lat   0..+19  |########|
    lat -19..0    |###.....|
    lat -42..-19  |##......|
    lat -90..-42  |........|
                   -180..+180 deg azimuth
    coverage 30/48 cells (62 %)

Use :func:`coverage_map_text` for a terminal (the live session redraws it as samples arrive)
and :func:`cell_counts` for the hit count of every cell (the report's coverage figure).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..calibration.numerics.robust import direction_cells

#: Number of bands (rows, uniform in z) and azimuth sectors (columns) of the grid.
N_BANDS = 6
N_SECTORS = 8
N_CELLS = N_BANDS * N_SECTORS

#: Band edges in z = sin(latitude), south to north, and the same edges as latitudes [deg].
Z_EDGES: NDArray[np.float64] = np.linspace(-1.0, 1.0, N_BANDS + 1)
LATITUDE_EDGES_DEG: NDArray[np.float64] = np.degrees(np.arcsin(Z_EDGES))
#: Sector edges in azimuth atan2(y, x) [deg], west (-180) to east (+180).
AZIMUTH_EDGES_DEG: NDArray[np.float64] = np.linspace(-180.0, 180.0, N_SECTORS + 1)

HIT = '#'
PARTIAL = '+'
EMPTY = '.'


def _directions(directions: ArrayLike) -> NDArray[np.float64]:
    """Return ``directions`` as an (N, 3) float array (N may be 0), or raise ValueError."""
    arr = np.asarray(directions, dtype=float)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f'directions must have shape (N, 3), got {arr.shape}')
    finite = np.isfinite(arr).all(axis=1) & np.any(arr != 0.0, axis=1)
    return arr[finite]


def cell_counts(directions: ArrayLike) -> NDArray[np.intp]:
    """Return the number of directions in each cell as a (6, 8) array.

    ``counts[band, sector]``: band 0 is the south band (z/|v| in [-1, -2/3)), band 5 the north
    one; sector 0 spans azimuth [-180, -135) degrees. Directions need not be unit vectors (any
    field vector in any unit); zero and non-finite rows are ignored.
    """
    arr = _directions(directions)
    if arr.shape[0] == 0:
        return np.zeros((N_BANDS, N_SECTORS), dtype=np.intp)
    counts = np.bincount(direction_cells(arr), minlength=N_CELLS)
    return counts.reshape(N_BANDS, N_SECTORS)


def _band_label(band: int) -> str:
    lo, hi = LATITUDE_EDGES_DEG[band], LATITUDE_EDGES_DEG[band + 1]

    def deg(value: float) -> str:
        value = int(round(value))
        return f'{value:+d}' if value else '0'
    return f'lat {deg(lo):>3}..{deg(hi):<3}'


def coverage_map_text(directions: ArrayLike, width: int = 8, min_count: int = 1,
                      legend: bool = True) -> str:
    """Return a text map (6 rows, ``width`` columns) of the sphere cells the directions hit.

    Parameters
    ----------
    directions : (N, 3) array-like
        Field directions or field vectors (any unit: only the direction matters), e.g. the
        calibrated field or the reference field of each sample so far. N may be 0.
    width : int
        Map columns: a positive multiple of 8 (8 or 16 suit a terminal); each of the eight
        45-degree azimuth sectors is drawn ``width // 8`` characters wide.
    min_count : int
        Directions a cell needs to count as covered (``'#'``); cells with fewer but at least one
        show ``'+'``, empty cells ``'.'``. With the default 1 there is no ``'+'``.
    legend : bool
        Prefix each row with its latitude band and append the azimuth axis and a
        ``coverage K/48 cells (P %)`` line (K counts cells with ``min_count`` directions).

    Returns the map as lines joined by newlines (no trailing newline), north band first. The
    cells are those of :func:`magcal_node.calibration.numerics.robust.coverage`, so with
    ``min_count=1`` K/48 equals the ``coverage`` a fit reports for the same directions.
    """
    if not isinstance(width, (int, np.integer)) or width < N_SECTORS or width % N_SECTORS:
        raise ValueError(f'width must be a positive multiple of {N_SECTORS}, got {width!r}')
    if not isinstance(min_count, (int, np.integer)) or min_count < 1:
        raise ValueError(f'min_count must be an integer >= 1, got {min_count!r}')
    counts = cell_counts(directions)
    repeat = int(width) // N_SECTORS
    glyphs = np.where(counts >= min_count, HIT, np.where(counts > 0, PARTIAL, EMPTY))
    lines = []
    for band in range(N_BANDS - 1, -1, -1):
        row = ''.join(g * repeat for g in glyphs[band])
        lines.append(f'{_band_label(band)}  |{row}|' if legend else row)
    if legend:
        covered = int(np.count_nonzero(counts >= min_count))
        pad = ' ' * (len(_band_label(0)) + 3)
        lines.append(f'{pad}-180..+180 deg azimuth')
        lines.append(f'coverage {covered}/{N_CELLS} cells ({100.0 * covered / N_CELLS:.0f} %)')
    return '\n'.join(lines)
