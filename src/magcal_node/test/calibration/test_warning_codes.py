"""Warning codes: every warning a fit writes carries a code from the one table."""

from __future__ import annotations

import numpy as np

from magcal_node.calibration import CalibrationData, fit
from magcal_node.calibration.warning_codes import WARNING_MESSAGES
from noisy_design import FIELD, noisy_raw


def _coded(result) -> dict[str, str]:
    assert len(result.warning_codes) == len(result.warnings)
    return dict(zip(result.warning_codes, result.warnings))


def test_microtesla_read_as_tesla_has_the_units_code(sphere_directions, linear_truth):
    raw = noisy_raw(sphere_directions, linear_truth) * 1e6
    coded = _coded(fit(CalibrationData(raw), field=FIELD))
    assert 'read as tesla looks like uT' in coded['units_suspect']


def test_tesla_readings_have_no_units_code(sphere_directions, linear_truth):
    result = fit(CalibrationData(noisy_raw(sphere_directions, linear_truth)), field=FIELD)
    assert 'units_suspect' not in result.warning_codes


def test_each_warning_has_its_code_in_order_and_in_the_json(sphere_directions, linear_truth):
    cap = sphere_directions[sphere_directions[:, 2] > 0.8]
    raw = noisy_raw(cap, linear_truth) * 1e6
    data = CalibrationData(raw, reference_vector=FIELD * cap,
                           reference_scalar=np.full(len(cap), FIELD))
    result = fit(data, method='scalar', field=FIELD)
    coded = _coded(result)
    assert coded['field_overrides_reference'] == 'field overrides the reference_scalar column'
    assert 'looks like uT' in coded['units_suspect']
    assert coded['low_coverage'].startswith('field directions cover only')
    assert set(result.warning_codes) <= set(WARNING_MESSAGES)
    out = result.to_json_dict()
    assert out['warning_codes'] == result.warning_codes
    assert out['warnings'] == result.warnings


def test_a_sign_swapped_reference_has_the_code_of_its_kind(sphere_directions, linear_truth):
    commanded = FIELD * sphere_directions
    raw = noisy_raw(sphere_directions, linear_truth)
    swapped = [i for i in range(len(commanded)) if abs(commanded[i, 1]) > 0.3 * FIELD][:3]
    commanded[swapped, 1] *= -1.0
    coded = _coded(fit(CalibrationData(raw, reference_vector=commanded), method='vector'))
    assert coded['reference_sign_contradicted'].startswith('3 samples left out')


def test_dropped_orsted_terms_have_their_codes(sphere_directions, linear_truth):
    raw = noisy_raw(sphere_directions, linear_truth)
    data = CalibrationData(raw, temperature_sensor=np.full(len(raw), 20.0))
    result = fit(data, model='orsted', field=FIELD)
    _coded(result)
    pairs = list(zip(result.warning_codes, result.warnings))
    absent = [text for code, text in pairs if code == 'variable_absent']
    assert sorted(text.split(' in the data')[0] for text in absent) == [
        'no electronics temperature', 'no time']
    dropped = [text for code, text in pairs if code == 'term_dropped']
    assert dropped and all(text.endswith('sensor temperature does not vary')
                           for text in dropped)
