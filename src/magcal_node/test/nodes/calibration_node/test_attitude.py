"""The calibration node's attitude mode on a ROS graph: a vehicle's stream in, a calibration out.

A short synthetic flight (the vehicle of ``test/ingest/test_attitude_samples.py``, smaller):
``sensor_msgs/Imu`` at 100 Hz, ``sensor_msgs/MagneticField`` at 50 Hz and
``sensor_msgs/BatteryState`` at 10 Hz, each with its own stamps, published by the test to a
``calibration_node`` process started with ``reference:=attitude``; the fit comes through
``~/get_calibration`` and is saved by ``~/save_calibration``.
"""

from __future__ import annotations

import datetime
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.field.geomagnetic import igrf_ned, Site

pytestmark = pytest.mark.ros

SITE = Site(55.625, 11.672, 80.0)
DATE = datetime.date(2026, 6, 1)
MOUNTING = Rotation.from_euler('xyz', [4.0, -6.0, 25.0], degrees=True).as_matrix()
A_TRUE = np.array([[1.03, 0.02, -0.01], [0.02, 0.96, 0.015], [-0.01, 0.015, 1.01]]) @ MOUNTING.T
B_TRUE = np.array([9e-6, -14e-6, 6e-6])
C_TRUE = np.array([300e-9, -200e-9, 500e-9])     # [T/A]
TAU_S = 0.15
NOISE_T = 30e-9
T0 = 5000.0
NAME = 'battery_state_current'
SITE_PARAMS = {'site_latitude_deg': SITE.latitude_deg, 'site_longitude_deg': SITE.longitude_deg,
               'site_altitude_m': SITE.altitude_m, 'date': DATE.isoformat()}


def attitude(t: np.ndarray) -> Rotation:
    """Return the attitude [s from the start]: yawing, rolling and pitching."""
    return Rotation.from_euler('ZYX', np.column_stack([
        0.6 * t, np.radians(45.0) * np.sin(0.5 * t + 1), np.radians(50.0) * np.sin(0.7 * t)]))


def current(t: np.ndarray) -> np.ndarray:
    """Return the battery current [A] (BatteryState: negative while discharging)."""
    return -(12.0 + 8.0 * np.sin(2 * math.pi * t / 4.1) + 5.0 * (np.floor(t / 1.7) % 2))


def flight(rng_seed: int, duration_s: float, fixes: bool = False, steady: bool = False,
           t0: float = T0) -> list[tuple[float, str, np.ndarray]]:
    """Return the messages (stamp [s], topic, values) of a flight, in stamp order.

    The battery's voltage [V] varies apart from its current and couples to nothing; with
    ``fixes``, a NavSatFix at the site every second; ``steady``: the current held at -12 A.
    """
    rng = np.random.default_rng(rng_seed)
    field = igrf_ned(SITE, DATE)
    world = np.array([field[1], field[0], -field[2]])
    t_mag = np.arange(0.0, duration_s, 0.02)
    t_att = np.arange(-0.5, duration_s + 0.5, 0.01) + 0.004
    t_cur = np.arange(-2.0, duration_s + 2.0, 0.1) + 0.03
    # BatteryState carries float32; between its samples the current is their linear
    # interpolation, as the fit assumes.
    u = (np.full(t_cur.size, -12.0) if steady else current(t_cur)).astype(np.float32)
    u = u.astype(float)
    raw = (attitude(t_mag).inv().apply(world) @ A_TRUE.T + B_TRUE
           + np.outer(np.interp(t_mag - TAU_S, t_cur, u), C_TRUE)
           + rng.normal(scale=NOISE_T, size=(t_mag.size, 3)))
    out = [(t0 + t, 'mag', v) for t, v in zip(t_mag, raw)]
    out += [(t0 + t, 'imu', q) for t, q in zip(t_att, attitude(t_att).as_quat())]
    volts = 15.0 + 0.8 * np.sin(2 * math.pi * t_cur / 5.3 + 0.5)
    out += [(t0 + t, 'battery', np.array([v, w])) for t, v, w in zip(t_cur, u, volts)]
    if fixes:
        site = np.array([SITE.latitude_deg, SITE.longitude_deg, SITE.altitude_m])
        out += [(t0 + t, 'fix', site) for t in np.arange(-1.0, duration_s + 1.0, 1.0)]
    return sorted(out, key=lambda m: m[0])


