"""``magcal fit --reference-certificate``: the budget in JSON and text, and bad certificates."""

from __future__ import annotations

import json
import os
import pathlib
import sys

import numpy as np
import pytest
import yaml

_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
try:
    import magcal_node  # noqa: F401
except ImportError:  # a source checkout without the workspace installed
    sys.path.insert(0, _PACKAGE_ROOT)

from magcal_node.calibration import fit  # noqa: E402
from magcal_node.calibration.files.persistence import (load_calibration,  # noqa: E402
                                                       save_calibration)
from magcal_node.cli import main  # noqa: E402
from magcal_node.ingest import load_samples  # noqa: E402
from magcal_node.ingest.certificate_file import (budget_file_keys, budget_outputs,  # noqa: E402
                                                 load_certificate)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from coil_session import coil_csv, OFFSET  # noqa: E402 - beside conftest.py

CONFIG = pathlib.Path(_PACKAGE_ROOT) / 'config'
COIL_CERT = str(CONFIG / 'coil_certificate.yaml')
SCALAR_CERT = str(CONFIG / 'scalar_certificate.yaml')


def test_fit_json_budget_covers_the_truth(tmp_path, capsys):
    assert main(['fit', coil_csv(tmp_path), '--reference-certificate', COIL_CERT,
                 '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['coverage_factor'] == 2.0
    assert 'coil reference certificate' in doc['note']
    for axis, true in zip('xyz', OFFSET):
        name = f'b_{axis}'
        error = doc['parameters'][name] - true
        # the residual field biases the offset far beyond its statistical 1-sigma...
        assert abs(error) > 20 * doc['budget'][name]['stat']
        # ...and inside the expanded uncertainty of the budget
        assert abs(error) < doc['expanded_uncertainty'][name]
        assert doc['budget'][name]['coil residual field'] > 0.0
    assert doc['budget']['M_xx']['coil constant'] > 0.0


def test_fit_json_quantities_cover_the_sensors_offsets_scales_and_angles(tmp_path, capsys):
    """The sensor is ideal but for its offset: true scale errors and angles are zero."""
    assert main(['fit', coil_csv(tmp_path), '--reference-certificate', COIL_CERT,
                 '--json']) == 0
    quantities = json.loads(capsys.readouterr().out)['quantities']
    assert len(quantities) == 9
    for axis, true in zip('xyz', OFFSET):
        offset = quantities[f'offset {axis}']
        assert offset['unit'] == 'T'
        assert offset['expanded_uncertainty'] == pytest.approx(2.0 * offset['combined_std'])
        assert abs(offset['value'] - true) <= offset['expanded_uncertainty']
        scale = quantities[f'scale {axis}']
        # the coil's 120, -80, 50 ppm are in the fitted scale, inside its expanded uncertainty
        assert scale['unit'] == '1' and abs(scale['value']) > 30e-6
        assert abs(scale['value']) <= scale['expanded_uncertainty']
    for pair in ('xy', 'xz', 'yz'):
        angle = quantities[f'non-orthogonality {pair}']
        assert angle['unit'] == 'rad' and abs(angle['value']) <= angle['expanded_uncertainty']


def test_fit_text_has_one_budget_line_per_quantity(tmp_path, capsys):
    assert main(['fit', coil_csv(tmp_path), '--reference-certificate', COIL_CERT]) == 0
    out = capsys.readouterr().out
    offset_y = next(line for line in out.splitlines() if line.startswith('offset y '))
    assert offset_y.endswith('(k=2)') and '(coil residual field)' in offset_y
    assert 'relative to the reference' not in out


def test_fit_without_certificate_says_coefficients_are_relative(tmp_path, capsys):
    path = coil_csv(tmp_path)
    wording = "offsets include the coil's residual field; scales are relative to the coil"
    assert main(['fit', path]) == 0
    assert wording in capsys.readouterr().out
    assert main(['fit', path, '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert wording in doc['note'] and 'budget' not in doc


@pytest.mark.parametrize('text, message', [
    ('kind: coil\n  x: [\n', 'malformed YAML at line 2'),
    ('kind: coil\ncoil_constant_std_ppm: [1, 2, 3]\n', 'missing key'),
    ('- 1\n', 'a certificate is a mapping'),
])
def test_bad_certificate_is_one_line_and_exit_1(tmp_path, capsys, text, message):
    cert = tmp_path / 'cert.yaml'
    cert.write_text(text)
    assert main(['fit', coil_csv(tmp_path), '--reference-certificate', str(cert)]) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and str(cert) in err


def test_scalar_certificate_for_a_vector_fit_is_refused(tmp_path, capsys):
    assert main(['fit', coil_csv(tmp_path), '--reference-certificate', SCALAR_CERT]) == 1
    assert 'does not apply to a vector fit' in capsys.readouterr().err


def test_calibration_file_carries_the_budget_and_reads_back_the_same(tmp_path):
    data = load_samples(coil_csv(tmp_path))
    result = fit(data, method='vector')
    budget, keys = budget_outputs(result, load_certificate(COIL_CERT), COIL_CERT, data=data)
    path = tmp_path / 'cal.yaml'
    save_calibration(path, result, budget_file_keys(budget, keys))
    doc = yaml.safe_load(path.read_text())
    assert np.array_equal(doc['combined_covariance'], budget.combined_covariance)
    assert doc['expanded_uncertainty'] == keys['expanded_uncertainty']
    assert 'coil reference certificate' in doc['uncertainty_note']
    back = load_calibration(path)
    assert np.array_equal(back.parameters, result.parameters)
    assert np.array_equal(back.covariance, result.covariance)
    with pytest.raises(ValueError, match='would replace the calibration'):
        save_calibration(path, result, {'covariance': budget.combined_covariance})
