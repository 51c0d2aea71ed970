"""The budget of a fit against a field modulus given (the free mode): ``kind: modulus``.

A modulus ``F`` known to ``u`` scales every gain by ``u / F`` as a scalar reference's accuracy
does; checked by refitting the same readings against ``F + u``.
"""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose
import pytest

from magcal_node.calibration import CalibrationData, fit, format_summary
from magcal_node.calibration.errors import CertificateError
from magcal_node.calibration.metrology.budget import build_budget, FIELD_MODULUS, INADEQUACY, STAT
from magcal_node.calibration.metrology.certificate import (certificate_from_mapping,
                                                           ModulusCertificate)
from noisy_design import FIELD, noisy_raw

MODULUS = {'kind': 'modulus', 'modulus_std_T': 2e-7}


def test_a_modulus_certificate_is_read():
    assert certificate_from_mapping(MODULUS) == ModulusCertificate(modulus_std_T=2e-7)
    with pytest.raises(CertificateError, match='missing key'):
        certificate_from_mapping({'kind': 'modulus'})
    with pytest.raises(CertificateError, match='unknown key'):
        certificate_from_mapping({**MODULUS, 'accuracy_std_T': 1e-10})


def test_the_field_modulus_line_is_the_refit_against_the_stepped_modulus(sphere_directions,
                                                                         linear_truth):
    raw = noisy_raw(sphere_directions, linear_truth)
    base = fit(CalibrationData(raw), field=FIELD)
    budget = build_budget(base, certificate_from_mapping(MODULUS))
    assert list(budget.contributions) == [STAT, INADEQUACY, FIELD_MODULUS]
    step = 2e-7
    moved = fit(CalibrationData(raw), field=FIELD + step)
    numeric = moved.parameters - base.parameters
    line = np.sqrt(np.diag(budget.contributions[FIELD_MODULUS]))
    # first order: each parameter moves by its line's 1-sigma per 1-sigma of the modulus
    assert_allclose(np.abs(numeric), line, rtol=0, atol=1e-3 * np.max(line))
    names = base.parameter_names
    assert all(line[i] == 0.0 for i, n in enumerate(names) if n.startswith('b_'))
    assert 'field modulus' in format_summary(base, budget)


def test_a_modulus_certificate_does_not_apply_to_a_vector_fit(sphere_directions,
                                                              linear_truth):
    raw = noisy_raw(sphere_directions, linear_truth)
    result = fit(CalibrationData(raw, reference_vector=FIELD * sphere_directions),
                 method='vector')
    with pytest.raises(CertificateError, match='give a coil certificate'):
        build_budget(result, certificate_from_mapping(MODULUS))
