"""Bad input through the command line, as a user sees it.

One clear line and exit 1, or a fit that says it failed; never a traceback, a hang, or a
calibration that is silently wrong.

(The stream-level cases, through the calibration node's service, are in test/test_reliability.)
"""

from __future__ import annotations

import csv
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from magcal_node.calibration import CalibrationData, fit, save_calibration
from magcal_node.cli import main

MATRIX = np.array([[1.002, 0.001, -0.002], [0.0, 0.998, 0.001], [0.0, 0.0, 1.001]])
OFFSET = np.array([210e-9, -150e-9, 80e-9])
FIELD = 50e-6


def directions(n, rng_seed=0):
    rng = np.random.default_rng(rng_seed)
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def raw_of(ref, rng_seed=1):
    rng = np.random.default_rng(rng_seed)
    return np.linalg.solve(MATRIX, ref.T).T + OFFSET + rng.normal(scale=1e-9, size=ref.shape)


def write_csv(path, raw, ref=None, scale=1.0):
    names = ['bx', 'by', 'bz'] + (['ref_x', 'ref_y', 'ref_z'] if ref is not None else [])
    with open(path, 'w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        for i, row in enumerate(raw):
            values = [repr(float(v) * scale) for v in row]
            if ref is not None:
                values += [repr(float(v)) for v in ref[i]]
            writer.writerow(values)
    return str(path)


def run(args, capsys):
    """Run magcal in-process; return (exit code, stdout, stderr)."""
    code = main(args)
    out, err = capsys.readouterr()
    assert 'Traceback' not in err and 'internal error' not in err, err
    return code, out, err


def one_error_line(err, command='fit'):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'magcal {command}: error: '), err
    return lines[0]


@pytest.fixture
def sphere():
    ref = FIELD * directions(100)
    return ref, raw_of(ref)


# -- data-level checks -----------------------------------------------------------------------


def test_a_few_non_finite_rows_are_dropped_and_said(tmp_path, sphere, capsys):
    ref, raw = sphere
    raw = raw.copy()
    raw[5] = np.nan
    raw[6, 1] = np.inf
    raw[7, 2] = -np.inf
    code, out, _ = run(['fit', write_csv(tmp_path / 'nan.csv', raw, ref), '--json'], capsys)
    result = json.loads(out)
    assert code == 0 and result['n_dropped'] == 3 and result['n_samples'] == 97


def test_mostly_non_finite_rows_are_refused(tmp_path, sphere, capsys):
    ref, raw = sphere
    raw = raw.copy()
    raw[:60, 0] = np.nan
    code, _, err = run(['fit', write_csv(tmp_path / 'nan.csv', raw, ref)], capsys)
    assert code == 1 and 'non-finite' in one_error_line(err)


def test_a_stuck_axis_is_refused(tmp_path, sphere, capsys):
    ref, raw = sphere
    raw = raw.copy()
    raw[:, 2] = raw[0, 2]
    code, _, err = run(['fit', write_csv(tmp_path / 'stuck.csv', raw, ref)], capsys)
    assert code == 1 and 'axis z of the raw readings is stuck' in one_error_line(err)


def test_a_stuck_axis_without_references_fails_as_unobservable(tmp_path, sphere, capsys):
    _, raw = sphere
    raw = raw.copy()
    raw[:, 1] = raw[0, 1]
    code, out, _ = run(['fit', write_csv(tmp_path / 'stuck.csv', raw), '--field', '50uT',
                        '--json'], capsys)
    result = json.loads(out)
    assert code == 1 and not result['success'] and 'scale of axis y' in result['unobservable']


@pytest.mark.parametrize('value', [0.0, 30e-6])
def test_readings_that_never_change_are_refused(tmp_path, capsys, value):
    # a sensor that did not turn, or a frozen output (every row alike, zeros included): the
    # fit once reached an eigen-analysis of NaN information and ended in an internal error
    raw = np.full((100, 3), value)
    code, _, err = run(['fit', write_csv(tmp_path / 'frozen.csv', raw), '--field', '50uT'],
                       capsys)
    assert code == 1 and 'all 100 raw readings are the same vector' in one_error_line(err)


