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

from helmholtz_sim.session.drone import (ATTITUDE_STD_DEG, bias_arguments, calibrate_command,
                                         error_budget, FIELD_MODEL_STD_T, recorded_topics)
import numpy as np
import pytest
import yaml

from magcal_node.cli import main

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
    from magcal_node.field.geomagnetic import parse_date, parse_site

    args = argparse.Namespace(site_value=parse_site('48.1,11.6,520'),
                              date_value=parse_date('2026-06-01'), out=tmp_path / 'c.yaml',
                              exact_reference=False, json=False)
    assert '--json' not in calibrate_command(args, tmp_path)   # a person reads its summary
    args.json = True
    command = calibrate_command(args, tmp_path)
    assert command[:4] == [sys.executable, '-m', 'magcal_node.cli', 'calibrate']
    text = ' '.join(command[4:])
    for words in ('--topic /imu/mag', '--attitude /imu/data', '--current /battery_state',
                  '--position /gps/fix', '--site 48.1,11.6,520.0', '--date 2026-06-01',
                  '--until-stopped', '--reliable', '--json'):
        assert words in text, words
    assert '--field' not in command
    # the drone's AHRS noise (rms over the axes), its slow bias per world axis with its time
    # constant, and what IGRF leaves out of its site's field (crustal field and diurnal
    # variation, rms per component)
    assert f'--attitude-std {ATTITUDE_STD_DEG!r}' in text and 0.02 < ATTITUDE_STD_DEG < 0.1
    assert '--attitude-bias-std 0.1,0.1,0.2 --attitude-bias-time 30.0' in text
    assert 100e-9 < FIELD_MODEL_STD_T < 200e-9
    assert set(recorded_topics()) >= {'/imu/mag', '/imu/data', '/battery_state', '/gps/fix',
                                      '/magcal_calibrate/calibration'}
    # an exact reference: the AHRS's noise alone, no bias, no field model error
    args.exact_reference = True
    text = ' '.join(calibrate_command(args, tmp_path))
    attitude, field = error_budget(exact=True)
    assert f'--attitude-std {attitude!r}' in text and '--field-model-std 0.0' in text
    assert '--attitude-bias-std 0.0,0.0,0.0' in text
    assert attitude == ATTITUDE_STD_DEG and field == 0.0


def test_the_drone_is_its_seed_and_its_date_stamped_from_the_date_s_ten_o_clock(tmp_path):
    import datetime

    from helmholtz_sim.session.drone import drone_parameters
    from magcal_node.field.geomagnetic import parse_date, parse_site

    args = argparse.Namespace(site_value=parse_site('48.1,11.6,520'),
                              date_value=parse_date('2026-06-01'), sensor_config='s.yaml',
                              rng_seed=5, duration=90.0, speed=4.0, record=None,
                              exact_reference=False)
    params = drone_parameters(args, tmp_path)
    # wall-clock stamps the same in every run of the date (the noise is keyed by sim time),
    # at the diurnal variation's phase (10:00 UTC)
    assert params['start_time_s'] == datetime.datetime(
        2026, 6, 1, 10, tzinfo=datetime.timezone.utc).timestamp()
    assert (params['rng_seed'], params['sensor_rng_seed'], params['date']) == (
        5, 6, '2026-06-01')
    assert params['reliable'] is True and params['wait_for_subscribers'] == 1
    assert set(params['wait_topics']) == {'imu/mag', 'imu/data', 'battery_state', 'gps/fix'}
    assert 'crustal_field_T' not in params        # the site's own, unless --exact-reference
    args.exact_reference, args.record = True, tmp_path / 'bag'
    params = drone_parameters(args, tmp_path)
    assert params['crustal_field_T'] == params['ahrs_bias_deg'] == [0.0, 0.0, 0.0]
    assert params['wait_for_subscribers'] == 2     # the calibration and the recorder


