"""``magcal session --scenario drone``: a flight calibrated in operation, then its bag offline.

The drone (helmholtz_sim) flies with a hard-iron MEMS compass mounted 45 deg off its body
axes, a battery current whose stray field reaches the compass late, and an AHRS with noise
and a slow bias; ``magcal calibrate --attitude --current`` calibrates it live. Its truth is
the drone's ``drone_truth.yaml``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import yaml

from magcal_node.cli import main
from magcal_node.cli.session_drone import (ATTITUDE_STD_DEG, calibrate_command,
                                           FIELD_MODEL_STD_T, recorded_topics)

#: Agreement asked of the live and the offline coefficients (relative to the largest entry).
SAME = 1e-9
#: The flight: a seed and a date, so the site's IGRF field is the same in every run.
FLIGHT = ['--rng-seed', '3', '--date', '2026-12-01']


@pytest.mark.parametrize('extra, words', [
    (['--duration', '5'], '--duration must be 10..3600 s, got 5'),
    (['--field', '50uT'], 'calibrates against --field igrf at the GPS fix'),
    (['--site', '91,0'], 'latitude must be in -90..90 deg'),
    (['--report', 'r'], '--report does not belong to --scenario drone'),
    (['--coil-config', 'c.yaml'], '--coil-config does not belong to --scenario drone'),
    (['--reference-certificate', 'c.yaml'], '--reference-certificate belongs to --scenario'),
])
def test_bad_drone_options_are_one_line_errors_before_any_node_starts(extra, words, capsys):
    assert main(['session', '--scenario', 'drone', *extra]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith('magcal session: error: ') and words in err, err
    assert '\n' not in err


def test_calibrate_runs_in_operation_against_the_drone_topics_with_its_error_budget(tmp_path):
    from magcal_node.geomagnetic import parse_date, parse_site

    args = argparse.Namespace(site_value=parse_site('48.1,11.6,520'),
                              date_value=parse_date('2026-06-01'), out=tmp_path / 'c.yaml')
    command = calibrate_command(args, tmp_path)
    assert command[:4] == [sys.executable, '-m', 'magcal_node.cli', 'calibrate']
    text = ' '.join(command[4:])
    for words in ('--topic /imu/mag', '--attitude /imu/data', '--current /battery_state',
                  '--position /gps/fix', '--site 48.1,11.6,520.0', '--date 2026-06-01',
                  '--until-stopped', '--reliable', '--json'):
        assert words in text, words
    assert '--field' not in command
    # the drone's AHRS error (noise and bias, rms over the axes) and what IGRF leaves out
    # of its site's field (crustal field and diurnal variation, rms per component)
    assert f'--attitude-std {ATTITUDE_STD_DEG!r}' in text and 0.1 < ATTITUDE_STD_DEG < 0.3
    assert 100e-9 < FIELD_MODEL_STD_T < 200e-9
    assert set(recorded_topics()) >= {'/imu/mag', '/imu/data', '/battery_state', '/gps/fix',
                                      '/magcal_calibrate/calibration'}


def _offline(bag: pathlib.Path, out: pathlib.Path) -> dict:
    """Fit the session's bag as the live calibration did; return the JSON."""
    proc = subprocess.run(
        [sys.executable, '-m', 'magcal_node.cli', 'fit', str(bag), '--topic', '/imu/mag',
         '--attitude', '/imu/data', '--current', '/battery_state', '--position', '/gps/fix',
         '--attitude-std', repr(ATTITUDE_STD_DEG),
         '--field-model-std', repr(FIELD_MODEL_STD_T * 1e9), '--date', '2026-12-01',
         '--json'], capture_output=True, text=True, timeout=300, cwd=out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _within(result: dict, name: str, truth: float, sigmas: float = 4.0) -> None:
    value, std, bound = (result[key][name] for key in ('parameters', 'std', 'crlb'))
    assert abs(value - truth) < sigmas * std, (name, value, truth, std)
    assert std <= 1.5 * bound, (name, std, bound)


@pytest.mark.ros
@pytest.mark.slow
def test_the_drone_session_calibrates_in_operation_to_its_truth_and_its_bag_fits_offline(
        tmp_path):
    bag = tmp_path / 'flight'
    logs = tmp_path / 'logs'
    proc = subprocess.run(
        [sys.executable, '-m', 'magcal_node.cli', 'session', '--scenario', 'drone', *FLIGHT,
         '--record', str(bag), '--json', '--out', str(tmp_path / 'cal.yaml'),
         '--domain-id', os.environ['ROS_DOMAIN_ID'], '--log-dir', str(logs)],
        capture_output=True, text=True, timeout=300, cwd=tmp_path)
    drone_log = (logs / 'drone.log').read_text()
    assert 'flight complete: 9000 readings in 90 s of sim time' in drone_log, proc.stderr
    assert proc.returncode == 0, proc.stderr[-3000:]
    live = json.loads(proc.stdout.strip().splitlines()[-1])
    truth = yaml.safe_load((logs / 'drone_truth.yaml').read_text())
    assert live['success'] is True and live['method'] == 'attitude'
    # every reading of the flight went into the live fit
    assert live['n_samples'] + live['n_rejected'] + live['n_dropped'] >= 0.99 * 9000

    # the 12 parameters (M = A^-1 and b) within 4 sigma of the truth, sigma at the bound
    matrix = np.array(truth['matrix'])
    for i, a in enumerate('xyz'):
        _within(live, f'b_{a}', truth['offset_T'][i])
        for j, b in enumerate('xyz'):
            _within(live, f'M_{a}{b}', matrix[i, j])
    # the stray field of the battery current, and its delay
    term = truth['interference'][0]
    name = term['name']
    for i, a in enumerate('xyz'):
        _within(live, f'c_{name}_{a}', term['coefficient'][i])
    _within(live, f'tau_{name}', term['delay_s'])
    # the mounting named, 45 deg to the left in FLU (ArduPilot's and PX4's YAW_315), with
    # a confidence ratio that says the next standard orientation is far worse
    mounting = live['mounting']
    assert (mounting['name'], mounting['ardupilot_orient'], mounting['px4_rot']) == (
        truth['mounting']['name'], truth['mounting']['ardupilot_orient'],
        truth['mounting']['px4_rot'])
    assert mounting['confidence_ratio'] > 2.0
    assert abs(mounting['angle_off_deg'] - truth['mounting']['angle_off_deg']) < 0.5

    # the bag holds what the live fit held: offline, the same coefficients to 1e-9
    offline = _offline(bag, tmp_path)
    names = list(live['parameters'])
    assert list(offline['parameters']) == names
    a = np.array([live['parameters'][n] for n in names])
    b = np.array([offline['parameters'][n] for n in names])
    scale = np.array([max(abs(live['std'][n]), 1e-300) for n in names])
    assert np.max(np.abs(a - b) / np.abs(a).clip(min=scale)) < SAME, (
        names[int(np.argmax(np.abs(a - b) / np.abs(a).clip(min=scale)))])
    assert offline['n_samples'] == live['n_samples']