def _stamp(msg, t: float) -> None:
    msg.header.stamp.sec = int(t)
    msg.header.stamp.nanosec = int(round((t % 1.0) * 1e9)) % 1_000_000_000


class Publishers:
    """The vehicle's three publishers: /imu/mag, /imu/data and /battery_state."""

    def __init__(self, node) -> None:
        from sensor_msgs.msg import BatteryState, Imu, MagneticField, NavSatFix

        self.pubs = {'mag': node.create_publisher(MagneticField, '/imu/mag', 100),
                     'imu': node.create_publisher(Imu, '/imu/data', 100),
                     'battery': node.create_publisher(BatteryState, '/battery_state', 100),
                     'fix': node.create_publisher(NavSatFix, '/fix', 10)}

    def publish(self, t: float, kind: str, values: np.ndarray) -> None:
        """Publish one message of :func:`flight` (stamp [s], topic, values)."""
        from sensor_msgs.msg import BatteryState, Imu, MagneticField, NavSatFix

        if kind == 'mag':
            msg = MagneticField()
            msg.header.frame_id = 'imu_link'
            msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = map(float, values)
        elif kind == 'imu':
            msg = Imu()
            msg.header.frame_id = 'base_link'
            o = msg.orientation
            o.x, o.y, o.z, o.w = map(float, values)
        elif kind == 'fix':
            msg = NavSatFix()
            msg.status.status = msg.status.STATUS_FIX
            msg.latitude, msg.longitude, msg.altitude = map(float, values)
        else:
            msg = BatteryState()
            msg.current = float(values[0])
            if len(values) > 1:
                msg.voltage = float(values[1])
        _stamp(msg, t)
        self.pubs[kind].publish(msg)


def publish(node, messages, rate_per_s: float = 1500.0) -> None:
    """Publish ``messages`` (see :func:`flight`) at about ``rate_per_s`` [1/s wall]."""
    import rclpy

    sink = Publishers(node)
    time.sleep(1.0)      # discovery: the node's subscriptions match before the first message
    start = time.monotonic()
    for k, (t, kind, values) in enumerate(messages):
        sink.publish(t, kind, values)
        ahead = start + k / rate_per_s - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
        if k % 100 == 0:
            rclpy.spin_once(node, timeout_sec=0.0)


@pytest.fixture
def own_domain(fresh_domain, monkeypatch) -> int:
    """Return a locked ROS domain of this test's own, in the environment (localhost only)."""
    domain = fresh_domain()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return domain


def start_node(tmp_path, log: str = 'calibration_node', **params):
    """Start a calibration node in attitude mode on /imu/mag; return its NodeProcess."""
    from magcal_node.cli.ros_graph import NodeProcess, ros_args

    params = {'reference': 'attitude', 'attitude_topic': '/imu/data', 'output_dir':
              str(tmp_path), 'attitude_std_deg': 0.0, 'field_model_std_T': 0.0,
              **SITE_PARAMS, **params}
    return NodeProcess(log, 'magcal_node', 'calibration_node',
                       ros_args('calibration_node', '', params, {'magnetic_field': '/imu/mag'}),
                       tmp_path / 'logs', env=dict(os.environ))


def wait_for_status(node, statuses, predicate, timeout_s: float):
    from magcal_node.cli.ros_graph import spin_for

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        spin_for(node, 0.1)
        if statuses and predicate(statuses[-1]):
            return statuses[-1]
    return statuses[-1] if statuses else None


