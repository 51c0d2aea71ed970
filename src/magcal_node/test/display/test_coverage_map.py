"""The terminal coverage map: the library's 48 cells drawn as 6 rows of glyphs."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
try:
    import magcal_node  # noqa: F401
except ImportError:  # a source checkout without the workspace installed
    sys.path.insert(0, _PACKAGE_ROOT)

from magcal_node.calibration.numerics.robust import coverage, direction_cells  # noqa: E402
from magcal_node.display.coverage_map import cell_counts, coverage_map_text  # noqa: E402
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from sphere_lattice import fibonacci  # noqa: E402 - the test tree's, beside conftest.py


def _rows(text):
    """Return the map rows (between the bars) of a map with a legend."""
    return [line.split('|')[1] for line in text.splitlines() if '|' in line]


def test_cell_counts_are_the_library_cells():
    d = fibonacci(500) * 48e-6          # any scale: only the direction counts
    counts = cell_counts(d)
    assert counts.shape == (6, 8) and counts.sum() == 500
    assert np.array_equal(counts.ravel(), np.bincount(direction_cells(d), minlength=48))


def test_cell_counts_ignore_zero_and_non_finite_rows():
    d = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [np.nan, 1.0, 0.0]])
    assert cell_counts(d).sum() == 1
    assert cell_counts(np.zeros((0, 3))).sum() == 0


def test_empty_map():
    text = coverage_map_text(np.zeros((0, 3)))
    assert _rows(text) == ['.' * 8] * 6
    assert text.splitlines()[-1] == 'coverage 0/48 cells (0 %)'
    assert not text.endswith('\n')


def test_full_sphere_matches_the_fit_coverage():
    d = fibonacci(2000)
    text = coverage_map_text(d)
    assert _rows(text) == ['#' * 8] * 6
    assert text.splitlines()[-1] == f'coverage 48/48 cells ({100 * coverage(d):.0f} %)'


def test_north_is_on_top_and_azimuth_runs_west_to_east():
    d = fibonacci(2000)
    north = coverage_map_text(d[d[:, 2] > 0], legend=False).splitlines()
    assert north == ['#' * 8] * 3 + ['.' * 8] * 3
    # +x: z = 0 is the lowest northern band (third row), azimuth 0 the fifth sector
    one = coverage_map_text([[1.0, 0.0, 0.0]], legend=False).splitlines()
    assert one[2] == '....#...'
    assert all(set(row) == {'.'} for i, row in enumerate(one) if i != 2)
    # -y (azimuth -90 deg) lies in the third sector, +z in the top row
    assert coverage_map_text([[0.0, -1.0, -0.1]], legend=False).splitlines()[3] == '..#.....'
    assert coverage_map_text([[0.1, 0.05, 1.0]], legend=False).splitlines()[0] == '....#...'


def test_partial_cells_with_min_count():
    d = np.array([[1.0, 0.0, 0.0]] * 3 + [[-1.0, 0.01, 0.0]])
    rows = coverage_map_text(d, min_count=2, legend=False).splitlines()
    assert rows[2] == '....#..+'   # 3 along +x: covered; 1 near -x: partial
    text = coverage_map_text(d, min_count=2)
    assert text.splitlines()[-1] == 'coverage 1/48 cells (2 %)'


def test_width_16_doubles_each_cell():
    d = fibonacci(300)
    d = d[d[:, 0] > 0]
    narrow = coverage_map_text(d, legend=False).splitlines()
    wide = coverage_map_text(d, width=16, legend=False).splitlines()
    assert wide == [''.join(c * 2 for c in row) for row in narrow]
    assert all(len(row) == 16 for row in wide)


def test_legend_labels_the_bands():
    lines = coverage_map_text(fibonacci(100)).splitlines()
    assert len(lines) == 8
    assert lines[0].startswith('lat +42..+90') and lines[5].startswith('lat -90..-42')
    assert 'azimuth' in lines[6]


@pytest.mark.parametrize('width', [0, 4, 12, 8.0])
def test_bad_width_is_refused(width):
    with pytest.raises(ValueError, match='multiple of 8'):
        coverage_map_text(fibonacci(10), width=width)


def test_bad_shape_and_min_count_are_refused():
    with pytest.raises(ValueError, match='shape'):
        coverage_map_text(np.ones((4, 2)))
    with pytest.raises(ValueError, match='min_count'):
        coverage_map_text(fibonacci(10), min_count=0)
