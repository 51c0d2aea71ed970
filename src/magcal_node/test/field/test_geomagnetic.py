"""The vectorised IGRF in ENU (``igrf_enu``) against the site function and its range checks."""

from __future__ import annotations

import datetime

import numpy as np
from numpy.testing import assert_allclose
import pytest

from magcal_node.field.geomagnetic import igrf_enu, igrf_ned, IGRF_GRID_DEG, Site

DATE = datetime.date(2025, 6, 1)


def test_enu_is_east_north_up_of_the_site_field_at_each_position():
    rng = np.random.default_rng(5)
    lat = rng.uniform(-80, 80, 6)
    lon = rng.uniform(-180, 180, 6)
    alt = rng.uniform(0, 3000, 6)
    field = igrf_enu(lat, lon, alt, DATE)
    assert field.shape == (6, 3)
    for i in range(6):
        north, east, down = igrf_ned(Site(lat[i], lon[i], alt[i]), DATE)
        assert_allclose(field[i], [east, north, -down], rtol=1e-12, atol=1e-15)


def test_one_evaluation_per_grid_cell_within_a_tenth_of_a_nanotesla():
    lat = 47.3977 + np.linspace(0.0, 0.4 * IGRF_GRID_DEG, 50)
    lon = np.full(50, 8.5456)
    field = igrf_enu(lat, lon, np.full(50, 488.0), DATE)
    cells = np.unique(np.round(lat / IGRF_GRID_DEG))
    assert len(np.unique(field, axis=0)) == len(cells)
    exact = igrf_ned(Site(lat[-1], lon[-1], 488.0), DATE)
    assert np.max(np.abs(field[-1] - [exact[1], exact[0], -exact[2]])) < 1e-10


@pytest.mark.parametrize('lat, lon, alt, message', [
    (95.0, 0.0, 0.0, "latitude 95 deg (position 1) is outside IGRF's range -90..90 deg"),
    (np.nan, 0.0, 0.0, "latitude nan deg (position 1) is outside IGRF's range"),
    (10.0, 400.0, 0.0, "longitude 400 deg (position 1) is outside IGRF's range -180..360"),
    (10.0, 0.0, 2e6, "altitude 2e+06 m (position 1) is outside IGRF's range -1000..1e+06 m"),
])
def test_position_outside_igrfs_range_is_named(lat, lon, alt, message):
    with pytest.raises(ValueError, match=message.replace('(', r'\(').replace(')', r'\)')
                       .replace('+', r'\+')):
        igrf_enu([0.0, lat], [0.0, lon], [0.0, alt], DATE)


def test_date_outside_igrf():
    with pytest.raises(ValueError, match='IGRF-14 covers 1900-2030, not 2031-01-01'):
        igrf_enu(0.0, 0.0, 0.0, datetime.date(2031, 1, 1))
