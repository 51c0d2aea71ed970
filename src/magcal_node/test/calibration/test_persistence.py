"""Calibration files: exact round trip, atomic write, one-line errors for bad files."""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.testing import assert_array_equal
import pytest

from magcal_node.calibration import (
    CalibrationData, CalibrationFileError, fit, load_calibration, save_calibration)


def _result(sphere_directions, **kwargs):
    rng = np.random.default_rng(8)
    n = len(sphere_directions)
    raw = 50e-6 * sphere_directions + 1e-7 + 1e-9 * rng.standard_normal((n, 3))
    data = CalibrationData(raw, time=np.arange(n) * 0.1,
                           temperature_sensor=20 + rng.standard_normal(n) * 5,
                           temperature_electronics=25 + rng.standard_normal(n) * 5,
                           frame_id='mag_link')
    return fit(data, field=50e-6, **kwargs)


class TestRoundTrip:
    """Everything reads back bit for bit."""

    @pytest.mark.parametrize('model', ['linear12', 'orsted'])
    def test_exact(self, tmp_path, sphere_directions, model):
        result = _result(sphere_directions, model=model)
        path = tmp_path / 'cal.yaml'
        save_calibration(path, result)
        back = load_calibration(path)
        for field in dataclasses.fields(result):
            mine, theirs = getattr(result, field.name), getattr(back, field.name)
            if field.name == 'created':
                assert isinstance(theirs, str) and theirs.endswith('+00:00')
            elif isinstance(mine, np.ndarray):
                assert_array_equal(theirs, mine)
                assert theirs.tobytes() == mine.tobytes()
            else:
                assert theirs == mine, field.name
        raw = np.random.default_rng(1).standard_normal((5, 3)) * 5e-5
        assert_array_equal(back.calibrate(raw, time=np.ones(5)),
                           result.calibrate(raw, time=np.ones(5)))
        assert list(tmp_path.iterdir()) == [path]
        text = path.read_text()
        assert text.startswith('schema_version: 1\n')
        for key in ('frame_id: mag_link', 'time_span:', 'temperature_sensor_span:',
                    'data_hash:', 'created:', 'covariance:'):
            assert key in text

    def test_overwrite_is_atomic_and_unwritable_dir_errors(self, tmp_path, sphere_directions):
        result = _result(sphere_directions)
        path = tmp_path / 'cal.yaml'
        path.write_text('old')
        save_calibration(path, result)
        assert load_calibration(path).n_samples == result.n_samples
        with pytest.raises(CalibrationFileError, match='cannot write'):
            save_calibration(tmp_path / 'missing' / 'cal.yaml', result)


class TestBadFiles:
    """Every malformed file is a CalibrationFileError with one line."""

    @pytest.mark.parametrize('text, match', [
        ('', 'is empty'),
        ('   \n', 'is empty'),
        ('a: [1, 2\n', 'malformed YAML at line'),
        ('- 1\n- 2\n', 'expected a mapping, got list'),
        ('schema_version: 2\nmodel: linear12\n', 'unsupported schema_version 2'),
        ('model: linear12\n', 'unsupported schema_version None'),
        ('schema_version: 1\nmodel: linear12\n', 'missing keys: method'),
        ('!!python/object/apply:os.system ["echo hi"]\n', 'not a magcal calibration'),
    ])
    def test_malformed(self, tmp_path, text, match):
        path = tmp_path / 'bad.yaml'
        path.write_text(text)
        with pytest.raises(CalibrationFileError, match=match) as info:
            load_calibration(path)
        assert '\n' not in str(info.value)

    def test_wrong_shapes(self, tmp_path, sphere_directions):
        path = tmp_path / 'cal.yaml'
        save_calibration(path, _result(sphere_directions))
        path.write_text(path.read_text().replace('matrix:', 'matrix: [1, 2]\nold_matrix:'))
        with pytest.raises(CalibrationFileError, match='invalid calibration'):
            load_calibration(path)

    def test_missing_and_directory(self, tmp_path):
        with pytest.raises(CalibrationFileError, match='no such calibration file'):
            load_calibration(tmp_path / 'nope.yaml')
        with pytest.raises(CalibrationFileError, match='is a directory'):
            load_calibration(tmp_path)
