"""The site's field: IGRF-14 through ppigrf (offline), site and date parsing, the ambient model."""

from __future__ import annotations

import datetime

from helmholtz_sim.geomagnetic import AmbientField
from magcal_node.field.geomagnetic import (DEFAULT_SITE, igrf_modulus, igrf_ned, parse_date,
                                           parse_site, Site)
import numpy as np
from numpy.testing import assert_allclose
import pytest


def test_igrf_at_brorfelde_is_the_known_danish_field():
    # IGRF-14 at 55.6 N 11.7 E in 2025-2027: |B| ~ 50.4-50.6 uT, dipping 70 deg, declination
    # a few degrees east (the observatory's own values are within IGRF's tens of nT).
    ned = igrf_ned(DEFAULT_SITE, datetime.date(2026, 12, 14))
    modulus = np.linalg.norm(ned)
    assert 50.0e-6 < modulus < 51.0e-6
    inclination = np.degrees(np.arctan2(ned[2], np.hypot(ned[0], ned[1])))
    declination = np.degrees(np.arctan2(ned[1], ned[0]))
    assert 69.0 < inclination < 72.0
    assert 2.0 < declination < 8.0
    assert igrf_modulus(DEFAULT_SITE, datetime.date(2026, 12, 14)) == pytest.approx(modulus)


def test_igrf_varies_over_the_globe_and_slowly_in_time():
    equator = igrf_modulus(Site(0.0, 0.0, 0.0), datetime.date(2026, 1, 1))
    pole = igrf_modulus(Site(-75.0, 135.0, 0.0), datetime.date(2026, 1, 1))
    assert equator < 35e-6 < 60e-6 < pole
    a = igrf_ned(DEFAULT_SITE, datetime.date(2026, 1, 1))
    b = igrf_ned(DEFAULT_SITE, datetime.date(2027, 1, 1))
    assert 1e-9 < np.linalg.norm(b - a) < 200e-9          # secular variation, tens of nT/yr
    high = igrf_modulus(Site(DEFAULT_SITE.latitude_deg, DEFAULT_SITE.longitude_deg, 10_000.0),
                        datetime.date(2026, 1, 1))
    assert high < igrf_modulus(DEFAULT_SITE, datetime.date(2026, 1, 1))


def test_site_and_date_parsing():
    assert parse_site('55.6, 11.7') == Site(55.6, 11.7, 0.0)
    assert parse_site('-33.9,18.4,42') == Site(-33.9, 18.4, 42.0)
    assert parse_date('2026-12-14') == datetime.date(2026, 12, 14)
    for bad in ('55.6', 'a,b', '1,2,3,4', '95,0'):
        with pytest.raises(ValueError):
            parse_site(bad)
    for bad in ('14.12.2026', '2031-01-01', ''):
        with pytest.raises(ValueError):
            parse_date(bad)


def test_ambient_field_adds_crust_and_a_diurnal_sinusoid():
    ambient = AmbientField(main_T=(17e-6, 1e-6, 47e-6), crustal_T=(100e-9, 0.0, -50e-9),
                           diurnal_amplitude_T=(20e-9, 10e-9, 0.0), diurnal_period_s=100.0,
                           time_of_day_s=0.0)
    assert_allclose(ambient.static_T, [17.1e-6, 1e-6, 46.95e-6])
    assert_allclose(ambient.at(0.0), ambient.static_T)
    assert_allclose(ambient.at(25.0) - ambient.static_T, [20e-9, 10e-9, 0.0], atol=1e-18)
    both = ambient.at(np.array([25.0, 75.0]))
    assert both.shape == (2, 3)
    assert_allclose(both[1] - ambient.static_T, [-20e-9, -10e-9, 0.0], atol=1e-18)
