"""Tests of the polar split M = R K (calibration/models/frames.py)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration.models.frames import polar_split


def _spd(rng):
    a = rng.normal(size=(3, 3)) * 0.05
    return np.eye(3) + 0.5 * (a + a.T)


def test_split_recovers_rotation_and_soft_iron():
    rng = np.random.default_rng(3)
    rot = Rotation.from_euler('xyz', [0.3, -0.2, 1.1]).as_matrix()
    soft = _spd(rng)
    split = polar_split(rot @ soft)
    np.testing.assert_allclose(split.rotation, rot, atol=1e-12)
    np.testing.assert_allclose(split.soft_iron, soft, atol=1e-12)
    np.testing.assert_allclose(split.soft_iron, split.soft_iron.T, atol=0)
    assert split.proper
    np.testing.assert_allclose(split.roll_pitch_yaw, [0.3, -0.2, 1.1], atol=1e-12)
    q = split.quaternion_xyzw
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), rot, atol=1e-12)


def test_90_degrees_about_z():
    rot = Rotation.from_euler('z', 90, degrees=True).as_matrix()
    split = polar_split(rot @ np.diag([1.01, 0.99, 1.0]))
    assert split.angle == pytest.approx(np.pi / 2, abs=1e-12)
    np.testing.assert_allclose(split.soft_iron, np.diag([1.01, 0.99, 1.0]), atol=1e-12)


def test_reversed_axis_is_improper_without_quaternion():
    m = np.diag([1.0, -1.0, 1.0]) @ np.diag([1.02, 0.98, 1.0])
    split = polar_split(m)
    assert not split.proper
    assert split.quaternion_xyzw is None and split.roll_pitch_yaw is None
    np.testing.assert_allclose(split.rotation @ split.soft_iron, m, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(split.soft_iron) > 0)


def test_upper_triangular_scalar_matrix_gives_the_same_soft_iron():
    rng = np.random.default_rng(5)
    soft = _spd(rng)
    upper = np.linalg.cholesky(soft.T @ soft).T       # the QR gauge of a scalar fit
    np.testing.assert_allclose(polar_split(upper).soft_iron, soft, atol=1e-12)


@pytest.mark.parametrize('bad', [np.zeros((3, 3)), np.full((3, 3), np.nan), np.eye(2)])
def test_bad_matrix_is_refused(bad):
    with pytest.raises(ValueError):
        polar_split(bad)
