"""A vector fit's mounting rotation is printed when it is not small; a modulus fit's is not."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration import CalibrationData, fit, format_summary
from magcal_node.calibration.models.frames import nearest_axis_permutation
from magcal_node.calibration.models.linear12 import linear_parameters

NOISE = 0.1e-9   # T per axis
FIELD = 50e-6    # T
SOFT_IRON = np.array([[1.003, 2e-4, 0.0], [2e-4, 0.998, -1e-4], [0.0, -1e-4, 1.001]])
#: x reads the reference's -y, y reads x: the sensor turned -90 degrees about z.
PERMUTED_REVERSED = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def mounted_data(rotation, rng_seed: int = 0) -> CalibrationData:
    """Return vector data of a sensor mounted by ``rotation`` (sensor to reference) [T]."""
    rng = np.random.default_rng(rng_seed)
    directions = rng.standard_normal((300, 3))
    # The field in the sensor's frame; the same readings for every mounting.
    sensed = FIELD * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    reference = sensed @ np.asarray(rotation).T
    # calibrated = R K (raw - b): raw = K^-1 R^T reference + b.
    raw = sensed @ np.linalg.inv(SOFT_IRON).T + np.array([300e-9, -150e-9, 80e-9])
    raw += NOISE * rng.standard_normal(raw.shape)
    return CalibrationData(raw=raw, reference_vector=reference, raw_std=np.full(300, NOISE))


def mounting(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith('mounting')]


def test_90_degrees_about_z_is_named_as_an_axis_permutation():
    rotation = Rotation.from_euler('z', 90, degrees=True).as_matrix()
    result = fit(mounted_data(rotation), method='vector')
    assert result.success, result.message
    assert mounting(format_summary(result)) == ['mounting: sensor x -> reference y, y -> -x, '
                                                'z -> z']


def test_permuted_and_reversed_axes_say_an_axis_is_wired_reversed():
    result = fit(mounted_data(PERMUTED_REVERSED), method='vector')
    assert result.success, result.message
    assert mounting(format_summary(result)) == [
        'mounting: sensor x -> reference -y, y -> x, z -> -z: an axis wired reversed '
        '(det R = -1)']


def test_a_permutation_tilted_by_3_degrees_prints_the_rest():
    tilt = Rotation.from_euler('x', 3.0, degrees=True).as_matrix()
    (line,) = mounting(format_summary(fit(mounted_data(tilt @ PERMUTED_REVERSED),
                                          method='vector')))
    named, rest = line.split('; then [deg] ')
    assert named == ('mounting: sensor x -> reference -y, y -> x, z -> -z: an axis wired '
                     'reversed (det R = -1)')
    roll = re.match(r'roll (-?[\d.]+) ± ([\d.]+)', rest)
    assert abs(float(roll.group(1)) - 3.0) < 4 * float(roll.group(2))


def test_a_general_rotation_prints_roll_pitch_yaw_in_degrees():
    rotation = Rotation.from_euler('xyz', [10.0, -20.0, 30.0], degrees=True).as_matrix()
    result = fit(mounted_data(rotation), method='vector')
    (line,) = mounting(format_summary(result))
    assert line.startswith('mounting [deg]: roll ')
    found = re.findall(r'(roll|pitch|yaw) (-?[\d.]+) ± ([\d.]+)', line)
    assert [name for name, *_ in found] == ['roll', 'pitch', 'yaw']
    for (_, value, sigma), truth in zip(found, (10.0, -20.0, 30.0)):
        assert abs(float(value) - truth) < 4 * float(sigma) + 1e-6


@pytest.mark.parametrize('roll', [180.0 - 1e-8, -180.0 + 1e-8])
def test_a_roll_at_180_degrees_keeps_a_small_sigma(roll):
    """The finite differences of roll/pitch/yaw must not jump a turn at +-180 degrees."""
    rotation = Rotation.from_euler('xyz', [roll, 20.0, -30.0], degrees=True).as_matrix()
    result = fit(mounted_data(rotation), method='vector')
    # The fitted roll is 180 deg within its noise; put it on the edge exactly.
    exact = linear_parameters(rotation @ SOFT_IRON, result.offset, result.parameter_names)
    (line,) = mounting(format_summary(dataclasses.replace(result, parameters=exact)))
    found = re.search(r'roll (-?[\d.]+) ± ([\d.]+)', line)
    assert float(found.group(1)) == pytest.approx(roll, abs=1e-5)
    assert float(found.group(2)) < 1e-3


def test_a_small_mounting_prints_nothing():
    rotation = Rotation.from_euler('xyz', [0.3, -0.2, 0.4], degrees=True).as_matrix()
    assert mounting(format_summary(fit(mounted_data(rotation), method='vector'))) == []


def test_the_sensor_axes_do_not_change_with_the_mounting():
    """Scales and angles come from the sensor's own axes (the soft-iron K), not diag(M)."""
    rotation = Rotation.from_euler('z', 90, degrees=True).as_matrix()
    mounted = format_summary(fit(mounted_data(rotation), method='vector')).splitlines()
    level = format_summary(fit(mounted_data(np.eye(3)), method='vector')).splitlines()
    for start in ('scale [ppm]:', 'non-orthogonality'):
        a = [line for line in mounted if line.startswith(start)]
        b = [line for line in level if line.startswith(start)]
        assert a == b and len(a) == 1


def test_a_modulus_fit_prints_no_mounting_where_the_vector_fit_does():
    data = mounted_data(PERMUTED_REVERSED)
    assert mounting(format_summary(fit(data, method='vector')))
    scalar = CalibrationData(raw=data.raw, reference_scalar=np.full(data.n_samples, FIELD),
                             raw_std=data.raw_std)
    result = fit(scalar, method='scalar')
    assert result.success, result.message
    assert mounting(format_summary(result)) == []


@pytest.mark.parametrize('angles', [(0.0, 0.0, 90.0), (180.0, 0.0, -90.0), (90.0, 90.0, 0.0)])
def test_nearest_axis_permutation_of_a_permutation_is_itself(angles):
    rotation = Rotation.from_euler('xyz', angles, degrees=True).as_matrix()
    permutation, rest = nearest_axis_permutation(rotation)
    np.testing.assert_array_equal(permutation, np.round(rotation))
    assert rest == pytest.approx(0.0, abs=1e-7)


def test_nearest_axis_permutation_measures_the_rest():
    tilt = Rotation.from_euler('xy', [2.0, -1.0], degrees=True)
    turn = Rotation.from_euler('z', 90, degrees=True)
    permutation, rest = nearest_axis_permutation((turn * tilt).as_matrix())
    np.testing.assert_array_equal(permutation, np.round(turn.as_matrix()))
    assert rest == pytest.approx(tilt.magnitude(), rel=1e-9)
    improper, _ = nearest_axis_permutation(PERMUTED_REVERSED)
    np.testing.assert_array_equal(improper, PERMUTED_REVERSED)
