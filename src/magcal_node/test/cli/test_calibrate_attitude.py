"""``magcal calibrate --attitude``: its options become the node's parameters; bad ones, one line.

No ROS here: the options are checked and turned into the attitude mode's parameters before any
node starts (the graph checks and the run are in nodes/calibration_node/test_attitude.py).
"""

from __future__ import annotations

import argparse

import pytest

from magcal_node.cli import build_parser, main
from magcal_node.cli.calibrate_attitude import _validate


def _args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(['calibrate', *argv])


def test_the_options_become_the_attitude_mode_parameters(tmp_path):
    out = tmp_path / 'cal.yaml'
    args = _args('--attitude', 'imu/data', '--current', '/battery_state', '--current',
                 'esc/status:motors[2].throttle', '--position', '/gps/fix', '--site',
                 '48.1,11.6,520', '--date', '2026-06-01', '--attitude-std', '0.2',
                 '--field-model-std', '150', '--max-delay', '0.5', '--reliable', '--out',
                 str(out))
    params = _validate(args)
    assert params == {
        'reference': 'attitude', 'attitude_topic': '/imu/data', 'attitude_std_deg': 0.2,
        'field_model_std_T': pytest.approx(150e-9, rel=1e-15), 'max_delay_s': 0.5,
        'reliable_input': True, 'output_dir': str(tmp_path), 'output_file': 'cal.yaml',
        'site_latitude_deg': 48.1, 'site_longitude_deg': 11.6, 'site_altitude_m': 520.0,
        'date': '2026-06-01', 'position_topic': '/gps/fix',
        'current_topics': ['/battery_state', '/esc/status:motors[2].throttle']}
    assert args.topic == '/imu/mag'


@pytest.mark.parametrize('extra, words', [
    ([], '--attitude needs the position: --position TOPIC (a NavSatFix) or --site'),
    (['--site', '55.6,11.7', '--field', '50uT'], '--field does not apply'),
    (['--site', '55.6,11.7', '--current', '/battery_state:'], 'a current channel is TOPIC'),
    (['--site', '95,11.7'], 'latitude must be in -90..90 deg'),
    (['--site', '55.6,11.7', '--date', '2040-01-01'], 'IGRF-14 covers 1900-2030'),
    (['--site', '55.6,11.7', '--attitude-std', '-1'], '--attitude-std is 0..90 deg'),
])
def test_bad_options_are_one_line_and_exit_1_before_any_node_starts(extra, words, capsys):
    assert main(['calibrate', '--attitude', '/imu/data', *extra]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith('magcal calibrate: error: ') and words in err, err
    assert '\n' not in err
