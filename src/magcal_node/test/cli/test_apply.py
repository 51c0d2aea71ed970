"""``magcal apply`` of a fit in operation: each interference channel from a CSV column.

The field is checked against the model written out, ``M (raw - b - c u(t - tau))``, with
``u`` interpolated at ``t - tau``, and against ``CalibrationResult.calibrate(regressors=)``.
"""

from __future__ import annotations

import csv

import numpy as np
from numpy.testing import assert_allclose
import pytest

from magcal_node.calibration import save_calibration
from magcal_node.cli import main as magcal


@pytest.fixture
def calibration(tmp_path, interference_calibration):
    """Return the fit in operation's calibration file, and the fit."""
    path = tmp_path / 'cal.yaml'
    save_calibration(path, interference_calibration)
    return path, interference_calibration


def write_flight(path, result, columns=('t', 'bx', 'by', 'bz', 'battery_state_current')):
    """Write a flight's CSV (the current column under the last name); return its arrays."""
    (term,) = result.interference
    rng = np.random.default_rng(41)
    t = 50.0 + 0.02 * np.arange(40)
    current = 20.0 + 12.0 * np.sin(3.0 * (t - 50.0))
    field = rng.normal(size=(40, 3))
    field *= 48e-6 / np.linalg.norm(field, axis=1)[:, None]
    raw = np.linalg.solve(result.matrix, field.T).T + result.offset
    raw += np.outer(np.interp(t - term.delay_s, t, current), term.coefficient)
    with open(path, 'w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in zip(t, *raw.T, current):
            writer.writerow([repr(float(v)) for v in row][:len(columns)])
    return t, raw, current, field


def read_out(path):
    with open(path, newline='') as handle:
        return np.array([[float(r[f'cal_{a}']) for a in 'xyz'] for r in csv.DictReader(handle)])


@pytest.mark.parametrize('column, args', [
    ('battery_state_current', []),
    ('pack_amps', ['--channel', 'battery_state_current=pack_amps'])])
def test_the_stray_field_of_a_column_at_t_minus_tau_is_taken_out(tmp_path, calibration,
                                                                 capsys, column, args):
    path, result = calibration
    (term,) = result.interference
    table, out = tmp_path / 'flight.csv', tmp_path / 'out.csv'
    t, raw, current, field = write_flight(table, result, ('t', 'bx', 'by', 'bz', column))
    assert magcal(['apply', '--calibration', str(path), str(table), '--out', str(out),
                   *args]) == 0
    got = read_out(out)
    u = np.interp(t - term.delay_s, t, current)
    u[t - term.delay_s < t[0]] = term.reference_value      # before the first sample
    want = (raw - np.outer(u, term.coefficient) - result.offset) @ np.asarray(result.matrix).T
    assert_allclose(got, want, rtol=0, atol=1e-18)
    assert_allclose(got, result.calibrate(raw, regressors=np.where(
        t - term.delay_s < t[0], np.nan, u)[:, None]), rtol=0, atol=1e-18)
    late = t - term.delay_s >= t[0]
    assert_allclose(got[late], field[late], rtol=0, atol=1e-12)
    err = capsys.readouterr().err
    assert ('warning: 3 of 40 rows have no fresh battery_state_current channel: its reference '
            'value 12 A is used') in err


def test_no_column_is_the_reference_value_with_a_warning(tmp_path, calibration, capsys):
    path, result = calibration
    (term,) = result.interference
    table, out = tmp_path / 'flight.csv', tmp_path / 'out.csv'
    _, raw, _, _ = write_flight(table, result, ('t', 'bx', 'by', 'bz'))
    assert magcal(['apply', '--calibration', str(path), str(table), '--out', str(out)]) == 0
    want = ((raw - term.reference_value * term.coefficient - result.offset)
            @ np.asarray(result.matrix).T)
    assert_allclose(read_out(out), want, rtol=0, atol=1e-18)
    assert 'warning: 40 of 40 rows have no fresh battery_state_current' in capsys.readouterr().err


@pytest.mark.parametrize('columns, args, message', [
    (('t', 'bx', 'by', 'bz', 'u'), ['--channel', 'motor=u'],
     '--channel motor: the calibration has no interference term of that name (it has '
     'battery_state_current)'),
    (('t', 'bx', 'by', 'bz', 'u'), ['--channel', 'u'], "--channel 'u': expected NAME=COLUMN"),
    (('t', 'bx', 'by', 'bz', 'u'), ['--channel', 'battery_state_current=amps'],
     'no amps column'),
    (('bx', 'by', 'bz', 'battery_state_current'), [],
     'no t column, so the delay 0.05 s of battery_state_current cannot apply'),
])
def test_bad_channels_are_one_line_and_non_zero(tmp_path, calibration, capsys, columns, args,
                                                message):
    path, result = calibration
    table = tmp_path / 'flight.csv'
    write_flight(table, result, columns)
    assert magcal(['apply', '--calibration', str(path), str(table), '--out',
                   str(tmp_path / 'out.csv'), *args]) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and '\n' not in err and err.startswith('magcal apply: error:'), err


def test_the_channel_of_a_bag_topic_is_read_by_its_source(tmp_path, calibration, capsys):
    from magcal_node.ingest.vehicle_bag import write_vehicle_bag
    from magcal_node.ingest.vehicle_log import scalar
    from magcal_node.ingest.vehicle_sources import open_vehicle_log
    from magcal_node.deploy.regressors import regressor_values

    path, result = calibration
    (term,) = result.interference
    table, out = tmp_path / 'flight.csv', tmp_path / 'out.csv'
    t, raw, _, field = write_flight(table, result, ('t', 'bx', 'by', 'bz'))
    # the battery at 10 Hz from before the readings: every row has a fresh current
    bag_time = 49.5 + 0.1 * np.arange(14)
    bag_current = 20.0 + 12.0 * np.sin(3.0 * (bag_time - 50.0))
    bag = write_vehicle_bag(tmp_path / 'flight_bag', magnetometer=('/mag', t, raw),
                            currents=[('/battery_state', bag_time, bag_current)])
    assert magcal(['apply', '--calibration', str(path), str(table), '--out', str(out),
                   '--channels', str(bag)]) == 0
    series = scalar(open_vehicle_log(bag), term.source)
    u, _ = regressor_values(series.time, series.values, t - term.delay_s, 1.0)
    assert not np.isnan(u).any()
    assert_allclose(read_out(out), result.calibrate(raw, regressors=u[:, None]), rtol=0,
                    atol=1e-18)
    # the current at 10 Hz, interpolated: the field within what a straight line misses
    # (h^2/8 |u''| = 0.01/8 * 108 A = 0.14 A), where the simulation knows the current
    late = t - term.delay_s >= t[0]
    error = np.linalg.norm(read_out(out)[late] - field[late], axis=1)
    assert np.max(error) < 0.14 * np.linalg.norm(term.coefficient)
    assert 'warning' not in capsys.readouterr().err