@pytest.mark.usefixtures('own_domain')
def test_a_vehicle_stream_gives_its_offsets_coupling_and_delay_through_get_calibration(
        tmp_path):
    from sensor_msgs.msg import MagneticField

    from magcal_msgs.msg import CalibrationStatus
    from magcal_msgs.srv import GetCalibration, SaveCalibration
    from magcal_node.calibration import load_calibration
    from magcal_node.cli.ros_graph import call_service, client_node, service_available, \
        spin_until

    # Reliable input: every message the test publishes reaches the fit, however loaded the
    # machine (sensor-data QoS drops them then: 236 of 800 readings once, at load 6 on 2 cores).
    proc = start_node(tmp_path, current_topics=['/battery_state'], fit_period_s=0.0,
                      reliable_input=True)
    try:
        with client_node('vehicle') as node:
            statuses = []
            node.create_subscription(CalibrationStatus, '/calibration_node/status',
                                     statuses.append, 10)
            spin_until(node, lambda: service_available(node, '/calibration_node/get_calibration'),
                       30.0, 'get_calibration', proc.check_running)
            messages = flight(rng_seed=3, duration_s=16.0)
            publish(node, messages)
            sent = sum(1 for m in messages if m[1] == 'mag')
            status = wait_for_status(node, statuses, lambda s: s.samples == sent, 20.0)
            assert status is not None and status.samples == sent, \
                status.message if status else 'no status'
            assert 'attitude mode: readings' in status.message
            response = call_service(node, GetCalibration, '/calibration_node/get_calibration',
                                    GetCalibration.Request(refit=True), timeout=60.0)
            saved = call_service(node, SaveCalibration, '/calibration_node/save_calibration',
                                 SaveCalibration.Request(filename='cal.yaml'), timeout=30.0)
            # The fit in use corrects the stream, its stray field subtracted with the latest
            # current (a steady load here: a changing one's next sample may come after the
            # reading, and the latest held until then is off by its change).
            corrected = []
            node.create_subscription(MagneticField, '/magnetic_field/calibrated',
                                     corrected.append, 1000)
            more = flight(rng_seed=4, duration_s=3.0, steady=True, t0=T0 + 30.0)
            publish(node, more)
            spin_until(node, lambda: len(corrected) >= 100, 10.0, 'corrected readings',
                       proc.check_running)
    finally:
        proc.stop()
    assert response.success, response.message
    cal = response.calibration
    assert cal.method == 'attitude' and cal.header.frame_id == 'imu_link'
    n = len(cal.parameter_names)
    std = dict(zip(cal.parameter_names, np.sqrt(np.diag(np.reshape(cal.covariance, (n, n))))))
    value = dict(zip(cal.parameter_names, cal.parameter_values))
    for i, axis in enumerate('xyz'):
        assert abs(value[f'b_{axis}'] - B_TRUE[i]) < 4 * std[f'b_{axis}'], axis
        key = f'c_{NAME}_{axis}'
        assert abs(value[key] - C_TRUE[i]) < 4 * std[key], key
    assert abs(value[f'tau_{NAME}'] - TAU_S) < 4 * std[f'tau_{NAME}']
    assert np.allclose(np.reshape(cal.matrix, (3, 3)), np.linalg.inv(A_TRUE), atol=2e-3)
    assert saved.success, saved.message
    loaded = load_calibration(saved.path)
    assert loaded.method == 'attitude'
    assert np.array_equal(loaded.parameters, np.array(cal.parameter_values))
    assert [t.source for t in loaded.interference] == ['/battery_state:current']
    modulus = np.linalg.norm(igrf_ned(SITE, DATE))
    field = np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z]
                      for m in corrected])
    error = np.abs(np.linalg.norm(field, axis=1) - modulus)
    assert np.median(error) < 3 * NOISE_T, np.median(error)
    # Without the stray field's subtraction (12 A) the same readings are far off.
    raw = np.array([v for _, kind, v in more if kind == 'mag'])
    plain = np.linalg.norm((raw - cal.offset) @ np.reshape(cal.matrix, (3, 3)).T, axis=1)
    assert np.median(np.abs(plain - modulus)) > 10 * NOISE_T


@pytest.mark.usefixtures('own_domain')
def test_an_attitude_topic_of_another_type_is_named_with_the_types_there_are(tmp_path):
    from std_msgs.msg import String

    from magcal_msgs.msg import CalibrationStatus
    from magcal_msgs.srv import GetCalibration
    from magcal_node.cli.ros_graph import call_service, client_node, service_available, \
        spin_until

    proc = start_node(tmp_path)
    try:
        with client_node('wrong_attitude') as node:
            node.create_publisher(String, '/imu/data', 10)
            statuses = []
            node.create_subscription(CalibrationStatus, '/calibration_node/status',
                                     statuses.append, 10)
            spin_until(node, lambda: service_available(node, '/calibration_node/get_calibration'),
                       30.0, 'get_calibration', proc.check_running)
            status = wait_for_status(node, statuses, lambda s: 'error: ' in s.message, 15.0)
            response = call_service(node, GetCalibration, '/calibration_node/get_calibration',
                                    GetCalibration.Request(refit=True), timeout=30.0)
    finally:
        proc.stop()
    expected = ('attitude topic /imu/data is std_msgs/msg/String, not one of '
                'sensor_msgs/msg/Imu, geometry_msgs/msg/QuaternionStamped, '
                'geometry_msgs/msg/PoseStamped, nav_msgs/msg/Odometry')
    assert status is not None and expected in status.message, status
    assert not response.success and expected in response.message, response.message


