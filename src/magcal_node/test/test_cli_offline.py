"""``magcal fit`` and ``magcal apply`` through ``magcal_node.cli.main`` (no ROS needed)."""

from __future__ import annotations

import csv
import json
import os
import re
import sys

import numpy as np
from numpy.testing import assert_allclose
import pytest

_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
try:
    import magcal_node  # noqa: F401
except ImportError:  # a source checkout without the workspace installed
    sys.path.insert(0, _PACKAGE_ROOT)

from magcal_node.cli import main  # noqa: E402

REALDATA = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(_PACKAGE_ROOT))),
                        'shared', 'realdata')


def _directions(n=200):
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _write(path, columns: dict):
    names = list(columns)
    rows = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    with open(path, 'w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        writer.writerows(rows.tolist())
    return str(path)


def _sample(tmp_path, reference=False, units_scale=1e6):
    rng = np.random.default_rng(12)
    field = 50e-6 * _directions()
    matrix = np.eye(3) + np.array([[1e-3, 5e-4, 0], [0, -1e-3, 3e-4], [0, 0, 5e-4]])
    raw = field @ np.linalg.inv(matrix).T + np.array([3e-7, -2e-7, 1e-7])
    raw += 1e-9 * rng.standard_normal(raw.shape)
    cols = {'t': np.arange(len(raw)) * 0.1, 'bx': raw[:, 0] * units_scale,
            'by': raw[:, 1] * units_scale, 'bz': raw[:, 2] * units_scale,
            'extra': np.ones(len(raw))}
    if reference:
        cols.update(ref_x=field[:, 0], ref_y=field[:, 1], ref_z=field[:, 2])
    return _write(tmp_path / 'samples.csv', cols)


class TestFit:
    """Human and JSON output, exit status, saving."""

    def test_scalar_human_output_and_save(self, tmp_path, capsys):
        path = _sample(tmp_path)
        out = tmp_path / 'cal.yaml'
        assert main(['fit', path, '--units', 'uT', '--field', '50uT', '--out', str(out)]) == 0
        text = capsys.readouterr().out
        assert 'calibration success' in text
        assert 'offset [nT]' in text and 'scale [ppm]' in text and 'arcsec' in text
        assert 'noise floor' in text and 'ppm of the modulus' in text
        assert f'saved {out}' in text
        assert out.read_text().startswith('schema_version: 1')

    def test_human_output_rounds_to_sigma_and_names_the_mounting(self, tmp_path, capsys):
        """A sensor turned 90 degrees about z with a 40 uT offset, fitted by vector and scalar."""
        rng = np.random.default_rng(7)
        sensed = 50e-6 * _directions()
        turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])   # x -> y
        field = sensed @ turn.T
        raw = sensed + np.array([40e-6, 3e-7, -2e-7]) + 1e-9 * rng.standard_normal((200, 3))
        cols = {'t': np.arange(200) * 0.1, 'bx': raw[:, 0] * 1e6, 'by': raw[:, 1] * 1e6,
                'bz': raw[:, 2] * 1e6}
        scalar = _write(tmp_path / 'scalar.csv', cols)
        assert main(['fit', scalar, '--units', 'uT', '--field', '50uT']) == 0
        text = capsys.readouterr().out
        offset = [line for line in text.splitlines() if line.startswith('offset [nT]')][0]
        x = re.match(r'offset \[nT\]: x (\d+\.(\d+)) ± (\d\.(\d+)), ', offset)
        assert x and len(x.group(2)) == len(x.group(4)), offset   # '39999.78 ± 0.12'
        assert abs(float(x.group(1)) - 40000.0) < 5 * float(x.group(3))
        assert 'mounting' not in text
        cols.update(ref_x=field[:, 0], ref_y=field[:, 1], ref_z=field[:, 2])
        # The vector fit's modulus check refuses a 40 uT offset (issue 12): a small one here.
        cols.update(bx=(raw[:, 0] - 39.7e-6) * 1e6)
        vector = _write(tmp_path / 'vector.csv', cols)
        assert main(['fit', vector, '--units', 'uT', '--method', 'vector']) == 0
        text = capsys.readouterr().out
        assert 'mounting: sensor x -> reference y, y -> -x, z -> z' in text.splitlines()

    def test_vector_json(self, tmp_path, capsys):
        path = _sample(tmp_path, reference=True)
        assert main(['fit', path, '--units', 'uT', '--json']) == 0
        doc = json.loads(capsys.readouterr().out)
        for key in ('success', 'message', 'model', 'method', 'n_samples', 'n_rejected',
                    'residual_rms_T', 'sigma_eq2', 'offset_T', 'matrix', 'parameters', 'std',
                    'unobservable', 'coverage', 'warnings'):
            assert key in doc
        assert doc['success'] is True and doc['method'] == 'vector'
        assert_allclose(doc['offset_T'], [3e-7, -2e-7, 1e-7], atol=1e-9)
        assert len(doc['parameters']) == 12 and doc['coverage'] == 1.0
        # The references the parameters are given at (eq. 7 terms) travel with them.
        assert doc['reference_temperature_sensor_C'] == 20.0
        assert 'reference_time_s' in doc and 'field_T' in doc

    def test_counts_real_data(self, capsys):
        path = os.path.join(REALDATA, 'qmc5883l_handheld', 'filtered.csv')
        assert main(['fit', path, '--units', 'counts', '--field', '50uT']) == 0
        text = capsys.readouterr().out
        assert 'raw readings are counts' in text and 'nT/count' in text

    def test_failed_fit_exits_one(self, tmp_path, capsys):
        phi = np.linspace(0, 2 * np.pi, 50, endpoint=False)
        path = _write(tmp_path / 'ring.csv', {'bx': 50 * np.cos(phi), 'by': 50 * np.sin(phi),
                                              'bz': np.zeros(50)})
        out = tmp_path / 'cal.yaml'
        assert main(['fit', path, '--units', 'uT', '--field', '50uT', '--json',
                     '--out', str(out)]) == 1
        doc = json.loads(capsys.readouterr().out)
        assert doc['success'] is False and 'scale of axis z' in doc['unobservable']
        assert not out.exists()

    @pytest.mark.parametrize('args, match', [
        (['--units', 'uT'], 'give the field modulus with --field'),
        (['--units', 'furlong', '--field', '50uT'], "unknown unit 'furlong'"),
        (['--units', 'uT', '--field', 'fifty'], 'cannot read a field value'),
    ])
    def test_errors_one_line(self, tmp_path, capsys, args, match):
        path = _sample(tmp_path)
        assert main(['fit', path] + args) == 1
        err = capsys.readouterr().err
        assert match in err and err.count('\n') == 1 and 'Traceback' not in err

    def test_file_errors(self, tmp_path, capsys):
        bad = _write(tmp_path / 'bad.csv', {'a': [1.0], 'b': [2.0]})
        assert main(['fit', bad, '--field', '50uT']) == 1
        assert 'no usable columns' in capsys.readouterr().err
        assert main(['fit', str(tmp_path / 'none.csv'), '--field', '50uT']) == 1
        assert 'no such CSV file' in capsys.readouterr().err
        few = _write(tmp_path / 'few.csv', {'bx': [1.0, 2.0], 'by': [1.0, 0.0],
                                            'bz': [0.0, 1.0]})
        assert main(['fit', few, '--field', '50uT']) == 1
        assert 'too few samples: 2' in capsys.readouterr().err

    def test_non_finite_rows(self, tmp_path, capsys):
        path = _sample(tmp_path)
        lines = open(path).read().splitlines()
        lines[5] = '0.4,nan,1,2,1'
        open(path, 'w').write('\n'.join(lines) + '\n')
        assert main(['fit', path, '--units', 'uT', '--field', '50uT', '--json']) == 0
        assert json.loads(capsys.readouterr().out)['n_dropped'] == 1
        mostly_nan = _write(tmp_path / 'nan.csv', {'bx': [np.nan] * 30 + [1.0] * 10,
                                                   'by': [1.0] * 40, 'bz': [1.0] * 40})
        assert main(['fit', mostly_nan, '--field', '50uT']) == 1
        assert 'more than half' in capsys.readouterr().err