def test_readings_on_a_line_through_their_middle_fail_as_undetermined(
        tmp_path, capsys, recwarn):
    # the start's offset is the middle reading: its direction is 0/0, the information NaN;
    # the fit once ended in an internal error (LinAlgError) with numpy's warnings around it
    raw = 40e-6 * np.linspace(-1.0, 1.0, 101)[:, None] * np.array([0.6, 0.3, 0.74])
    code, out, err = run(['fit', write_csv(tmp_path / 'line.csv', raw), '--field', '50uT',
                          '--json'], capsys)
    result = json.loads(out)
    assert code == 1 and not result['success'] and err == ''
    assert {'offset along x', 'scale of axis z'} <= set(result['unobservable'])
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]  # no noise


@pytest.mark.parametrize('scale', [1e100, 1e-60])
def test_readings_beyond_any_sensor_range_are_refused(tmp_path, sphere, capsys, scale):
    # numbers whose squares overflow (the fit divided by zero) or underflow: wrong units or a
    # corrupt column, said so instead of an internal error
    _, raw = sphere
    code, _, err = run(['fit', write_csv(tmp_path / 'huge.csv', raw, scale=scale),
                        '--field', '50uT'], capsys)
    line = one_error_line(err)
    assert code == 1 and 'outside the range of any sensor' in line and 'check the units' in line


@pytest.mark.parametrize('scale', [1e-40, 1e40])
def test_readings_at_the_ends_of_the_range_are_fitted(tmp_path, sphere, capsys, scale):
    # the range refuses only what the fit cannot compute: inside it, the same offsets
    _, raw = sphere
    code, out, _ = run(['fit', write_csv(tmp_path / 'far.csv', raw, scale=scale), '--field',
                        '50uT', '--units', 'counts', '--json'], capsys)
    result = json.loads(out)
    assert code == 0 and result['success']
    np.testing.assert_allclose(np.array(result['offset']) / scale, OFFSET, atol=2e-9)


@pytest.mark.parametrize('with_reference', [True, False])
def test_readings_clipped_at_the_range_limit_are_refused(tmp_path, sphere, capsys,
                                                         with_reference):
    ref, raw = sphere
    clipped = np.clip(raw, -42e-6, 42e-6)
    args = ['fit', write_csv(tmp_path / 'sat.csv', clipped, ref if with_reference else None)]
    code, _, err = run(args + ([] if with_reference else ['--field', '50uT']), capsys)
    line = one_error_line(err)
    assert code == 1 and 'saturated at the sensor range' in line and '4.2e-05' in line


@pytest.mark.parametrize('scale, unit', [(1e6, 'uT'), (1e4, 'G'), (1e9, 'nT')])
def test_microtesla_or_gauss_given_as_tesla_are_named(tmp_path, sphere, capsys, scale, unit):
    # Offline the fit maps the raw numbers to tesla all the same (the references are tesla), so
    # it is usable, but the summary says which unit the numbers look like and how to say so.
    ref, raw = sphere
    path = write_csv(tmp_path / 'units.csv', raw, ref, scale=scale)
    code, out, _ = run(['fit', path], capsys)
    assert f'looks like {unit}' in out and f'--units {unit}' in out
    code, out, _ = run(['fit', path, '--units', unit, '--json'], capsys)
    result = json.loads(out)
    assert code == 0 and not any('looks like' in w for w in result['warnings'])
    assert np.allclose([result['parameters'][f'b_{a}'] for a in 'xyz'], OFFSET, atol=2e-9)


def test_all_directions_in_one_plane_fail(tmp_path, capsys):
    d = directions(100)
    d[:, 2] = 0.0
    ref = FIELD * d / np.linalg.norm(d, axis=1)[:, None]
    code, out, _ = run(['fit', write_csv(tmp_path / 'plane.csv', raw_of(ref), ref), '--json'],
                       capsys)
    result = json.loads(out)
    assert code == 1 and not result['success']
    assert 'plane' in result['message'] and result['unobservable']


def cap(n=100, half_angle_deg=30.0):
    d = directions(4000, rng_seed=3)
    return d[d[:, 2] > np.cos(np.radians(half_angle_deg))][:n]


def test_directions_in_a_30_degree_cap_fail_the_scalar_fit(tmp_path, capsys):
    ref = FIELD * cap()
    code, out, _ = run(['fit', write_csv(tmp_path / 'cap.csv', raw_of(ref)), '--field', '50uT',
                        '--json'], capsys)
    result = json.loads(out)
    assert code == 1 and not result['success'] and 'cap of half-angle' in result['message']


