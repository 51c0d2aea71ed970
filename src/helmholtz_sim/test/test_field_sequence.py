"""The calibration sequence: count, modulus, coverage, special positions, determinism."""

from __future__ import annotations

from helmholtz_sim.field_sequence import (covering_angle, direction_sequence,
                                          fibonacci_directions, field_sequence,
                                          special_directions)
import numpy as np
from numpy.testing import assert_allclose
import pytest


def _contains(points: np.ndarray, direction: np.ndarray) -> bool:
    unit = points / np.linalg.norm(points, axis=1, keepdims=True)
    return bool(np.any(np.all(np.abs(unit - direction) < 1e-12, axis=1)))


def test_default_sequence_has_200_vectors_of_50_microtesla():
    seq = field_sequence()
    assert seq.shape == (200, 3)
    assert_allclose(np.linalg.norm(seq, axis=1), 50e-6, rtol=1e-14)


def test_special_directions_are_the_axes_and_the_plane_diagonals():
    special = special_directions()
    assert special.shape == (18, 3)
    assert_allclose(np.linalg.norm(special, axis=1), 1.0, rtol=1e-15)
    assert_allclose(special[:6], [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0],
                                  [0, 0, 1], [0, 0, -1]])
    h = np.sqrt(0.5)
    for diagonal in ([h, h, 0], [h, -h, 0], [-h, 0, h], [0, -h, -h], [0, h, -h]):
        assert _contains(special, np.array(diagonal))
    # Each diagonal lies in a coordinate plane at 45 degrees to both of its axes.
    assert np.all(np.sum(np.abs(special[6:]) > 0, axis=1) == 2)


@pytest.mark.parametrize('rng_seed', [0, 1, 7])
def test_sequence_contains_every_special_position(rng_seed):
    seq = field_sequence(200, 50e-6, rng_seed)
    for direction in special_directions():
        assert _contains(seq, direction)


def test_sequence_is_near_uniform_over_the_sphere():
    probes = fibonacci_directions(20000)
    seq = direction_sequence(200, rng_seed=3)
    # A perfect 200-point covering leaves gaps of about 10 degrees; random points ~25.
    assert np.degrees(covering_angle(seq, probes)) < 14.0
    cos = seq @ seq.T
    np.fill_diagonal(cos, -1.0)
    assert np.degrees(np.arccos(cos.max())) > 6.0
    # Balanced: the mean direction is close to zero.
    assert np.linalg.norm(seq.mean(axis=0)) < 0.02


def test_sequence_is_deterministic_by_rng_seed():
    assert_allclose(field_sequence(rng_seed=5), field_sequence(rng_seed=5), rtol=0, atol=0)
    assert not np.allclose(field_sequence(rng_seed=5), field_sequence(rng_seed=6))


def test_short_sequence_is_the_axes_first():
    seq = field_sequence(6, 1.0)
    assert_allclose(seq, special_directions()[:6])


def test_sequence_without_special_positions_is_a_rotated_spiral():
    seq = direction_sequence(50, rng_seed=2, include_special=False)
    spiral = fibonacci_directions(50)
    # Same pairwise geometry as the spiral: a rotation of it.
    assert_allclose(seq @ seq.T, spiral @ spiral.T, atol=1e-12)


def test_fibonacci_points_stand_for_equal_areas():
    z = fibonacci_directions(1000)[:, 2]
    # Equal-area: z is uniform on (-1, 1).
    assert_allclose(np.sort(z), np.linspace(1 - 1 / 1000, -1 + 1 / 1000, 1000)[::-1])


@pytest.mark.parametrize('steps, field', [(0, 50e-6), (10, 0.0), (10, -1e-6)])
def test_bad_sequence_requests_raise(steps, field):
    with pytest.raises(ValueError):
        field_sequence(steps, field)
