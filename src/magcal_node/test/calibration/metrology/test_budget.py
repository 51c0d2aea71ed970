"""The uncertainty budget: closed-form sensitivities against finite differences, and its lines.

A sensitivity is checked by refitting the same noisy readings against a coil (or a scalar
reference) whose error is stepped by a small amount: the fitted parameters must move by the
closed-form ``J`` times the step.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from magcal_node.calibration import CalibrationData, fit, format_summary
from magcal_node.calibration.errors import CertificateError, MagcalError
from magcal_node.calibration.metrology.budget import (build_budget, COIL_ANGLES, COIL_CONSTANT,
                                                      COIL_DRIFT, coil_matrix, COIL_RESIDUAL,
                                                      coil_sensitivities, drift_sensitivity,
                                                      INADEQUACY, REFERENCE_ACCURACY,
                                                      REFERENCE_GRADIENT, scalar_sensitivity, STAT)
from magcal_node.calibration.metrology.certificate import (certificate_from_mapping,
                                                           CoilCertificate, ScalarCertificate)
from magcal_node.calibration.models.geometry import nonorthogonality_matrix

FIELD = 50e-6
NOISE = 0.2e-9


def _coil_fit(directions, matrix, offset, constants, angles, residual, rng_seed=3):
    """Fit readings of a sensor (M, b) in a coil with these errors, same noise every time."""
    command = FIELD * directions
    produced = command @ coil_matrix(constants, angles).T + residual
    raw = produced @ np.linalg.inv(matrix).T + offset
    raw = raw + NOISE * np.random.default_rng(rng_seed).standard_normal(raw.shape)
    result = fit(CalibrationData(raw, reference_vector=command), method='vector')
    assert result.success, result.message
    return result


@pytest.mark.parametrize('line, step', [(COIL_CONSTANT, 1e-5), (COIL_ANGLES, 1e-5),
                                        (COIL_RESIDUAL, 1e-9)])
def test_coil_sensitivity_matches_finite_difference(sphere_directions, linear_truth, line,
                                                    step):
    matrix, offset = linear_truth
    zero = np.zeros(3)
    base = _coil_fit(sphere_directions, matrix, offset, zero, zero, zero)
    closed = coil_sensitivities(base.matrix)[line]
    for j in range(3):
        delta = np.zeros(3)
        delta[j] = step
        kwargs = {COIL_CONSTANT: (delta, zero, zero), COIL_ANGLES: (zero, delta, zero),
                  COIL_RESIDUAL: (zero, zero, delta)}[line]
        moved = _coil_fit(sphere_directions, matrix, offset, *kwargs)
        numeric = (moved.parameters - base.parameters) / step
        scale = np.max(np.abs(closed[:, j]))
        assert scale > 0.0
        # first order: the second-order remainder is ~step relative
        assert_allclose(numeric, closed[:, j], rtol=0, atol=1e-3 * scale)


def test_scalar_accuracy_sensitivity_matches_finite_difference(sphere_directions,
                                                               linear_truth):
    matrix, offset = linear_truth
    raw = FIELD * sphere_directions @ np.linalg.inv(matrix).T + offset
    raw = raw + NOISE * np.random.default_rng(5).standard_normal(raw.shape)
    step = 1e-9

    def fitted(reading):
        data = CalibrationData(raw, reference_scalar=np.full(len(raw), reading))
        result = fit(data, method='scalar')
        assert result.success, result.message
        return result

    base, moved = fitted(FIELD), fitted(FIELD + step)
    numeric = (moved.parameters - base.parameters) / step
    closed = scalar_sensitivity(base)
    assert_allclose(numeric, closed, rtol=0, atol=1e-4 * np.max(np.abs(closed)))
    assert np.all(closed[-3:] == 0.0)      # an absolute error leaves the offsets


def _coil_certificate(**overrides) -> CoilCertificate:
    doc = {'kind': 'coil', 'coil_constant_std_ppm': [100.0, 100.0, 100.0],
           'nonorthogonality_std_rad': [2e-4, 2e-4, 2e-4],
           'residual_field_std_T': [4e-9, 4e-9, 4e-9],
           'residual_drift_std_T_per_s': [1e-11, 1e-11, 1e-11], 'field_noise_T': 2e-11}
    doc.update(overrides)
    return certificate_from_mapping(doc)


def test_budget_lines_combine_to_the_combined_std(sphere_directions, linear_truth):
    matrix, offset = linear_truth
    zero = np.zeros(3)
    result = _coil_fit(sphere_directions, matrix, offset, zero, zero, zero)
    budget = build_budget(result, _coil_certificate(), duration_s=140.0)
    doc = budget.to_json_dict()
    assert doc['coverage_factor'] == 2.0
    for name in result.parameter_names:
        lines = doc['budget'][name]
        total = np.sqrt(sum(v ** 2 for v in lines.values()))
        assert total == pytest.approx(doc['combined_std'][name], rel=1e-9)
        assert doc['expanded_uncertainty'][name] == pytest.approx(2.0 * total, rel=1e-9)
    # the residual field moves b by M^-1 r: 4 nT on each axis
    assert doc['budget']['b_x'][COIL_RESIDUAL] == pytest.approx(
        4e-9 * np.linalg.norm(np.linalg.inv(result.matrix)[0]), rel=1e-9)
    # the drift over 140 s moves b by its mean change, 1e-11 T/s x 70 s
    assert doc['budget']['b_x'][COIL_DRIFT] == pytest.approx(
        0.7e-9 * np.linalg.norm(np.linalg.inv(result.matrix)[0]), rel=1e-9)
    # coil constants move the diagonal of M one for one, not the offsets
    assert doc['budget']['M_xx'][COIL_CONSTANT] == pytest.approx(1e-4 * abs(result.matrix[0, 0]),
                                                                 rel=1e-9)
    assert doc['budget']['b_x'][COIL_CONSTANT] == 0.0
    # no excess over an unknown noise floor: Type A is all statistical
    assert doc['budget']['b_x'][STAT] == pytest.approx(result.std[9], rel=1e-9)
    assert doc['budget']['b_x'][INADEQUACY] == 0.0


def test_residual_excess_is_its_own_line(sphere_directions, linear_truth):
    matrix, offset = linear_truth
    zero = np.zeros(3)
    command = FIELD * sphere_directions
    raw = command @ np.linalg.inv(matrix).T + offset
    raw = raw + 3 * NOISE * np.random.default_rng(8).standard_normal(raw.shape)
    # the readings claim a third of the noise they have: the excess is model inadequacy
    data = CalibrationData(raw, reference_vector=command, raw_std=np.full(len(raw), NOISE))
    result = fit(data, method='vector')
    budget = build_budget(result, _coil_certificate(), duration_s=0.0)
    doc = budget.to_json_dict()['budget']['b_y']
    ratio = result.noise_floor / result.residual_rms
    assert 0.2 < ratio < 0.5
    assert doc[STAT] == pytest.approx(result.std[10] * ratio, rel=1e-9)
    assert doc[INADEQUACY] == pytest.approx(result.std[10] * np.sqrt(1 - ratio ** 2),
                                            rel=1e-9)
    del zero


def test_summary_prints_a_budget_line_per_quantity(sphere_directions, linear_truth):
    matrix, offset = linear_truth
    zero = np.zeros(3)
    result = _coil_fit(sphere_directions, matrix, offset, zero, zero, zero)
    text = format_summary(result, build_budget(result, _coil_certificate(), duration_s=140.0))
    offset_x = next(line for line in text.splitlines() if line.startswith('offset x '))
    assert '(stat)' in offset_x and '(coil residual field)' in offset_x
    assert '(k=1)' in offset_x and '(k=2)' in offset_x
    assert '(coil constant)' not in offset_x           # zero contributions are left out
    assert sum(line.startswith(('offset ', 'scale ', 'non-orthogonality '))
               for line in text.splitlines()) == 9
    assert 'relative to the reference' not in text


def test_without_certificate_every_output_says_what_it_is_relative_to(sphere_directions,
                                                                      linear_truth):
    matrix, offset = linear_truth
    zero = np.zeros(3)
    result = _coil_fit(sphere_directions, matrix, offset, zero, zero, zero)
    wording = "offsets include the coil's residual field; scales are relative to the coil"
    assert wording in format_summary(result)
    assert wording in result.to_json_dict()['note']


def test_scalar_budget_scales_gains_only(sphere_directions, linear_truth):
    matrix, offset = linear_truth
    raw = FIELD * sphere_directions @ np.linalg.inv(matrix).T + offset
    data = CalibrationData(raw + NOISE * np.random.default_rng(2).standard_normal(raw.shape),
                           reference_scalar=np.full(len(raw), FIELD))
    result = fit(data, method='scalar')
    cert = certificate_from_mapping({'kind': 'scalar', 'accuracy_std_T': 0.1e-9,
                                     'gradient_std_T': 0.5e-9, 'noise_T': 0.1e-9})
    assert isinstance(cert, ScalarCertificate)
    doc = build_budget(result, cert).to_json_dict()['budget']
    assert doc['M_xx'][REFERENCE_ACCURACY] == pytest.approx(
        abs(result.parameter('M_xx')) * 0.1e-9 / FIELD, rel=1e-9)
    assert doc['M_xx'][REFERENCE_GRADIENT] == pytest.approx(
        5 * doc['M_xx'][REFERENCE_ACCURACY], rel=1e-9)
    assert doc['b_z'][REFERENCE_ACCURACY] == 0.0
    assert 'accuracy' in format_summary(result).split('note:')[-1]
    with pytest.raises(CertificateError, match='does not apply to a modulus fit'):
        build_budget(result, _coil_certificate())


@pytest.mark.parametrize('doc, message', [
    ([1, 2], 'a certificate is a mapping'),
    ({'kind': 'helmholtz'}, 'kind must be coil or scalar'),
    ({'kind': 'scalar', 'accuracy_std_T': 1e-10}, 'missing key.*gradient_std_T'),
    ({'kind': 'scalar', 'accuracy_std_T': 1e-10, 'gradient_std_T': 1e-10, 'colour': 1},
     'unknown key.*colour'),
    ({'kind': 'scalar', 'accuracy_std_T': -1e-10, 'gradient_std_T': 1e-10}, 'finite'),
    ({'kind': 'scalar', 'accuracy_std_T': 'x', 'gradient_std_T': 1e-10}, 'must be a number'),
    ({'kind': 'coil', 'coil_constant_std_ppm': [1, 2], 'nonorthogonality_std_rad': [0, 0, 0],
      'residual_field_std_T': [0, 0, 0]}, 'list of 3 numbers'),
])
def test_malformed_certificate_is_one_line_error(doc, message):
    with pytest.raises(CertificateError, match=message) as err:
        certificate_from_mapping(doc)
    assert isinstance(err.value, MagcalError) and '\n' not in str(err.value)


def test_certificate_stores_ppm_as_fraction():
    cert = _coil_certificate()
    assert_allclose(cert.coil_constant_std, [1e-4, 1e-4, 1e-4])


def test_orsted_accuracy_sensitivity_matches_finite_difference(sphere_directions):
    gains = np.array([1.0012, 0.9991, 1.0005])
    forward = np.diag(gains) @ nonorthogonality_matrix([3e-4, -2e-4, 1e-4])
    offset = np.array([150e-9, -90e-9, 60e-9])
    raw = FIELD * sphere_directions @ forward.T + offset
    raw = raw + NOISE * np.random.default_rng(6).standard_normal(raw.shape)
    step = 1e-9

    def fitted(reading):
        data = CalibrationData(raw, reference_scalar=np.full(len(raw), reading))
        result = fit(data, model='orsted9', method='orsted')
        assert result.success, result.message
        return result

    base, moved = fitted(FIELD), fitted(FIELD + step)
    numeric = (moved.parameters - base.parameters) / step
    closed = scalar_sensitivity(base)
    sensitivities = [i for i, n in enumerate(base.parameter_names) if n.startswith('S0_')]
    assert np.all(closed[sensitivities] < 0.0)    # a reading too high: gains too small
    assert_allclose(numeric, closed, rtol=0, atol=1e-3 * np.max(np.abs(closed)))


def test_drift_sensitivity_matches_finite_difference(linear_truth, fibonacci):
    matrix, offset = linear_truth
    command = FIELD * fibonacci(200)          # ordered pole to pole: drift aliases into M
    t = 0.7 * np.arange(200)
    noise = NOISE * np.random.default_rng(9).standard_normal((200, 3))

    def fitted(drift):
        raw = (command + t[:, None] * drift) @ np.linalg.inv(matrix).T + offset + noise
        result = fit(CalibrationData(raw, reference_vector=command, time=t), method='vector')
        assert result.success, result.message
        return result

    base = fitted(np.zeros(3))
    closed = drift_sensitivity(base.matrix, command, t)
    step = 1e-12
    for j in range(3):
        drift = np.zeros(3)
        drift[j] = step
        numeric = (fitted(drift).parameters - base.parameters) / step
        assert_allclose(numeric, closed[:, j], rtol=0, atol=1e-3 * np.max(np.abs(closed[:, j])))
    # the mean change moves the offset by M^-1 d T / 2 (T: from the first to the mean time)
    assert_allclose(closed[9:, 0], np.linalg.inv(base.matrix)[:, 0] * t.mean(), rtol=1e-6)
    # and the sequence stepped along z carries a z drift into M: a ramp of d T over the
    # session moves M_zz by a fair share of d T / F, which an offset-only line would miss
    assert abs(closed[8, 2]) > 0.3 * t[-1] / FIELD