def test_directions_in_a_30_degree_cap_give_an_honest_vector_fit(tmp_path, capsys):
    # With a reference vector per sample every parameter is determined even in a cap; the
    # fit says how little of the sphere it saw, and its standard deviations grow to match.
    ref = FIELD * cap()
    code, out, _ = run(['fit', write_csv(tmp_path / 'cap.csv', raw_of(ref), ref), '--json'],
                       capsys)
    result = json.loads(out)
    assert code == 0 and any('cover only' in w for w in result['warnings'])
    names = [f'b_{a}' for a in 'xyz']
    error = np.abs(np.array([result['parameters'][n] for n in names]) - OFFSET)
    assert np.all(error <= 4 * np.array([result['std'][n] for n in names]))


def test_fewer_samples_than_parameters_are_refused(tmp_path, sphere, capsys):
    ref, raw = sphere
    code, _, err = run(['fit', write_csv(tmp_path / 'few.csv', raw[:3], ref[:3])], capsys)
    assert code == 1 and 'too few samples: 3' in one_error_line(err)


@pytest.mark.parametrize('factor', [0.1, 10.0])
def test_a_step_commanded_with_the_wrong_modulus_is_left_out_and_said(
        tmp_path, sphere, capsys, factor):
    ref, raw = sphere
    commanded = ref.copy()
    commanded[10] *= factor  # the coil made 50 uT, the command says 5 (or 500) uT
    code, out, _ = run(['fit', write_csv(tmp_path / 'cmd.csv', raw, commanded), '--json',
                        '--no-robust'], capsys)
    result = json.loads(out)
    assert code == 0 and result['n_samples'] == 99
    assert any('reference modulus contradicts the measured one (sample 10' in w
               for w in result['warnings'])
    assert np.allclose([result['parameters'][f'b_{a}'] for a in 'xyz'], OFFSET, atol=2e-9)


def test_many_wrong_references_are_refused(tmp_path, sphere, capsys):
    ref, raw = sphere
    commanded = ref.copy()
    commanded[:20] *= 10.0
    code, _, err = run(['fit', write_csv(tmp_path / 'cmd.csv', raw, commanded)], capsys)
    assert code == 1 and 'the reference fields are wrong' in one_error_line(err)


# -- calibration files -----------------------------------------------------------------------


@pytest.fixture
def good_calibration(tmp_path, sphere):
    ref, raw = sphere
    path = tmp_path / 'good.yaml'
    save_calibration(path, fit(CalibrationData(raw=raw, reference_vector=ref)))
    return path


@pytest.mark.parametrize('content, words', [
    ('', 'is empty'),
    ('   \n\n', 'is empty'),
    ('schema_version: 1\nmodel: linear12\nparameters: [1, 2', 'malformed YAML'),
    ('- just\n- a list\n', 'expected a mapping'),
    ('schema_version: 99\n', 'unsupported schema_version'),
    ('schema_version: 1\nmodel: linear12\n', 'missing keys'),
])
def test_broken_calibration_files_are_refused(tmp_path, sphere, capsys, content, words):
    ref, raw = sphere
    data = write_csv(tmp_path / 'in.csv', raw)
    bad = tmp_path / 'bad.yaml'
    bad.write_text(content)
    code, _, err = run(['apply', '--calibration', str(bad), data, '--out',
                        str(tmp_path / 'out.csv')], capsys)
    assert code == 1 and words in one_error_line(err, 'apply')
    assert not (tmp_path / 'out.csv').exists()


