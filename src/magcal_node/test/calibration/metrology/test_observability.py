"""Tests of what a data set determines (calibration/metrology/observability.py)."""

from __future__ import annotations

import numpy as np
import pytest

from magcal_node.calibration.metrology.observability import (describe_geometry, eigen_analysis,
                                                             format_direction, linear12_candidates,
                                                             name_null_space, normalized_fisher,
                                                             parameter_candidates, RCOND,
                                                             vector_design_analysis)
from magcal_node.calibration.models.linear12 import LINEAR12_NAMES

FIELD_T = 50e-6


def _vector_jacobian(fields: np.ndarray) -> np.ndarray:
    """Jacobian (3n, 12) of r = M h + b - data with respect to (M row-major, b)."""
    n = fields.shape[0]
    jac = np.zeros((3 * n, 12))
    for i in range(3):
        jac[i::3, 3 * i:3 * i + 3] = fields
        jac[i::3, 9 + i] = 1.0
    return jac


def test_normalized_fisher_does_not_depend_on_the_unit_of_the_field(fibonacci):
    fields = FIELD_T * fibonacci(300)
    weights = np.ones(900)
    scales = np.r_[np.ones(9), np.full(3, FIELD_T)]
    tesla = normalized_fisher(_vector_jacobian(fields), weights, scales, FIELD_T)
    nano = normalized_fisher(_vector_jacobian(1e9 * fields), weights,
                             np.r_[np.ones(9), np.full(3, 1e9 * FIELD_T)], 1e9 * FIELD_T)
    np.testing.assert_allclose(nano, tesla, rtol=1e-12, atol=1e-15)
    # Spread directions: every matrix element gets a third of an offset's information.
    np.testing.assert_allclose(np.diag(tesla), np.r_[np.full(9, 1 / 9), np.full(3, 1 / 3)],
                               rtol=0.02)


def test_normalized_fisher_weights_are_repeat_counts(fibonacci):
    fields = FIELD_T * fibonacci(20)
    jac = _vector_jacobian(fields)
    scales = np.r_[np.ones(9), np.full(3, FIELD_T)]
    weights = np.tile([2.0, 1.0, 1.0], 20)[:60]
    repeated = np.vstack([jac, jac[weights == 2.0]])
    np.testing.assert_allclose(normalized_fisher(jac, weights, scales, FIELD_T),
                               normalized_fisher(repeated, np.ones(repeated.shape[0]), scales,
                                                 FIELD_T), rtol=1e-12, atol=1e-15)


def test_eigen_analysis_names_the_null_direction_and_the_condition():
    rng = np.random.default_rng(1)
    basis = np.linalg.qr(rng.standard_normal((4, 4)))[0]
    values = np.array([1e-7, 0.2, 0.3, 0.5])
    fisher = basis @ np.diag(values) @ basis.T
    found, vectors, null, condition = eigen_analysis(fisher)
    np.testing.assert_allclose(found, values, rtol=1e-6, atol=1e-15)
    assert null.shape == (4, 1)
    # The null basis is the undetermined direction (up to sign).
    assert abs(null[:, 0] @ basis[:, 0]) == pytest.approx(1.0, abs=1e-9)
    assert condition == pytest.approx(0.5 / 1e-7, rel=1e-6)
    np.testing.assert_allclose(vectors @ np.diag(found) @ vectors.T, fisher, atol=1e-14)


def test_eigen_analysis_threshold_and_an_exactly_singular_matrix():
    found, _, null, condition = eigen_analysis(np.diag([0.0, 2 * RCOND, 1.0]))
    assert null.shape == (3, 1) and condition == float('inf')
    assert eigen_analysis(np.diag([0.0, 2 * RCOND, 1.0]), rcond=1.0)[2].shape == (3, 2)
    assert eigen_analysis(np.diag([0.5, 1.0]))[2].shape == (2, 0)


