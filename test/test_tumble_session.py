"""``magcal session --scenario tumble``: the robot alone on a private domain, then calibrate."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

from helmholtz_sim.session.tumble import calibrate_command
import numpy as np
import pytest

from magcal_node.cli import main

HARD_IRON = (pathlib.Path(__file__).resolve().parents[1] / 'src' / 'magcal_node' / 'config'
             / 'sensor_mems_hard_iron.yaml')


@pytest.mark.parametrize('extra, words', [
    (['--duration', '0'], '--duration must be 1..3600 s, got 0'),
    (['--field', '50uT'], 'calibrates against --field igrf at --site'),
    (['--site', '91,0'], 'latitude must be in -90..90 deg'),
    (['--record', 'x.bag'], '--record does not belong to --scenario tumble'),
])
def test_bad_tumble_options_are_one_line_errors_before_any_node_starts(extra, words, capsys):
    assert main(['session', '--scenario', 'tumble', *extra]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith('magcal session: error: ') and words in err
    assert '\n' not in err


def test_duration_belongs_to_the_tumble_scenario(capsys):
    assert main(['session', '--duration', '10']) == 1
    assert '--duration belongs to --scenario tumble' in capsys.readouterr().err


def test_calibrate_runs_against_the_robot_on_the_site_with_igrf(tmp_path):
    import argparse

    from magcal_node.field.geomagnetic import parse_date, parse_site

    args = argparse.Namespace(site_value=parse_site('48.1,11.6,520'),
                              date_value=parse_date('2026-06-01'), out=tmp_path / 'c.yaml',
                              json=True)
    command = calibrate_command(args)
    assert command[:4] == [sys.executable, '-m', 'magcal_node.cli', 'calibrate']
    text = ' '.join(command[4:])
    assert ('--topic /imu/mag --field igrf --site 48.1,11.6,520.0' in text
            and '--json' in text and '--date 2026-06-01' in text)


def test_a_session_on_a_terminal_shows_what_calibrate_shows_a_user(tmp_path):
    # Without --json the session's calibrate prints its human summary and draws its live map
    # (it draws it where its stderr is a terminal, which it is only without --json).
    import argparse

    from magcal_node.field.geomagnetic import parse_site

    args = argparse.Namespace(site_value=parse_site('48.1,11.6,520'), date_value=None,
                              out=tmp_path / 'c.yaml', json=False)
    assert '--json' not in calibrate_command(args)


@pytest.mark.ros
def test_the_tumble_session_recovers_a_hard_iron_at_the_noise(tmp_path):
    out = subprocess.run(
        [sys.executable, '-m', 'magcal_node.cli', 'session', '--scenario', 'tumble', '--json',
         '--sensor-config', str(HARD_IRON), '--rng-seed', '4', '--duration', '20',
         '--out', str(tmp_path / 'cal.yaml'), '--domain-id', os.environ['ROS_DOMAIN_ID'],
         '--log-dir', str(tmp_path / 'logs')],
        capture_output=True, text=True, timeout=120, cwd=tmp_path)
    log = (tmp_path / 'logs' / 'tumbling_robot.log').read_text()
    assert 'tumble complete: 2000 readings in 20 s of sim time' in log, out.stderr
    assert 'truth: calibrated = M (raw - b), b = 32000.000 -24000.000 38000.000 nT' in log
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result['success'] is True
    # The hard iron recovered: every offset within 4 sigma of the robot's truth.
    truth = np.array([32000.0, -24000.0, 38000.0]) * 1e-9
    std = np.array([result['std'][f'b_{axis}'] for axis in 'xyz'])
    assert np.all(np.abs(np.array(result['offset_T']) - truth) < 4.0 * std), (
        result['offset_T'], std)
    # The modulus residual at the noise: its rms over the noise floor, within three
    # times the sampling spread of an rms of n samples, 1/sqrt(2n).
    spread = 1.0 / np.sqrt(2.0 * result['n_samples'])
    assert abs(result['residual_rms_T'] / result['noise_floor_T'] - 1.0) < 3.0 * spread, (
        result['residual_rms_T'], result['noise_floor_T'])


@pytest.mark.ros
def test_the_default_tumble_session_calibrates(tmp_path):
    # Its wall time (the issue asks under 60 s) is measured by make bench, not asserted here.
    out = subprocess.run(
        [sys.executable, '-m', 'magcal_node.cli', 'session', '--scenario', 'tumble',
         '--out', str(tmp_path / 'cal.yaml'), '--domain-id', os.environ['ROS_DOMAIN_ID'],
         '--log-dir', str(tmp_path / 'logs')],
        capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / 'cal.yaml').exists()
    # Without --json, the human summary of magcal calibrate, not a JSON blob.
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith('calibration success: model linear12'), out.stdout
    assert any(line.startswith('offset [nT]: x ') for line in lines), out.stdout
    assert not any(line.lstrip().startswith('{') for line in lines), out.stdout
