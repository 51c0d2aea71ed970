"""``magcal calibrate`` end to end: a hand-turned hard-iron sensor's stream, a separate process.

The sensor is an in-test generator (no ROS node): a 50 uT field turned smoothly at random,
with pauses, through a known soft iron ``SOFT`` and hard iron ``OFFSET`` plus white noise,
published as ``sensor_msgs/MagneticField`` on ``/imu/mag``. Stamps run ``SPEED`` times faster
than the wall clock (what the node sees is the stamps: turning rate and noise come from them).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytestmark = pytest.mark.ros

FIELD = 50e-6
OFFSET = np.array([12e-6, -7e-6, 20e-6])
SOFT = np.array([[1.04, 0.02, -0.01], [0.02, 0.97, 0.015], [-0.01, 0.015, 1.01]])
NOISE = 30e-9
SPEED = 5.0
RATE_HZ = 100.0


class HandTurned:
    """Readings of a sensor turned by hand: smooth random angular velocity, pauses."""

    def __init__(self, rng_seed: int) -> None:
        self.rng = np.random.default_rng(rng_seed)
        self.attitude = Rotation.identity()
        self.omega = np.zeros(3)
        self.t = 1000.0

    def next(self, dt: float) -> tuple[float, np.ndarray]:
        """Advance ``dt`` [s of stamp time]; return (stamp [s], raw [T])."""
        self.t += dt
        moving = (self.t % 3.0) < 2.4            # 2.4 s of turning, then a 0.6 s pause
        # Ornstein-Uhlenbeck angular velocity, ~1 rad/s rms while moving.
        self.omega += -self.omega * dt / 0.5 + self.rng.normal(scale=math.sqrt(dt), size=3)
        omega = self.omega if moving else np.zeros(3)
        self.attitude = Rotation.from_rotvec(omega * dt) * self.attitude
        field = self.attitude.inv().apply([FIELD * 0.4, 0.0, FIELD * math.sqrt(0.84)])
        raw = SOFT @ field + OFFSET + self.rng.normal(scale=NOISE, size=3)
        return self.t, raw


@pytest.fixture
def own_domain(fresh_domain, monkeypatch) -> int:
    """Return a ROS domain of this test's own (locked, checked free), put in the environment.

    The test's own node (``client_node`` reads the environment) and the ``magcal calibrate``
    it starts share it. The lock holds it until the test ends, and the worker's run domain is
    back in the environment then. (The session's ``_private_domain``, used here before, locked
    nothing and left its domain in the worker's environment: a later test of that worker then
    ran its session on a domain another harness held, "ROS domain 1 is in use by
    /test_harness_8284", 17 Dec 2026.)
    """
    domain = fresh_domain()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    return domain


def _calibrate(args, env) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'magcal_node.cli', 'calibrate', *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                            stdin=subprocess.DEVNULL, text=True)


def _turn_until_done(node, pub, sensor: HandTurned, proc: subprocess.Popen, kept: list,
                     interrupt_at: int) -> tuple[str, str]:
    """Publish ``sensor``'s readings on ``pub`` until ``proc`` ends (55 s of wall time at most).

    Ctrl-C once, when the node's status (``kept``: its sample counts) reaches
    ``interrupt_at`` samples; return ``proc``'s (stdout, stderr), killing it if it is left.
    """
    import signal

    import rclpy
    from sensor_msgs.msg import MagneticField

    interrupted = False
    end = time.monotonic() + 55.0
    try:
        while proc.poll() is None and time.monotonic() < end:
            if not interrupted and kept and kept[-1] >= interrupt_at:    # Ctrl-C mid-way
                proc.send_signal(signal.SIGINT)
                interrupted = True
            stamp, raw = sensor.next(SPEED / RATE_HZ)
            msg = MagneticField()
            msg.header.stamp.sec = int(stamp)
            msg.header.stamp.nanosec = int((stamp % 1.0) * 1e9) % 1_000_000_000
            msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (
                float(v) for v in raw)
            pub.publish(msg)
            rclpy.spin_once(node, timeout_sec=1.0 / RATE_HZ)
        return proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.usefixtures('own_domain')
def test_calibrate_commits_a_fit_of_a_hand_turned_hard_iron_sensor(tmp_path):
    import rclpy
    from sensor_msgs.msg import MagneticField

    from magcal_node.cli.ros_graph import client_node

    env = dict(os.environ)
    out = tmp_path / 'cal.yaml'
    sensor = HandTurned(rng_seed=7)
    with client_node('hand_turned_sensor') as node:
        pub = node.create_publisher(MagneticField, '/imu/mag', 100)
        proc = _calibrate(['--topic', '/imu/mag', '--field', '50uT', '--inclination', '70',
                           '--coverage', '0.8', '--json', '--out', str(out),
                           '--timeout', '40'], env)
        try:
            next_at = time.monotonic()
            end = next_at + 55.0
            while proc.poll() is None and time.monotonic() < end:
                stamp, raw = sensor.next(SPEED / RATE_HZ)
                msg = MagneticField()
                msg.header.frame_id = 'imu_link'
                msg.header.stamp.sec = int(stamp)
                msg.header.stamp.nanosec = int(round((stamp % 1.0) * 1e9)) % 1_000_000_000
                msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (
                    float(v) for v in raw)
                pub.publish(msg)
                next_at += 1.0 / RATE_HZ
                rclpy.spin_once(node, timeout_sec=max(0.0, next_at - time.monotonic()))
            stdout, stderr = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, stderr
    result = json.loads(stdout)
    assert result['success'] and result['method'] == 'scalar'
    assert result['live_coverage'] >= 0.8 and sum(result['coverage_cells']) > 100
    offset = np.array(result['offset_T'])
    sigma = np.array([result['std'][f'b_{a}'] for a in 'xyz'])
    assert np.all(np.abs(offset - OFFSET) < 4.0 * sigma), (offset - OFFSET, sigma)
    assert 0.0 < result['heading_error_deg'] < 1.0
    assert out.is_file() and result['path'] == str(out.resolve())
    from magcal_node.calibration import load_calibration
    assert np.allclose(load_calibration(out).offset, offset, rtol=0, atol=1e-15)


@pytest.mark.usefixtures('own_domain')
def test_a_topic_that_is_not_magnetic_field_gets_one_line_naming_those_there_are():
    import rclpy
    from sensor_msgs.msg import MagneticField
    from std_msgs.msg import String

    from magcal_node.cli.ros_graph import client_node

    env = dict(os.environ)
    with client_node('other_topics') as node:
        node.create_publisher(String, '/imu/mag', 10)
        node.create_publisher(MagneticField, '/robot/mag', 10)
        started = time.monotonic()
        proc = _calibrate(['--topic', '/imu/mag', '--field', '50uT'], env)
        while proc.poll() is None and time.monotonic() - started < 30.0:
            rclpy.spin_once(node, timeout_sec=0.1)
        stdout, stderr = proc.communicate(timeout=10)
    assert proc.returncode == 1
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert 'std_msgs/msg/String, not sensor_msgs/msg/MagneticField' in lines[0]
    assert 'MagneticField topics seen: /robot/mag' in lines[0]
    assert time.monotonic() - started < 20.0


def test_a_coil_mode_node_with_readings_but_no_coil_suggests_free_mode(node_group):
    import rclpy
    from sensor_msgs.msg import MagneticField

    from magcal_msgs.msg import CalibrationStatus
    from magcal_node.cli.ros_graph import client_node

    node_group.start('calibration_node', 'magcal_node', 'calibration_node')
    sensor = HandTurned(rng_seed=3)
    statuses = []
    with client_node('no_coil_sensor') as node:
        pub = node.create_publisher(MagneticField, '/magnetic_field', 100)
        node.create_subscription(CalibrationStatus, '/calibration_node/status',
                                 statuses.append, 10)
        end = time.monotonic() + 40.0
        while time.monotonic() < end and not any(
                'steps:=free' in s.message for s in statuses):
            stamp, raw = sensor.next(0.02)
            msg = MagneticField()
            msg.header.stamp.sec = int(stamp)
            msg.header.stamp.nanosec = int((stamp % 1.0) * 1e9) % 1_000_000_000
            msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (
                float(v) for v in raw)
            pub.publish(msg)
            rclpy.spin_once(node, timeout_sec=0.02)
    hinted = [s for s in statuses if 'steps:=free' in s.message]
    assert hinted, statuses[-1].message if statuses else 'no status'
    assert 'nothing has published field_command' in hinted[0].message
    assert not any('steps:=free' in s.message for s in statuses[:10])   # not at once


@pytest.mark.usefixtures('own_domain')
def test_ctrl_c_fits_with_what_there_is_and_prints_the_heading_error(tmp_path):
    from sensor_msgs.msg import MagneticField

    from magcal_msgs.msg import CalibrationStatus
    from magcal_node.cli.ros_graph import client_node

    env = dict(os.environ)
    out = tmp_path / 'cal.yaml'
    sensor = HandTurned(rng_seed=11)
    with client_node('hand_turned_sensor') as node:
        pub = node.create_publisher(MagneticField, '/imu/mag', 100)
        kept = []
        node.create_subscription(CalibrationStatus, '/magcal_calibrate/status',
                                 lambda m: kept.append(m.samples), 10)
        proc = _calibrate(['--field', '50uT', '--inclination', '60', '--coverage', '1.0',
                           '--out', str(out)], env)
        stdout, stderr = _turn_until_done(node, pub, sensor, proc, kept, 100)
    assert proc.returncode == 0, stderr
    assert 'fitting with the samples so far' in stderr
    assert 'heading error at inclination 60.0 deg:' in stdout
    assert out.is_file() and str(out.resolve()) in stdout


@pytest.mark.usefixtures('own_domain')
def test_a_modulus_certificate_gives_the_free_fit_its_budget(tmp_path):
    """--reference-certificate: the node's free-mode fit has its budget, published and saved.

    The field modulus given (50 uT) known to 200 nT scales every gain by 200 nT / 50 uT: the
    budget's 'field modulus' line of M_ii is |M_ii| * 4e-3, in the JSON, in the YAML the
    node wrote and in the Calibration message it published.
    """
    from sensor_msgs.msg import MagneticField
    import yaml

    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from magcal_msgs.msg import Calibration, CalibrationStatus
    from magcal_node.cli.ros_graph import client_node
    from magcal_node.ros.conversions import budget_from_msg

    certificate = (pathlib.Path(__file__).resolve().parents[1] / 'src' / 'magcal_node'
                   / 'config' / 'modulus_certificate.yaml')
    out = tmp_path / 'cal.yaml'
    sensor = HandTurned(rng_seed=13)
    with client_node('hand_turned_sensor') as node:
        pub = node.create_publisher(MagneticField, '/imu/mag', 100)
        kept = []
        node.create_subscription(CalibrationStatus, '/magcal_calibrate/status',
                                 lambda m: kept.append(m.samples), 10)
        published = []
        node.create_subscription(Calibration, '/magcal_calibrate/calibration',
                                 published.append, QoSProfile(
                                     depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.TRANSIENT_LOCAL))
        proc = _calibrate(['--field', '50uT', '--coverage', '1.0', '--json', '--out', str(out),
                           '--reference-certificate', str(certificate)], dict(os.environ))
        stdout, stderr = _turn_until_done(node, pub, sensor, proc, kept, 150)
    assert proc.returncode == 0, stderr
    result = json.loads(stdout)
    assert published, 'no Calibration message'
    carried = budget_from_msg(published[-1])
    assert carried is not None and list(published[-1].budget_lines) == [
        'stat', 'model inadequacy', 'field modulus']
    assert carried['budget'] == result['budget'] and carried['coverage_factor'] == 2.0
    assert result['coverage_factor'] == 2.0 and 'modulus reference certificate' in result['note']
    line = result['budget']['M_xx']['field modulus']
    assert math.isclose(line, abs(result['parameters']['M_xx']) * 2e-7 / FIELD, rel_tol=1e-9)
    assert result['budget']['b_x']['field modulus'] == 0.0
    saved = yaml.safe_load(out.read_text(encoding='utf-8'))
    assert math.isclose(saved['budget']['M_xx']['field modulus'], line, rel_tol=1e-12)
    assert len(saved['combined_covariance']) == len(result['parameters'])