def test_name_null_space_names_a_rotation_before_single_elements():
    scales = np.r_[np.ones(9), np.full(3, FIELD_T)]
    candidates = linear12_candidates(np.eye(3), scales)
    names = dict(candidates)
    rotation = names['rotation about z']
    null = (rotation / np.linalg.norm(rotation))[:, None]
    assert name_null_space(null, candidates) == ['rotation about z']
    # Two undetermined directions get two names, each once.
    offset = names['offset along x']
    two = np.linalg.qr(np.stack([rotation, offset], axis=1))[0]
    assert sorted(name_null_space(two, candidates)) == ['offset along x', 'rotation about z']


def test_linear12_candidates_leave_out_what_is_outside_the_index():
    scales = np.ones(6)
    upper = [0, 1, 2, 4, 5, 8]              # the scalar fit's upper-triangular gauge
    names = [name for name, _ in linear12_candidates(np.eye(3), scales, upper)]
    assert 'scale of axis x' in names and 'overall scale' in names
    assert not any(name.startswith('rotation') for name in names)
    assert all(vec.shape == (6,) for _, vec in linear12_candidates(np.eye(3), scales, upper))


def test_parameter_candidates_are_scaled_unit_vectors_named_in_words():
    scales = np.r_[np.ones(9), np.full(3, FIELD_T)]
    candidates = parameter_candidates(LINEAR12_NAMES, scales)
    assert candidates[11][0] == 'offset along z'
    assert candidates[0][0] == 'scale of axis x'
    np.testing.assert_array_equal(candidates[11][1], np.r_[np.zeros(11), 1 / FIELD_T])


def test_vector_design_in_a_plane_names_the_response_to_the_normal(fibonacci):
    d = fibonacci(400)
    planar = d[:, :2] / np.linalg.norm(d[:, :2], axis=1)[:, None]
    reference = FIELD_T * np.c_[planar, np.zeros(400)]
    names, condition = vector_design_analysis(reference, np.ones(400), FIELD_T)
    assert len(names) == 1
    assert names[0] in ('response to a field along +z (matrix column)',
                        'response to a field along -z (matrix column)')
    assert condition > 1 / RCOND


def test_vector_design_with_a_constant_component_names_offsets_against_it(fibonacci):
    d = fibonacci(400)
    yz = d[:, 1:] / np.linalg.norm(d[:, 1:], axis=1)[:, None]
    reference = FIELD_T * np.c_[np.full(400, 0.5), 0.8 * yz]
    names, _ = vector_design_analysis(reference, np.ones(400), FIELD_T)
    assert names in (['offsets vs. response to a field along +x'],
                     ['offsets vs. response to a field along -x'])


def test_vector_design_on_the_sphere_determines_everything(fibonacci):
    names, condition = vector_design_analysis(FIELD_T * fibonacci(400), np.ones(400), FIELD_T)
    assert names == [] and condition < 4.0


@pytest.mark.parametrize('vector, text', [
    ((0.0, 0.0, 2.0), '+z'), ((-1.0, 0.1, 0.0), '-x'), ((1.0, 1.0, 0.0), '(0.71, 0.71, 0.00)'),
    ((0.0, -3e-6, 0.0), '-y')])
def test_format_direction(vector, text):
    assert format_direction(np.array(vector)) == text


def test_describe_geometry_names_a_cap_a_plane_or_nothing(fibonacci):
    d = fibonacci(2000)
    assert describe_geometry(FIELD_T * d) == ''
    cap = d[d[:, 2] > np.cos(np.radians(30.0))]
    assert describe_geometry(cap) == ('field directions lie in a cap of half-angle 30 deg '
                                      'around +z')
    ring = np.c_[d[:, :2], np.zeros(2000)]
    assert describe_geometry(ring) in ('field directions lie in a plane normal to +z',
                                       'field directions lie in a plane normal to -z')
    assert describe_geometry(np.zeros((5, 3))) == 'no field directions'


def test_information_that_is_not_finite_determines_nothing():
    # (readings at the start's offset give 0/0 directions): no LinAlgError, every direction
    # near-null, an infinite condition
    fisher = np.eye(9)
    fisher[2, 2] = np.nan
    values, vectors, null, condition = eigen_analysis(fisher)
    assert np.isnan(values).all() and condition == np.inf
    np.testing.assert_array_equal(null, np.eye(9))
    np.testing.assert_array_equal(vectors, np.eye(9))
