"""End to end: ``magcal session --scenario orbit``, live over ROS, its bag, and the drift check.

The session runs the ``orbit`` node and fits what its collector took off the wire. The test
rebuilds the same spacecraft from the pure modules (same parameters, noise keyed by reading),
so it knows every parameter's truth, the Cramér-Rao bound of the design (from the pure fit of
the same readings) and the error the scenario put into the vector fit's reference. Done when
(issue 29): every parameter within 4 sigma, sigma within 1.5 times its bound, the scalar
residual at the noise floor, the vector residual at the model-error floor; a drift injected on
day two is flagged and the trend recovers it; the bag fits offline to the live result (1e-9).
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess

from helmholtz_sim.orbit_scenario import build_spacecraft, defaults
import numpy as np
import pytest

from magcal_node.calibration.operation.orbit import fit_orbit_window
from magcal_node.cli import main
from test_orbit_fit import CHANNELS, scalar_noise, truth_of, vector_error

REPO = pathlib.Path(__file__).resolve().parents[1]


def session(tmp: pathlib.Path, *extra: str, timeout: float = 400.0):
    """Run ``magcal session --scenario orbit --json``; return the process result."""
    return subprocess.run(
        [str(REPO / 'magcal'), 'session', '--scenario', 'orbit', '--json',
         '--out', str(tmp / 'orbit.yaml'), '--domain-id', os.environ['ROS_DOMAIN_ID'],
         '--log-dir', str(tmp / 'logs'), *extra],
        capture_output=True, text=True, timeout=timeout, cwd=tmp)


@pytest.mark.parametrize('extra, words', [
    (['--days', '0'], '--days must be 0.01..30'),
    (['--window', '2x'], '--window'),
    (['--orbit-param', 'nope=1'], 'unknown orbit parameter'),
    (['--orbit-param', 'days'], 'expected NAME=VALUE'),
    (['--tle', 'missing.tle'], 'no such file'),
    (['--bag', 'missing_bag'], 'no such bag'),
    (['--days', '10'], 'give a --timeout above 1600 s'),
    (['--replay'], '--replay plays a --bag'),
])
def test_bad_orbit_options_are_one_line_errors_before_any_node_starts(extra, words, capsys,
                                                                      tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(['session', '--scenario', 'orbit', *extra]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith('magcal session: error: ') and words in err
    assert '\n' not in err


def test_orbit_options_belong_to_the_orbit_scenario(capsys):
    assert main(['session', '--days', '2']) == 1
    assert 'belong to --scenario orbit' in capsys.readouterr().err


def test_a_bag_of_another_session_is_a_one_line_error(capsys):
    """The Ørsted platform's bag has no star camera: not an orbit session."""
    bag = REPO / 'bags' / 'orsted_scalar'
    assert main(['session', '--scenario', 'orbit', '--bag', str(bag), '--json']) == 1
    err = capsys.readouterr().err.strip()
    assert 'not an orbit session' in err and '\n' not in err


def check_done_when(result: dict, days: float, **overrides) -> None:
    """Assert the issue's Done-when on the session's (single-window) result."""
    craft = build_spacecraft(defaults(days=days, **overrides))
    r = craft.readings_between(0, craft.readings)
    from magcal_node.calibration.operation.orbit import OrbitData

    data = OrbitData(r.time, r.raw, r.scalar, r.attitude, r.field_model, r.temperature_sensor,
                     r.temperature_electronics, r.current, CHANNELS)
    design = fit_orbit_window(data)
    (window,) = result['windows']
    names = result['names']
    assert names == design.names
    assert window['readings'] == craft.readings
    values = np.array([window['parameters'][n] for n in names])
    std = np.array([window['std'][n] for n in names])
    truth = truth_of(craft, window['reference_time_s'])
    z = (values - truth) / std
    assert np.all(np.abs(z) < 4.0), dict(zip(names, np.round(z, 2)))
    error = vector_error(craft, r)
    bound = np.concatenate([design.scalar.bound_std(scalar_noise(craft)),
                            design.vector.bound_std(error)])
    ratio = std / bound
    assert np.all(ratio < 1.5) and np.all(ratio > 0.5), dict(zip(names, ratio.round(2)))
    assert abs(window['scalar_residual_rms_T'] / scalar_noise(craft) - 1.0) < 0.03
    floor = np.sqrt(np.mean(error ** 2, axis=0))
    assert np.all(np.abs(np.array(window['vector_residual_rms_T']) / floor - 1.0) < 0.03)


@pytest.mark.ros
def test_a_short_orbit_session_recovers_its_truth_and_its_bag_fits_to_the_live_result(tmp_path):
    """0.1 day (8640 readings): the Done-when at this length; record, then fit the bag."""
    bag = tmp_path / 'orbit_bag'
    out = session(tmp_path, '--days', '0.1', '--record', str(bag))
    assert out.returncode == 0, out.stderr[-3000:]
    live = json.loads(out.stdout)
    check_done_when(live, 0.1)
    assert live['counts']['readings_left_out'] == 0 and live['warnings'] == []
    offline = subprocess.run(
        [str(REPO / 'magcal'), 'session', '--scenario', 'orbit', '--bag', str(bag), '--json',
         '--out', str(tmp_path / 'offline.yaml')], capture_output=True, text=True,
        timeout=120, cwd=tmp_path)
    assert offline.returncode == 0, offline.stderr[-2000:]
    replayed = json.loads(offline.stdout)
    a = np.array(list(live['windows'][0]['parameters'].values()))
    b = np.array(list(replayed['windows'][0]['parameters'].values()))
    sa = np.array(list(live['windows'][0]['std'].values()))
    assert np.all(np.abs(a - b) <= 1e-9 * np.abs(a) + 1e-9 * sa)
    assert replayed['counts'] == live['counts']