def test_exact_reference_belongs_to_the_drone(capsys):
    assert main(['session', '--scenario', 'tumble', '--exact-reference']) == 1
    assert '--exact-reference belongs to --scenario drone' in capsys.readouterr().err


def _offline(bag: pathlib.Path, out: pathlib.Path) -> dict:
    """Fit the session's bag as the live calibration did; return the JSON."""
    proc = subprocess.run(
        [sys.executable, '-m', 'magcal_node.cli', 'fit', str(bag), '--topic', '/imu/mag',
         '--attitude', '/imu/data', '--current', '/battery_state', '--position', '/gps/fix',
         '--attitude-std', repr(ATTITUDE_STD_DEG),
         '--field-model-std', repr(FIELD_MODEL_STD_T * 1e9), *bias_arguments(),
         '--date', FLIGHT[-1],
         '--json'], capture_output=True, text=True, timeout=300, cwd=out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _within(result: dict, name: str, truth: float, sigmas: float = 4.0) -> list[str]:
    """Return what is wrong with parameter ``name`` of ``result`` against ``truth`` ([]: ok).

    Within ``sigmas`` of its std of the truth, and its std within 1.5 times the bound (the
    Cramer-Rao bound the result states, ``crlb``) either way.
    """
    value, std, bound = (result[key][name] for key in ('parameters', 'std', 'crlb'))
    wrong = []
    if not abs(value - truth) < sigmas * std:
        wrong.append(f'{name}: {(value - truth) / std:+.1f} sigma off the truth')
    if not bound / 1.5 <= std <= 1.5 * bound:
        wrong.append(f'{name}: std {std:.3g} is {std / bound:.2f} times the bound')
    return wrong


def _session(tmp_path: pathlib.Path, *options: str) -> dict:
    """Run a drone session, recorded; return its paths, JSON and truth."""
    bag = tmp_path / 'flight'
    logs = tmp_path / 'logs'
    proc = subprocess.run(
        [sys.executable, '-m', 'magcal_node.cli', 'session', '--scenario', 'drone', *FLIGHT,
         *options, '--record', str(bag), '--json', '--out', str(tmp_path / 'cal.yaml'),
         '--domain-id', os.environ['ROS_DOMAIN_ID'], '--log-dir', str(logs)],
        capture_output=True, text=True, timeout=300, cwd=tmp_path)
    lines = proc.stdout.strip().splitlines()
    return {'proc': proc, 'bag': bag, 'logs': logs, 'dir': tmp_path,
            'live': json.loads(lines[-1]) if lines else None,
            'truth': yaml.safe_load((logs / 'drone_truth.yaml').read_text())
            if (logs / 'drone_truth.yaml').exists() else None}


@pytest.fixture(scope='module')
def flight(tmp_path_factory):
    """Run the default drone session once (crustal field, diurnal variation, AHRS bias)."""
    return _session(tmp_path_factory.mktemp('drone'))


@pytest.fixture(scope='module')
def exact_flight(tmp_path_factory):
    """Run the drone session with an exact reference (IGRF is the field, no AHRS bias)."""
    return _session(tmp_path_factory.mktemp('drone_exact'), '--exact-reference')


def _truth_errors(live: dict, truth: dict) -> list[str]:
    """Return what is wrong with the 12 parameters and the current terms ([]: nothing)."""
    matrix = np.array(truth['matrix'])
    wrong = []
    for i, a in enumerate('xyz'):
        wrong += _within(live, f'b_{a}', truth['offset_T'][i])
        for j, b in enumerate('xyz'):
            wrong += _within(live, f'M_{a}{b}', matrix[i, j])
    # the stray field of the battery current, and its delay
    term = truth['interference'][0]
    name = term['name']
    for i, a in enumerate('xyz'):
        wrong += _within(live, f'c_{name}_{a}', term['coefficient'][i])
    wrong += _within(live, f'tau_{name}', term['delay_s'])
    return wrong


@pytest.mark.ros
@pytest.mark.slow
class TestDroneSession:
    def test_it_flies_the_whole_flight_and_calibrates_it_live(self, flight):
        proc = flight['proc']
        drone_log = (flight['logs'] / 'drone.log').read_text()
        assert 'flight complete: 9000 readings in 90 s of sim time' in drone_log, proc.stderr
        assert proc.returncode == 0, proc.stderr[-3000:]
        live = flight['live']
        assert live['success'] is True and live['method'] == 'attitude'
        assert live['unobservable'] == []
        # the fit held the whole flight: every reading but at most those within the delay
        # search (1 s) of the current's first and last sample
        readings = np.arange(9000) * 0.01
        current = readings[::2]                  # the session's BatteryState at 50 Hz
        window = (readings >= current[0] + 1.0) & (readings <= current[-1] - 1.0)
        assert np.count_nonzero(window) <= live['n_samples'] + live['n_rejected'] <= 9000

    def test_the_mounting_is_named_with_its_confidence(self, flight):
        # 45 deg to the left in FLU (ArduPilot's and PX4's YAW_315) plus the sensor's few
        # degrees of misalignment; the next standard orientation fits far worse
        mounting, truth = flight['live']['mounting'], flight['truth']['mounting']
        assert (mounting['name'], mounting['ardupilot_orient'], mounting['px4_rot']) == (
            truth['name'], truth['ardupilot_orient'], truth['px4_rot']) == ('YAW_315', 7, 7)
        assert mounting['confidence_ratio'] > 2.0
        assert abs(mounting['angle_off_deg'] - truth['angle_off_deg']) < 0.5

    def test_the_current_terms_take_the_held_out_residual_from_microtesla_to_the_noise(
            self, flight):
        operation = flight['live']['operation']
        sensor = flight['truth']['sensor_config']
        noise = np.hypot(sensor['noise_T'], sensor['quantization_T'] / np.sqrt(12.0))
        # at the noise plus the attitude's share (the field model's error is constant: the
        # parameters take it, the residual does not show it)
        expected = np.hypot(noise, operation['attitude_share_T'])
        assert 0.7 * expected < operation['heldout_rms_T'] < 1.3 * expected, operation
        assert operation['heldout_rms_without_interference_T'] > 5.0 * expected, operation

    def test_its_bag_fits_offline_to_the_live_result(self, flight):
        live = flight['live']
        offline = _offline(flight['bag'], flight['dir'])
        names = list(live['parameters'])
        assert list(offline['parameters']) == names
        assert offline['n_samples'] == live['n_samples']
        a = np.array([live['parameters'][n] for n in names])
        b = np.array([offline['parameters'][n] for n in names])
        relative = np.abs(a - b) / np.abs(a)
        assert relative.max() < SAME, dict(zip(names, relative))

    def test_the_12_parameters_and_the_current_terms_are_within_4_sigma_of_the_truth(
            self, flight):
        # the reading: the truth itself, though the field model misses the site's
        # crustal field and diurnal variation and the AHRS has a slow bias
        wrong = _truth_errors(flight['live'], flight['truth'])
        assert not wrong, '; '.join(wrong)


@pytest.mark.ros
@pytest.mark.slow
class TestDroneSessionExactReference:
    def test_it_calibrates_and_names_the_mounting(self, exact_flight):
        proc, live = exact_flight['proc'], exact_flight['live']
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert live['success'] is True and live['unobservable'] == []
        assert live['mounting']['name'] == exact_flight['truth']['mounting']['name']
        assert live['mounting']['confidence_ratio'] > 2.0

    def test_the_12_parameters_and_the_current_terms_are_within_4_sigma_of_the_truth(
            self, exact_flight):
        # relative to an exact reference (as the coil session's four-sigma test is to an
        # ideal coil): the fit's own 1-sigma must cover its error
        wrong = _truth_errors(exact_flight['live'], exact_flight['truth'])
        assert not wrong, '; '.join(wrong)
