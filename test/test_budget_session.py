"""End to end: a live coil session with a reference certificate reports a budget that holds.

``magcal session --coil-config C --reference-certificate cert.yaml --json`` with a simulated
coil whose errors lie within about one standard uncertainty of the certificate
(``config/coil_certificate.yaml``), and a linear sensor of known truth: the sensor's true
offsets, scales and angles must lie inside the expanded (k=2) uncertainty the session
reports, although the coil's errors put them tens of statistical sigma away.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess

import numpy as np
import pytest
import yaml

from magcal_node.sensor.model import calibration_truth, SensorConfig
from test_live_session import SENSOR as LIVE_SENSOR

#: Every test here runs nodes on the graph.
pytestmark = pytest.mark.ros

REPO = pathlib.Path(__file__).resolve().parents[1]
CERTIFICATE = REPO / 'src' / 'magcal_node' / 'config' / 'coil_certificate.yaml'
#: 100 steps (70 s of sim time) at 5x: on this loaded 2-core machine a 200-step session at 10x
#: left the calibration node 4.5 minutes behind its readings (measured).
STEPS = 100
SPEED = ('--speed', '5')

#: The live-session tests' linear sensor (the 12-parameter model is exact, the truth known).
SENSOR = LIVE_SENSOR

#: The coil's errors, each within 1.1 standard uncertainties of the certificate (100 ppm,
#: 2e-4 rad, 4 nT, a drift of 2e-11 T/s: this sinusoid's fastest is 2.1e-11 T/s), none equal
#: to the simulated coil's defaults. A draw from the certificate would leave some of nine
#: quantities outside k=2 by design (each 4.5 % of the time); these are a fixed, likely coil.
COIL = {
    'coil_constant_error_ppm': [-90.0, 110.0, 70.0],
    'coil_nonorthogonality_rad': [-1.5e-4, 2.0e-4, 1.0e-4],
    'residual_field_T': [-4.0e-9, 3.0e-9, 2.0e-9],
    'residual_drift_amplitude_T': [1.0e-9, -1.0e-9, 0.5e-9],
    'residual_drift_period_s': 300.0,
    'residual_random_walk_T_per_sqrt_s': 2.0e-11,
    'field_noise_T': 2.0e-11,
}


def _truth() -> dict[str, float]:
    """Return the sensor's true offsets [T], scale errors [1] and angles [rad] by name."""
    truth = calibration_truth(SensorConfig.from_mapping(SENSOR))
    forward = np.linalg.inv(truth.matrix)
    scale = np.linalg.norm(forward, axis=1)
    unit = forward / scale[:, None]
    out = {}
    for i, axis in enumerate('xyz'):
        out[f'offset {axis}'] = float(truth.offset[i])
        out[f'scale {axis}'] = float(scale[i] - 1.0)
    for (i, j), pair in zip(((0, 1), (0, 2), (1, 2)), ('xy', 'xz', 'yz')):
        out[f'non-orthogonality {pair}'] = float(np.arcsin(unit[i] @ unit[j]))
    return out


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('budget_session')
    (tmp / 'sensor.yaml').write_text(yaml.safe_dump(SENSOR))
    (tmp / 'coil.yaml').write_text(yaml.safe_dump(COIL))
    out = subprocess.run(
        [str(REPO / 'magcal'), 'session', '--sensor-config', str(tmp / 'sensor.yaml'),
         '--coil-config', str(tmp / 'coil.yaml'), '--reference-certificate', str(CERTIFICATE),
         '--steps', str(STEPS), *SPEED, '--json', '--out', str(tmp / 'cal.yaml'),
         '--domain-id', os.environ['ROS_DOMAIN_ID'], '--log-dir', str(tmp / 'logs')],
        capture_output=True, text=True, timeout=600, cwd=tmp)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout), yaml.safe_load((tmp / 'cal.yaml').read_text())


def test_session_reports_a_budget_that_covers_the_sensor_truth(session):
    session = session[0]
    assert session['success'] and session['method'] == 'vector'
    assert session['coverage_factor'] == 2.0
    assert 'coil reference certificate' in session['note']
    for name in session['parameters']:
        lines = session['budget'][name]
        assert {'stat', 'coil constant', 'coil residual field'} <= set(lines)
        assert session['expanded_uncertainty'][name] == pytest.approx(
            2.0 * session['combined_std'][name])
    quantities = session['quantities']
    truth = _truth()
    assert set(truth) <= set(quantities)
    for name, true in truth.items():
        error = quantities[name]['value'] - true
        assert abs(error) <= quantities[name]['expanded_uncertainty'], (name, error,
                                                                        quantities[name])
    # the coil's residual field is in the offsets, far beyond their statistical 1-sigma
    for axis in 'xyz':
        error = abs(quantities[f'offset {axis}']['value'] - truth[f'offset {axis}'])
        assert error > 5.0 * session['budget'][f'b_{axis}']['stat']


def test_the_node_saves_the_budget_with_the_calibration(session):
    """The session gives the node its certificate: ~/save_calibration writes the budget."""
    doc, saved = session
    names = saved['parameter_names']
    combined = np.array(saved['combined_covariance'])
    statistical = np.array(saved['covariance'])
    assert combined.shape == statistical.shape == (len(names), len(names))
    assert np.all(np.diag(combined) > np.diag(statistical))
    assert 'coil reference certificate' in saved['uncertainty_note']
    offsets = calibration_truth(SensorConfig.from_mapping(SENSOR)).offset
    for i, axis in enumerate('xyz'):
        name = f'b_{axis}'
        k = names.index(name)
        assert saved['expanded_uncertainty'][name] == pytest.approx(
            2.0 * np.sqrt(combined[k, k]), rel=1e-9)
        assert abs(saved['parameters'][k] - offsets[i]) <= saved['expanded_uncertainty'][name]
        # the same fit and certificate as the session's JSON: the residual field's line,
        # which depends on M alone, is the same number
        assert saved['budget'][name]['coil residual field'] == pytest.approx(
            doc['budget'][name]['coil residual field'], rel=1e-9)


def test_a_node_with_a_certificate_that_does_not_load_stops_with_one_line(tmp_path):
    bad = tmp_path / 'cert.yaml'
    bad.write_text('kind: helmholtz\n')
    node = REPO / 'install' / 'magcal_node' / 'lib' / 'magcal_node' / 'calibration_node'
    out = subprocess.run([str(node), '--ros-args', '-p', f'reference_certificate:={bad}'],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 1
    lines = [line for line in (out.stdout + out.stderr).splitlines() if line.strip()]
    assert len(lines) == 1 and 'kind must be coil or scalar' in lines[0], lines