@pytest.mark.ros
@pytest.mark.slow
def test_one_simulated_day_recovers_every_parameter_at_its_bound(tmp_path):
    out = session(tmp_path, '--days', '1', '--report', str(tmp_path / 'report'))
    assert out.returncode == 0, out.stderr[-3000:]
    check_done_when(json.loads(out.stdout), 1.0)
    assert (tmp_path / 'report' / 'parameters_over_time.png').stat().st_size > 10_000


@pytest.mark.ros
@pytest.mark.slow
def test_a_drift_injected_on_day_two_is_flagged_and_the_trend_recovers_it(tmp_path):
    rate = 5e-9 / 86400.0                     # the x offset drifts 5 nT a day more
    out = session(tmp_path, '--days', '2', '--window', '1d', '--timeout', '1200',
                  '--orbit-param', 'drift_start_s=86400.0',
                  '--orbit-param', f'drift_offset_T_per_s=[{rate!r}, 0.0, 0.0]',
                  timeout=1300.0)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout)
    assert len(result['windows']) == 2
    flagged = {d['name'] for d in result['drifts']}
    assert flagged == {'bt_1'}, result['warnings']
    assert all(code == 'parameter_drift' for code in result['warning_codes'])
    craft = build_spacecraft(defaults(days=2.0))
    base = craft.sensor.offset_drift_T_per_s[0]
    first, second = (w['parameters']['bt_1'] for w in result['windows'])
    s1, s2 = (w['std']['bt_1'] for w in result['windows'])
    assert abs(first - base) < 4 * s1 and abs(second - (base + rate)) < 4 * s2
    mids = np.array([0.5 * (w['start_s'] + w['stop_s']) for w in result['windows']])
    t = mids - craft.start_unix_s
    true_b0 = craft.sensor.offset_T[0] + base * t + rate * np.maximum(t - 86400.0, 0.0)
    expected = (true_b0[1] - true_b0[0]) / (mids[1] - mids[0])
    (b0_trend,) = [tr for tr in result['trends'] if tr['name'] == 'b0_1']
    assert abs(b0_trend['slope_per_s'] - expected) < 4 * b0_trend['slope_std']


@pytest.mark.parametrize('command', [['session', '--scenario', 'orbit', '--bag'], ['fit']],
                         ids=['session-bag', 'fit'])
def test_the_recorded_orbit_bag_fits_offline_to_its_live_result_and_truth(tmp_path, command):
    """bags/orbit_short (0.1 day, recorded by the session's collector): no ROS needed.

    ``magcal fit BAG`` knows an orbit session's bag, as it knows the other sessions' bags.
    """
    stored = json.loads((REPO / 'bags' / 'orbit_short.json').read_text())['live_result']
    offline = subprocess.run(
        [str(REPO / 'magcal'), *command,
         str(REPO / 'bags' / 'orbit_short'), '--json', '--out', str(tmp_path / 'o.yaml')],
        capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert offline.returncode == 0, offline.stderr[-2000:]
    result = json.loads(offline.stdout)
    live, again = stored['windows'][0], result['windows'][0]
    for name in stored['names']:
        assert abs(again['parameters'][name] - live['parameters'][name]) <= (
            1e-9 * abs(live['parameters'][name]) + 1e-9 * live['std'][name]), name
    assert result['counts'] == stored['counts']
    check_done_when(result, 0.1)


@pytest.mark.ros
@pytest.mark.parametrize('replay', ['session', 'replay'])
def test_the_recorded_orbit_bag_replayed_over_dds_fits_to_its_live_result(tmp_path, replay):
    """``--bag orbit_short --replay``: every message through DDS into the collector, then fit.

    ``magcal replay BAG`` does the same on the caller's domain.
    """
    stored = json.loads((REPO / 'bags' / 'orbit_short.json').read_text())['live_result']
    bag = str(REPO / 'bags' / 'orbit_short')
    command = (['session', '--scenario', 'orbit', '--bag', bag, '--replay', '--json', '--out',
                str(tmp_path / 'r.yaml'), '--domain-id', os.environ['ROS_DOMAIN_ID']]
               if replay == 'session' else ['replay', bag, '--json'])
    out = subprocess.run(
        [str(REPO / 'magcal'), *command],
        capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout)
    live, again = stored['windows'][0], result['windows'][0]
    for name in stored['names']:
        assert abs(again['parameters'][name] - live['parameters'][name]) <= (
            1e-9 * abs(live['parameters'][name]) + 1e-9 * live['std'][name]), name
    assert result['counts'] == stored['counts']