@pytest.mark.usefixtures('own_domain')
def test_magcal_calibrate_refuses_an_attitude_topic_of_another_type_in_one_line():
    import rclpy
    from sensor_msgs.msg import Imu, MagneticField
    from std_msgs.msg import String

    from magcal_node.cli.ros_graph import client_node

    with client_node('wrong_attitude_cli') as node:
        node.create_publisher(MagneticField, '/imu/mag', 10)
        node.create_publisher(String, '/imu/data', 10)
        node.create_publisher(Imu, '/ahrs/imu', 10)
        proc = subprocess.Popen(
            [sys.executable, '-m', 'magcal_node.cli', 'calibrate', '--attitude', '/imu/data',
             '--site', '55.6,11.7', '--topic-wait', '5'], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=dict(os.environ))
        end = time.monotonic() + 30.0
        while proc.poll() is None and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        _, stderr = proc.communicate(timeout=10)
    assert proc.returncode == 1
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert ('attitude topic /imu/data is std_msgs/msg/String, not an attitude type '
            '(sensor_msgs/msg/Imu, ') in lines[0]
    assert lines[0].endswith('attitude topics seen: /ahrs/imu'), lines[0]


class Vehicle:
    """The flight of :func:`flight` as a stream, its load held steady until ``varying``."""

    def __init__(self, rng_seed: int) -> None:
        self.rng = np.random.default_rng(rng_seed)
        field = igrf_ned(SITE, DATE)
        self.world = np.array([field[1], field[0], -field[2]])
        self.k = 0
        self.varying = False
        self.u_t: list[float] = []
        self.u_v: list[float] = []

    def step(self) -> list[tuple[float, str, np.ndarray]]:
        """Advance 10 ms; return the messages (stamp [s], topic, values) of that step."""
        t = 0.01 * self.k
        self.k += 1
        out = [(T0 + t + 0.004, 'imu', attitude(np.array([t + 0.004])).as_quat()[0])]
        if self.k % 10 == 4:
            u = float(np.float32(current(np.array([t]))[0] if self.varying else -12.0))
            self.u_t.append(t)
            self.u_v.append(u)
            out.append((T0 + t, 'battery', np.array([u])))
        if self.k % 2 == 0 and self.u_t and t - TAU_S >= self.u_t[0]:
            stray = np.interp(t - TAU_S, self.u_t, self.u_v) * C_TRUE
            raw = (attitude(np.array([t])).inv().apply(self.world)[0] @ A_TRUE.T + B_TRUE
                   + stray + self.rng.normal(scale=NOISE_T, size=3))
            out.append((T0 + t, 'mag', raw))
        return out


