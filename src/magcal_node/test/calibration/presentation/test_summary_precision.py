"""Every value printed for a person is rounded to the precision its 1-sigma supports."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from magcal_node.calibration import CalibrationData, fit, format_summary
from magcal_node.calibration.presentation.precision import (angle_unit, estimate_parts,
                                                            format_estimate, format_sigma,
                                                            format_value)
from magcal_node.calibration.presentation.summary import derived_values

NOISE = 0.1e-9   # T per axis
FIELD = 50e-6    # T
#: One estimate of a summary line: axis, value, 1-sigma.
ESTIMATE = re.compile(r'(\w+) (-?\d+(?:\.(\d+))?) ± (\d+(?:\.(\d+))?)')


def sensor_data(offset, skew_rad: float = 0.0, rng_seed: int = 0) -> CalibrationData:
    """Return modulus-only data of a sensor with ``offset`` [T] and an xy skew [rad]."""
    rng = np.random.default_rng(rng_seed)
    directions = rng.standard_normal((300, 3))
    reference = FIELD * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    forward = np.array([[1.002, 0.0, 0.0],
                        [0.998 * math.sin(skew_rad), 0.998 * math.cos(skew_rad), 0.0],
                        [0.0, 0.0, 1.0]])
    raw = reference @ forward.T + np.asarray(offset) + NOISE * rng.standard_normal((300, 3))
    return CalibrationData(raw=raw, reference_scalar=np.full(300, FIELD),
                           raw_std=np.full(300, NOISE))


def summary_line(text: str, start: str) -> str:
    lines = [line for line in text.splitlines() if line.startswith(start)]
    assert len(lines) == 1, text
    return lines[0]


def test_sigma_two_digits_value_to_the_same_place():
    assert format_estimate(40000.0213, 0.11) == '40000.02 ± 0.11'
    assert format_estimate(-92.78, 0.021) == '-92.780 ± 0.021'
    assert format_estimate(40123.0, 1234.0, 'nT') == '40100 ± 1200 nT'
    # The carry of rounding moves the place: 0.0996 is 0.10, not 0.100.
    assert format_estimate(1.2345, 0.0996) == '1.23 ± 0.10'
    assert format_estimate(-0.0001, 0.11) == '0.00 ± 0.11'   # no negative zero


def test_small_sigma_keeps_every_digit_it_supports():
    assert format_estimate(12.3456789, 0.000012) == '12.345679 ± 0.000012'
    assert estimate_parts(3.20123456e-7, 1.1e-10, scientific=True) == ('3.2012e-07', '1.1e-10')
    assert format_sigma(0.0123456) == '0.012'


def test_no_finite_sigma_gets_fixed_significant_digits():
    assert format_estimate(40012.34, math.nan) == '40012'
    assert format_estimate(-0.000123456, math.nan) == '-0.00012346'
    assert format_estimate(5.0, 0.0) == '5'
    assert format_estimate(math.nan, 0.1) == 'n/a'
    assert format_value(1234567.8, 3) == '1230000'


def test_large_angles_in_degrees():
    assert angle_unit([12.0, -3500.0]) == (1.0, 'arcsec')
    assert angle_unit([12.0, -7200.0]) == (pytest.approx(1 / 3600), 'deg')


def test_a_40_uT_offset_prints_in_fixed_point_to_its_sigma():
    result = fit(sensor_data([40e-6, -25e-6, 0.3e-6]), method='scalar')
    assert result.success, result.message
    values, std = derived_values(result)
    line = summary_line(format_summary(result), 'offset [nT]:')
    assert 'e+' not in line and '±' in line
    found = ESTIMATE.findall(line)
    assert [axis for axis, *_ in found] == ['x', 'y', 'z']
    for k, (_, value, decimals, sigma, sigma_decimals) in enumerate(found):
        assert len(decimals) == len(sigma_decimals)          # one decimal place for both
        assert len(sigma.replace('.', '').lstrip('0')) == 2  # sigma: 2 significant digits
        assert float(value) == pytest.approx(values[k], abs=float(sigma))
        assert float(sigma) == pytest.approx(std[k], rel=0.05)
    assert abs(float(found[0][1]) - 40000.0) < 1.0


def test_without_covariance_the_offset_has_no_sigma_and_no_exponent():
    result = fit(sensor_data([40e-6, -25e-6, 0.3e-6]), method='scalar')
    result.covariance = None
    line = summary_line(format_summary(result), 'offset [nT]:')
    assert '±' not in line and 'e+' not in line
    x = float(re.search(r'x (-?[\d.]+)', line).group(1))
    assert x == pytest.approx(40000.0, abs=1.0)


def test_a_non_orthogonality_above_a_degree_prints_in_degrees():
    result = fit(sensor_data([300e-9, 0.0, 0.0], skew_rad=math.radians(2.0)), method='scalar')
    assert result.success, result.message
    line = summary_line(format_summary(result), 'non-orthogonality')
    assert '[deg]' in line and 'arcsec' not in line
    xy = ESTIMATE.search(line)
    assert xy.group(1) == 'xy'
    assert float(xy.group(2)) == pytest.approx(2.0, abs=1e-3)


def test_small_angles_stay_in_arcsec():
    result = fit(sensor_data([300e-9, 0.0, 0.0], skew_rad=math.radians(0.1)), method='scalar')
    line = summary_line(format_summary(result), 'non-orthogonality')
    assert '[arcsec]' in line
    assert float(ESTIMATE.search(line).group(2)) == pytest.approx(360.0, abs=0.5)
