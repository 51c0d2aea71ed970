"""Restart: a session writes cal.yaml; a corrector started with it corrects with no service call.

What a robot does every day: `magcal session --out cal.yaml` once, then
`magnetometer_corrector` with `calibration_file: cal.yaml` at every boot. Its output must be
what `magcal apply` gives for the same raw readings, and its covariance what a seeded Monte
Carlo of the calibration's parameter uncertainty and the readings' noise gives.
"""

from __future__ import annotations

import csv
import os
import pathlib
import subprocess

import numpy as np
from numpy.testing import assert_allclose
import pytest

from magcal_node.calibration import load_calibration
from magcal_node.cli.ros_graph import spin_until

pytestmark = pytest.mark.ros

REPO = pathlib.Path(__file__).resolve().parents[1]
#: Variance [T^2] of each axis of the published raw readings (0.2 nT rms).
SIGMA_T2 = 4e-20
DRAWS = 20000


def test_corrector_started_with_a_session_file_equals_magcal_apply(node_group, tmp_path):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import MagneticField

    from magcal_node.cli.ros_graph import client_node

    cal = tmp_path / 'cal.yaml'
    session = subprocess.run(
        [str(REPO / 'magcal'), 'session', '--steps', '80', '--out', str(cal),
         '--domain-id', os.environ['ROS_DOMAIN_ID'], '--log-dir', str(tmp_path / 'logs')],
        capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert session.returncode == 0, session.stderr
    result = load_calibration(cal)
    assert result.frame_id, 'the session calibration names its sensor frame'
    node_group.start('magnetometer_corrector', 'magcal_node', 'magnetometer_corrector',
                     params={'calibration_file': str(cal)})
    rng = np.random.default_rng(8)
    raw = rng.normal(size=(20, 3))
    raw *= 50e-6 / np.linalg.norm(raw, axis=1)[:, None]
    stamps = 1000.0 + 0.01 * np.arange(len(raw))
    got: dict[int, MagneticField] = {}
    with client_node('restart_test') as node:
        node.create_subscription(
            MagneticField, '/magnetic_field/calibrated',
            lambda m: got.__setitem__(m.header.stamp.nanosec // 10_000_000, m),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        pub = node.create_publisher(MagneticField, '/magnetic_field',
                                    QoSProfile(depth=100,
                                               reliability=ReliabilityPolicy.RELIABLE))
        spin_until(node, lambda: pub.get_subscription_count() == 1
                   and node.count_publishers('/magnetic_field/calibrated') == 1, 60,
                   'the corrector')

        def publish_missing() -> bool:
            for k, (t, r) in enumerate(zip(stamps, raw)):
                if k not in got:
                    msg = MagneticField()
                    msg.header.frame_id = result.frame_id
                    msg.header.stamp.sec = int(t)
                    msg.header.stamp.nanosec = k * 10_000_000
                    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (
                        float(v) for v in r)
                    msg.magnetic_field_covariance = list((np.eye(3) * SIGMA_T2).ravel())
                    pub.publish(msg)
            return len(got) == len(raw)

        spin_until(node, publish_missing, 60, 'every corrected reading')
    corrected = np.array([[got[k].magnetic_field.x, got[k].magnetic_field.y,
                           got[k].magnetic_field.z] for k in range(len(raw))])
    assert {m.header.frame_id for m in got.values()} == {result.frame_id}

    # The same raw readings through magcal apply, in the corrector's (default) sensor frame.
    table = tmp_path / 'raw.csv'
    with open(table, 'w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(['t', 'bx', 'by', 'bz'])
        for t, r in zip(stamps, raw):
            writer.writerow([repr(float(t))] + [repr(float(v)) for v in r])
    out = tmp_path / 'applied.csv'
    applied = subprocess.run(
        [str(REPO / 'magcal'), 'apply', '--calibration', str(cal), str(table), '--out',
         str(out), '--output-frame', 'sensor', '--units', 'T'],
        capture_output=True, text=True, timeout=300)
    assert applied.returncode == 0, applied.stderr
    with open(out, newline='') as handle:
        rows = list(csv.DictReader(handle))
    want = np.array([[float(row[f'cal_{a}']) for a in 'xyz'] for row in rows])
    assert_allclose(corrected, want, rtol=1e-12, atol=0)
    # Not the fit's own frame: the session's sensor is mounted with a small misalignment.
    assert np.max(np.abs(corrected - result.calibrate(raw))) > 1e-9

    # Covariance of reading 0 against a Monte Carlo of the parameters and the noise.
    draws = rng.multivariate_normal(result.parameters, result.covariance, size=DRAWS)
    noisy = raw[0] + rng.normal(scale=np.sqrt(SIGMA_T2), size=(DRAWS, 3))
    matrices = draws[:, :9].reshape(-1, 3, 3)
    u, _, vt = np.linalg.svd(matrices)
    field = np.einsum('nba,nbc,nc->na', u @ vt, matrices, noisy - draws[:, 9:])
    sampled = np.cov(field.T)
    published = np.array(got[0].magnetic_field_covariance).reshape(3, 3)
    assert_allclose(np.diag(published), np.diag(sampled), rtol=0.1)
    assert np.max(np.abs(published - sampled)) <= 0.1 * np.max(np.diag(sampled))
