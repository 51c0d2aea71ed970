"""Calibration files: exact round trip, atomic write, one-line errors for bad files."""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
import yaml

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


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


class TestFrames:
    """The file and the JSON hold M = R K: K, R, R's quaternion and roll/pitch/yaw."""

    SOFT = np.array([[1.004, 0.002, -0.001], [0.002, 0.997, 0.0015], [-0.001, 0.0015, 1.001]])
    RPY = (0.3, -0.2, 1.1)

    def _vector_fit(self, sphere_directions, mounting):
        # raw = K^-1 R^T B + b, so that M = R K maps raw - b back to B (coil frame).
        ref = 50e-6 * sphere_directions
        raw = ref @ np.linalg.inv(mounting @ self.SOFT).T + np.array([1e-7, -2e-7, 3e-8])
        data = CalibrationData(raw, reference_vector=ref, frame_id='mag_link',
                               reference_frame_id='coil')
        return fit(data, method='vector', robust=False)

    def test_the_file_holds_the_polar_split_in_the_ros_convention(
            self, tmp_path, sphere_directions):
        roll, pitch, yaw = self.RPY
        mounting = _rz(yaw) @ _ry(pitch) @ _rx(roll)  # REP 103 / tf2 setRPY, written out
        result = self._vector_fit(sphere_directions, mounting)
        path = tmp_path / 'cal.yaml'
        save_calibration(path, result)
        doc = yaml.safe_load(path.read_text())
        assert doc['reference_frame_id'] == 'coil' and doc['frame_id'] == 'mag_link'
        assert_allclose(doc['soft_iron'], self.SOFT, rtol=0, atol=1e-9)
        assert_allclose(doc['rotation'], mounting, rtol=0, atol=1e-9)
        assert_allclose(doc['rotation_rpy_rad'], self.RPY, rtol=0, atol=1e-9)
        x, y, z, w = doc['rotation_quaternion_xyzw']
        # The quaternion's own rotation matrix (Hamilton, unit) is the mounting.
        from_q = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        assert_allclose(from_q, mounting, rtol=0, atol=1e-9)
        assert_allclose(np.array(doc['rotation']) @ np.array(doc['soft_iron']),
                        result.matrix, rtol=0, atol=1e-14)  # a few ulp of ~1
        assert doc['rotation_note'] == ''
        as_json = result.to_json_dict()
        for key in ('soft_iron', 'rotation', 'rotation_quaternion_xyzw', 'rotation_rpy_rad',
                    'reference_frame_id'):
            assert as_json[key] == doc[key], key

    def test_an_improper_rotation_has_no_quaternion_and_says_why(self, sphere_directions):
        reversed_z = np.diag([1.0, 1.0, -1.0]) @ _rz(0.4)
        result = self._vector_fit(sphere_directions, reversed_z)
        frames = result.frames()
        assert frames['rotation_quaternion_xyzw'] is None and frames['rotation_rpy_rad'] is None
        assert 'improper' in frames['rotation_note']
        assert_allclose(frames['rotation'], reversed_z, rtol=0, atol=1e-9)
        assert_allclose(frames['soft_iron'], self.SOFT, rtol=0, atol=1e-9)

    def test_a_scalar_fit_has_the_same_soft_iron_and_a_note_on_its_rotation(
            self, sphere_directions):
        result = _result(sphere_directions)
        frames = result.frames()
        assert result.method == 'scalar' and 'gauge' in frames['rotation_note']
        k = np.array(frames['soft_iron'])
        assert_allclose(k, k.T, rtol=0, atol=0)
        # K is M's symmetric part in the polar sense: K^2 = M^T M.
        assert_allclose(k @ k, result.matrix.T @ result.matrix, rtol=0, atol=1e-14)

    def test_a_file_without_the_frames_keys_loads_the_same(self, tmp_path, sphere_directions):
        result = self._vector_fit(sphere_directions, _rz(0.5))
        path = tmp_path / 'cal.yaml'
        save_calibration(path, result)
        doc = yaml.safe_load(path.read_text())
        for key in ('soft_iron', 'rotation', 'rotation_quaternion_xyzw', 'rotation_rpy_rad',
                    'rotation_note', 'reference_frame_id'):
            del doc[key]
        old = tmp_path / 'old.yaml'
        old.write_text(yaml.safe_dump(doc))
        back = load_calibration(old)
        assert back.reference_frame_id == ''
        assert_array_equal(back.matrix, result.matrix)
        assert back.frames() == result.frames()