@pytest.mark.usefixtures('own_domain')
def test_magcal_calibrate_asks_for_the_load_to_vary_then_commits_once_nothing_is_open(
        tmp_path):
    """A steady load first: the guidance asks for the motors; once they vary, it commits."""
    import json

    import rclpy

    from magcal_msgs.msg import CalibrationStatus
    from magcal_node.cli.ros_graph import client_node
    from magcal_node.ingest.attitude_samples import LOAD

    out = tmp_path / 'cal.yaml'
    vehicle = Vehicle(rng_seed=5)
    with client_node('vehicle_stream') as node:
        statuses = []
        node.create_subscription(CalibrationStatus, '/magcal_calibrate/status',
                                 statuses.append, 10)
        sink = Publishers(node)
        proc = subprocess.Popen(
            [sys.executable, '-m', 'magcal_node.cli', 'calibrate', '--attitude', '/imu/data',
             '--current', '/battery_state', '--site', '55.625,11.672,80', '--date',
             DATE.isoformat(), '--attitude-std', '0', '--field-model-std', '0', '--json',
             '--out', str(out), '--timeout', '50'], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=dict(os.environ))
        asked = None
        start = time.monotonic()
        try:
            while proc.poll() is None and time.monotonic() - start < 60.0:
                for stamp, kind, values in vehicle.step():
                    sink.publish(stamp, kind, values)
                rclpy.spin_once(node, timeout_sec=0.004)
                if asked is None and statuses and statuses[-1].running_residual > 0.0 \
                        and f'next: {LOAD}' in statuses[-1].message:
                    asked = statuses[-1].message   # a fit says so: the motors run now
                    vehicle.varying = True
            stdout, stderr = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert asked is not None and ('the coupling of /battery_state:current is still '
                                  'undetermined') in asked, asked
    assert proc.returncode == 0, stderr
    result = json.loads(stdout)
    assert result['success'] and result['method'] == 'attitude'
    assert result['guidance'] == [] and f'c_{NAME}' not in result['unobservable']
    for i, axis in enumerate('xyz'):
        key = f'c_{NAME}_{axis}'
        assert abs(result['parameters'][key] - C_TRUE[i]) < 4 * result['std'][key], key
    assert [t['source'] for t in result['interference']] == ['/battery_state:current']
    assert out.is_file() and result['path'] == str(out.resolve())


@pytest.mark.usefixtures('own_domain')
def test_a_node_killed_mid_flight_resumes_from_its_journal_with_fixes_and_two_channels(
        tmp_path):
    """SIGKILL, then the same journal: every reading the last status counted is back.

    The position comes from a NavSatFix topic (no site), and the second channel is a
    ``TOPIC:FIELD`` (the battery's voltage, typed from the graph) that couples to nothing.
    """
    from magcal_msgs.msg import CalibrationStatus
    from magcal_msgs.srv import GetCalibration
    from magcal_node.cli.ros_graph import call_service, client_node, service_available, \
        spin_until

    params = dict(position_topic='/fix', journal=str(tmp_path / 'flight.journal'),
                  current_topics=['/battery_state', '/battery_state:voltage'],
                  fit_period_s=0.0, date=DATE.isoformat(), reliable_input=True)
    proc = start_node(tmp_path, **params)
    service = '/calibration_node/get_calibration'
    try:
        with client_node('vehicle_journal') as node:
            statuses = []
            node.create_subscription(CalibrationStatus, '/calibration_node/status',
                                     statuses.append, 10)
            spin_until(node, lambda: service_available(node, service), 30.0, service,
                       proc.check_running)
            messages = flight(rng_seed=8, duration_s=16.0, fixes=True)
            publish(node, messages)
            sent = sum(1 for m in messages if m[1] == 'mag')
            before = wait_for_status(node, statuses, lambda s: s.samples == sent, 20.0)
            assert before is not None and before.samples == sent, before
            assert 'positions 0 ' not in before.message, before.message
            proc.process.kill()
            proc.process.wait(timeout=10)
            proc.stop()
            statuses.clear()
            proc = start_node(tmp_path, log='calibration_node_again', **params)
            spin_until(node, lambda: service_available(node, service), 30.0, service,
                       proc.check_running)
            after = wait_for_status(node, statuses, lambda s: True, 10.0)
            response = call_service(node, GetCalibration, service,
                                    GetCalibration.Request(refit=True), timeout=60.0)
    finally:
        proc.stop()
    assert after is not None and after.samples == before.samples, (before, after)
    assert 'positions 0' not in after.message and '/battery_state:voltage 0 values' not in \
        after.message, after.message
    assert response.success, response.message
    cal = response.calibration
    n = len(cal.parameter_names)
    std = dict(zip(cal.parameter_names, np.sqrt(np.diag(np.reshape(cal.covariance, (n, n))))))
    value = dict(zip(cal.parameter_names, cal.parameter_values))
    for i, axis in enumerate('xyz'):
        key = f'c_{NAME}_{axis}'
        assert abs(value[key] - C_TRUE[i]) < 4 * std[key], key
        key = f'c_battery_state_voltage_{axis}'
        assert abs(value[key]) < 4 * std[key], key
