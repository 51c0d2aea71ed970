"""``magcal fit``'s rough edges (issue 27): a CSV's frames, and the model a residual asks for.

- ``--frame-id`` and ``--reference-frame-id`` name the frames a CSV cannot carry, so the
  corrector's ``output_frame: reference`` takes the saved calibration as it is; a bag's own
  frames are kept, and a different one is refused.
- ``magcal fit bags/orsted_scalar`` (linear12, residual ~100 x the noise, two temperatures
  that vary by 13 and 19 degC) names ``--model orsted`` in a warning with its code, in the
  summary and the JSON; the fit's numbers are those without the warning.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration import fit, load_calibration
from magcal_node.cli import main
from magcal_node.deploy.correction import Correction, CorrectionError
from magcal_node.ingest import load_samples

BAGS = pathlib.Path(__file__).resolve().parents[4] / 'bags'
FIELD = 50e-6
#: The sensor sits turned by this much in the coil frame (sensor -> reference).
MOUNTING = Rotation.from_euler('xyz', [20.0, -10.0, 35.0], degrees=True).as_matrix()


def _coil_csv(path: pathlib.Path) -> tuple[str, np.ndarray, np.ndarray]:
    """Write a coil CSV of a turned sensor; return its path, the raw readings, the reference."""
    rng = np.random.default_rng(8)
    directions = rng.standard_normal((120, 3))
    reference = FIELD * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    offset = np.array([200e-9, -100e-9, 50e-9])
    raw = reference @ MOUNTING + offset + 0.1e-9 * rng.standard_normal(reference.shape)
    rows = np.column_stack([0.5 * np.arange(120), raw, reference])
    np.savetxt(path, rows, delimiter=',', header='t,bx,by,bz,ref_x,ref_y,ref_z', comments='')
    return str(path), raw, reference


def test_a_csv_fit_told_its_frames_corrects_into_the_reference_frame(tmp_path):
    path, raw, reference = _coil_csv(tmp_path / 'coil.csv')
    plain, named = tmp_path / 'plain.yaml', tmp_path / 'named.yaml'
    assert main(['fit', path, '--out', str(plain)]) == 0
    with pytest.raises(CorrectionError, match='reference frame id'):
        Correction(load_calibration(plain), output_frame='reference')
    assert main(['fit', path, '--frame-id', 'imu_mag', '--reference-frame-id', 'coil',
                 '--out', str(named)]) == 0
    result = load_calibration(named)
    assert (result.frame_id, result.reference_frame_id) == ('imu_mag', 'coil')
    correction = Correction(result, output_frame='reference')
    assert correction.frame_id == 'coil'
    # The output is the field in the coil frame: the mounting applied, not only the soft iron.
    assert_allclose(correction.correct(raw).field, reference, rtol=0, atol=2e-9)


def test_the_frames_reach_the_json(tmp_path, capsys):
    path, _, _ = _coil_csv(tmp_path / 'coil.csv')
    assert main(['fit', path, '--frame-id', 'imu_mag', '--reference-frame-id', 'coil',
                 '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc['frame_id'], doc['reference_frame_id']) == ('imu_mag', 'coil')


@pytest.mark.parametrize('args, words', [
    (['--frame-id', 'other'], "names its frame 'magnetometer' already"),
    (['--reference-frame-id', 'base_link'], 'names its frame'),
    (['--frame-id', '/imu'], 'leading "/"'),
])
def test_a_bags_own_frames_are_kept_and_a_different_one_refused(args, words, capsys):
    assert main(['fit', str(BAGS / 'helmholtz_default'), *args]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err


def test_a_bags_own_frame_given_again_is_accepted(capsys):
    data = load_samples(str(BAGS / 'helmholtz_default'))
    assert main(['fit', str(BAGS / 'helmholtz_default'), '--frame-id', data.frame_id,
                 '--reference-frame-id', data.reference_frame_id, '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['frame_id'] == data.frame_id and doc['success']


def test_a_modulus_file_has_no_reference_frame(tmp_path, capsys):
    path, _, _ = _coil_csv(tmp_path / 'coil.csv')
    columns = np.loadtxt(path, delimiter=',', skiprows=1)[:, :4]
    modulus = tmp_path / 'modulus.csv'
    np.savetxt(modulus, columns, delimiter=',', header='t,bx,by,bz', comments='')
    assert main(['fit', str(modulus), '--field', '50uT', '--reference-frame-id', 'coil']) == 1
    assert 'has none (a modulus fit has no reference frame)' in capsys.readouterr().err


def test_the_orsted_bag_names_the_orsted_model(capsys):
    bag = str(BAGS / 'orsted_scalar')
    assert main(['fit', bag]) == 0
    summary = capsys.readouterr().out
    (line,) = [x for x in summary.splitlines() if '--model orsted' in x]
    assert line.startswith('warning: the residual is ')
    assert 'electronics temperature, sensor temperature and time' in line
    assert main(['fit', bag, '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['model'] == 'linear12' and 'model_suggested' in doc['warning_codes']
    # Only the warning is added: the same fit as the library's, to the last bit.
    plain = fit(load_samples(bag))
    assert_array_equal([doc['parameters'][n] for n in plain.parameter_names],
                       plain.parameters)
    assert 'model_suggested' not in plain.warning_codes
    # The model it names describes the bag: its residual is near the noise floor.
    assert main(['fit', bag, '--model', 'orsted', '--json']) == 0
    orsted = json.loads(capsys.readouterr().out)
    assert orsted['residual_rms_T'] < 2 * orsted['noise_floor_T']
    assert 'model_suggested' not in orsted['warning_codes']


def test_a_coil_bag_at_its_noise_gets_no_model_advice(capsys):
    # helmholtz_default: a cubic non-linearity no Ørsted term has; no advice for it.
    assert main(['fit', str(BAGS / 'helmholtz_default'), '--json']) == 0
    assert 'model_suggested' not in json.loads(capsys.readouterr().out)['warning_codes']
