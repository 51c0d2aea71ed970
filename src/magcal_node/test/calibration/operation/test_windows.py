"""Calibrations over time: windows, weighted trends and the drift check (seeded, pure)."""

from __future__ import annotations

import numpy as np
import pytest

from magcal_node.calibration.operation.windows import (drift_check, DRIFT_SIGMA, parse_window,
                                                       split_windows, trend)


def test_parse_window_units():
    assert parse_window('1d') == 86400.0
    assert parse_window('12h') == 43200.0
    assert parse_window('90m') == 5400.0
    assert parse_window('3600s') == parse_window('3600') == 3600.0
    for bad in ('', 'day', '-1d', '0h'):
        with pytest.raises(ValueError):
            parse_window(bad)


def test_split_windows_cuts_every_length_and_merges_a_short_tail():
    t = np.arange(0.0, 2.3 * 86400.0, 10.0)
    ranges = split_windows(t, 86400.0)
    assert [(t[a], t[b - 1]) for a, b in ranges][:1] == [(0.0, 86390.0)]
    # the last 0.3 day is shorter than half a window: it joins the second
    assert len(ranges) == 2 and ranges[-1][1] == len(t)
    assert split_windows(t, None) == [(0, len(t))]
    three = split_windows(np.arange(0.0, 2.6 * 86400.0, 10.0), 86400.0)
    assert len(three) == 3
    assert all(b == c for (_, b), (c, _) in zip(three, three[1:]))


def test_trend_recovers_a_slope_within_its_sigma():
    """Seeded Monte Carlo: the slope's scatter matches its stated sigma."""
    rng = np.random.default_rng(7)
    mid = np.arange(10) * 86400.0
    std = np.linspace(1.0, 3.0, 10)
    pulls = []
    for _ in range(400):
        values = 5.0 + 2e-5 * mid + rng.normal(0.0, std)
        fit = trend('p', mid, values, std)
        pulls.append((fit.slope - 2e-5) / fit.slope_std)
    pulls = np.array(pulls)
    assert abs(np.mean(pulls)) < 0.2
    assert 0.9 < np.std(pulls) < 1.1
    one = trend('p', mid[:1], np.array([3.0]), np.array([0.5]))
    assert np.isnan(one.slope) and one.intercept == 3.0


def test_drift_check_flags_a_step_beyond_the_combined_sigma_only():
    names = ['a', 'b']
    values = np.array([[1.0, 10.0], [1.0 + 3.0, 10.0 + 0.5], [4.0, 10.4]])
    std = np.array([[0.5, 0.2], [0.5, 0.2], [0.5, 0.2]])
    drifts = drift_check(names, values, std)
    assert [(d.name, d.window) for d in drifts] == [('a', 1)]
    assert drifts[0].sigmas == pytest.approx(3.0 / np.sqrt(0.5), rel=1e-12)
    assert 'a changed by 3' in drifts[0].text() and 'window 0 to window 1' in drifts[0].text()
    assert drift_check(names, values, std, threshold=1.0)[-1].name == 'b'


def test_drift_check_leaves_an_unchanged_sensor_alone():
    """Seeded: 30 parameters over 10 windows of pure noise raise (almost) no flag at 4 sigma."""
    rng = np.random.default_rng(11)
    std = rng.uniform(0.5, 2.0, (10, 30))
    values = rng.normal(0.0, std)
    assert len(drift_check([f'p{i}' for i in range(30)], values, std)) <= 1
    assert DRIFT_SIGMA == 4.0