class TestApply:
    """The calibrated columns are appended and match the library."""

    def test_apply_round_trip(self, tmp_path, capsys):
        path = _sample(tmp_path)
        cal = tmp_path / 'cal.yaml'
        assert main(['fit', path, '--units', 'uT', '--field', '50uT', '--out', str(cal)]) == 0
        out = tmp_path / 'out.csv'
        assert main(['apply', '--calibration', str(cal), path, '--out', str(out)]) == 0
        capsys.readouterr()
        with open(out) as handle:
            rows = list(csv.reader(handle))
        assert rows[0] == ['t', 'bx', 'by', 'bz', 'extra', 'cal_x', 'cal_y', 'cal_z', 'cal_f']
        table = np.array(rows[1:], dtype=float)
        assert_allclose(table[:, 8], 50e-6, rtol=1e-4)
        assert_allclose(np.linalg.norm(table[:, 5:8], axis=1), table[:, 8], rtol=1e-12)
        assert [p.name for p in tmp_path.iterdir() if p.name.startswith('.')] == []

    def test_apply_bad_calibration(self, tmp_path, capsys):
        path = _sample(tmp_path)
        cal = tmp_path / 'cal.yaml'
        cal.write_text('just text\n')
        assert main(['apply', '--calibration', str(cal), path, '--out',
                     str(tmp_path / 'o.csv')]) == 1
        assert 'not a magcal calibration' in capsys.readouterr().err


@pytest.mark.parametrize('method', ['vector', 'scalar', 'orsted', 'thin_shell_bisection'])
def test_fit_calibrates_a_hard_iron_mems_csv(tmp_path, capsys, method):
    # tens of uT of hard iron and 2-8 % scale errors: refused before ("the reference fields
    # are wrong") because |raw| was compared with the commanded modulus
    rng = np.random.default_rng(4)
    field = 50e-6 * _directions()
    forward = np.array([[1.05, 0.012, -0.017], [0.0, 0.93, 0.015], [0.0, 0.0, 1.08]])
    offset = np.array([32e-6, -24e-6, 38e-6])
    raw = field @ forward.T + offset + 5e-9 * rng.standard_normal(field.shape)
    path = _write(tmp_path / 'cal.csv', {'bx': raw[:, 0], 'by': raw[:, 1], 'bz': raw[:, 2],
                                         'ref_x': field[:, 0], 'ref_y': field[:, 1],
                                         'ref_z': field[:, 2]})
    code = main(['fit', path, '--method', method, '--json', '--out', str(tmp_path / 'c.yaml')])
    result = json.loads(capsys.readouterr().out)
    assert code == 0 and result['success'], result['message']
    assert result['n_samples'] == 200
    error = np.array(result['offset_T']) - offset
    assert np.all(np.abs(error) < 5e-9), error
    if method == 'vector':
        truth = np.concatenate([np.linalg.inv(forward).ravel(), offset])
        names = list(result['parameters'])
        estimate = np.array([result['parameters'][n] for n in names])
        sigma = np.array([result['std'][n] for n in names])
        assert np.all(np.abs(estimate - truth) <= 4.0 * sigma)