def test_a_truncated_calibration_file_is_refused(tmp_path, sphere, good_calibration, capsys):
    _, raw = sphere
    text = good_calibration.read_text()
    truncated = tmp_path / 'truncated.yaml'
    truncated.write_text(text[: len(text) // 2])
    code, _, err = run(['apply', '--calibration', str(truncated),
                        write_csv(tmp_path / 'in.csv', raw), '--out',
                        str(tmp_path / 'out.csv')], capsys)
    assert code == 1
    one_error_line(err, 'apply')


@pytest.mark.parametrize('payload', [
    '!!python/object/apply:os.system ["touch {marker}"]',
    'schema_version: 1\nmodel: !!python/object/apply:os.system ["touch {marker}"]\n',
    '!!python/object/new:subprocess.Popen [["touch", "{marker}"]]',
])
def test_a_malicious_calibration_file_runs_nothing(tmp_path, sphere, capsys, payload):
    _, raw = sphere
    marker = tmp_path / 'pwned'
    evil = tmp_path / 'evil.yaml'
    evil.write_text(payload.format(marker=marker))
    code, _, err = run(['apply', '--calibration', str(evil), write_csv(tmp_path / 'in.csv', raw),
                        '--out', str(tmp_path / 'out.csv')], capsys)
    assert code == 1 and 'not a magcal calibration' in one_error_line(err, 'apply')
    assert not marker.exists()


# -- paths that are not data files (in a subprocess: a hang must fail, not block the run) ----


#: Runs each command line of the JSON list in argv[1] through ``magcal``'s main in this one
#: process, and prints a JSON list of [exit code, stderr] per command.
RUN_EACH = """
import contextlib, io, json, sys
from magcal_node.cli import main
done = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    done.append([code, err.getvalue()])
print(json.dumps(done))
"""


def magcal_each(commands, timeout=60):
    """Run each of ``commands`` (argument lists of ``magcal``) in one child process.

    A child, not this process, because opening a FIFO with no writer may block: the time-out
    then fails the test rather than hanging the suite. One child for all of them, because
    each start costs the imports (about two seconds here). Returns [(exit code, stderr)].
    """
    done = subprocess.run([sys.executable, '-c', RUN_EACH, json.dumps(commands)],
                          capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr[-2000:]
    return [tuple(item) for item in json.loads(done.stdout)]


def special_paths(tmp_path):
    fifo = tmp_path / 'fifo.csv'
    os.mkfifo(fifo)
    fifo_bag = tmp_path / 'fifo.mcap'
    os.mkfifo(fifo_bag)
    fifo_journal = tmp_path / 'fifo.journal'
    os.mkfifo(fifo_journal)
    plain = tmp_path / 'plain.csv'
    plain.write_text('bx,by,bz\n')
    directory = tmp_path / 'dir.csv'
    directory.mkdir()
    return {'a directory': str(directory), 'a bag-like directory': str(tmp_path),
            '/dev/null': '/dev/null', '/dev/zero': '/dev/zero',
            'a FIFO with no writer': str(fifo), 'a FIFO named .mcap': str(fifo_bag),
            'a FIFO named .journal': str(fifo_journal),
            'a path under a file': str(plain / 'x.csv'), 'a missing file': str(tmp_path / 'no')}


def test_fit_of_paths_that_are_no_data_files(tmp_path):
    paths = special_paths(tmp_path)
    done = magcal_each([['fit', path, '--field', '50uT'] for path in paths.values()])
    for (what, path), (code, err) in zip(paths.items(), done, strict=True):
        assert code == 1, (what, err)
        line = one_error_line(err)
        assert 'Traceback' not in err, (what, err)
        assert path in line, (what, line)


def test_apply_with_paths_that_are_no_files(tmp_path, sphere, good_calibration):
    _, raw = sphere
    data = write_csv(tmp_path / 'in.csv', raw)
    cases = [(what, args) for what, path in special_paths(tmp_path).items()
             for args in (['--calibration', path, data],
                          ['--calibration', str(good_calibration), path])]
    done = magcal_each([['apply', *args, '--out', str(tmp_path / 'out.csv')]
                        for _, args in cases])
    for (what, args), (code, err) in zip(cases, done, strict=True):
        assert code == 1, (what, args, err)
        one_error_line(err, 'apply')
    assert not (tmp_path / 'out.csv').exists()
    assert isinstance(pathlib.Path(data), pathlib.Path)


@pytest.mark.parametrize('content,words', [
    ('residual_drift_period: 60.0\n', 'unknown parameter(s) residual_drift_period'),
    ('residual_field_T: [1.0e-9, 2.0e-9]\n', 'residual_field_T must be a list of 3 numbers'),
    ('field_noise_T: -1.0e-9\n', 'field_noise_T must be a finite non-negative number'),
    ('residual_drift_period_s: fast\n', 'could not convert string to float'),
    ('- 1\n- 2\n', 'expected a mapping of coil parameters'),
    ('a: [\n', 'cannot read it'),
])
def test_a_bad_coil_config_is_refused_before_any_node_starts(tmp_path, capsys, content, words):
    path = tmp_path / 'coil.yaml'
    path.write_text(content)
    code, _, err = run(['session', '--coil-config', str(path), '--domain-id', '3'], capsys)
    line = one_error_line(err, 'session')
    assert code == 1 and words in line and str(path) in line


def test_coil_config_contradicting_the_ideal_coil_is_refused(tmp_path, capsys):
    path = tmp_path / 'coil.yaml'
    path.write_text('residual_drift_period_s: 60.0\n')
    code, _, err = run(['session', '--coil-config', str(path), '--ideal-coil'], capsys)
    assert code == 1 and 'contradict' in one_error_line(err, 'session')
