"""magcal_msgs/Calibration carries the uncertainty budget; its fields are empty without one.

The budget's lines, each parameter's std per line, the combined and expanded uncertainty and
the coverage factor, equal to the budget's own.
"""

from __future__ import annotations

import pathlib

from builtin_interfaces.msg import Time
import numpy as np
from numpy.testing import assert_allclose

from magcal_node.calibration import CalibrationData, fit
from magcal_node.ingest.certificate_file import (budget_file_keys, budget_outputs,
                                                 load_certificate)
from magcal_node.ros.conversions import budget_from_msg, result_to_msg

CONFIG = pathlib.Path(__file__).resolve().parents[2] / 'config'


def _modulus_fit():
    rng = np.random.default_rng(3)
    directions = rng.standard_normal((80, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    raw = 48e-6 * directions / np.array([1.001, 0.999, 1.002]) + np.array([1e-7, -2e-7, 3e-8])
    raw += 1e-9 * rng.standard_normal(raw.shape)
    data = CalibrationData(raw)
    return data, fit(data, field=48e-6)


def test_the_message_carries_the_budget_the_file_carries():
    data, result = _modulus_fit()
    certificate = load_certificate(CONFIG / 'modulus_certificate.yaml')
    budget, keys = budget_outputs(result, certificate, 'modulus_certificate.yaml', data=data)
    msg = result_to_msg(result, Time(sec=5), budget_file_keys(budget, keys))
    lines = list(budget.contributions)
    assert list(msg.budget_lines) == lines == ['stat', 'model inadequacy', 'field modulus']
    names = list(msg.parameter_names)
    std = np.asarray(msg.budget_std).reshape(len(names), len(lines))
    for j, line in enumerate(lines):
        assert_allclose(std[:, j], np.sqrt(np.diag(budget.contributions[line])), rtol=1e-15)
    assert_allclose(msg.combined_std, budget.combined_std, rtol=1e-15)
    assert_allclose(msg.expanded_uncertainty, budget.expanded_uncertainty, rtol=1e-15)
    assert msg.coverage_factor == 2.0
    assert list(msg.budget_notes) == budget.notes
    back = budget_from_msg(msg)
    json_keys = budget.to_json_dict()
    for key in ('budget', 'combined_std', 'expanded_uncertainty', 'coverage_factor',
                'budget_notes'):
        assert back[key] == json_keys[key], key


def test_without_a_budget_the_fields_are_empty():
    _, result = _modulus_fit()
    msg = result_to_msg(result, Time(sec=5))
    assert (list(msg.budget_lines), list(msg.budget_std), list(msg.combined_std)) == (
        [], [], [])
    assert msg.coverage_factor == 0.0 and budget_from_msg(msg) is None
