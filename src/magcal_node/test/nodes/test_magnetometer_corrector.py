"""The magnetometer corrector node: frames, the load service, diagnostics, start-up errors.

The nodes run in this process on a private context (no process start-up per case); the
start-up errors run the executable as a process, as a robot would.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import subprocess
import sys
import time

import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration import CalibrationData, fit, load_calibration, save_calibration
from magcal_node.cli import main as magcal
from magcal_node.deploy.correction import Correction
from magcal_node.deploy.regressors import regressor_values

pytestmark = pytest.mark.ros

FIELD_T = 50e-6
SIGMA_T2 = 1e-20
#: The readings of the in-operation cases, and their rate [Hz].
N = 120
RATE_HZ = 50.0


def mounted_fit(mount_deg: float = 90.0, frame_id: str = 'mag0', rng_seed: int = 4):
    """Return a vector fit of a sensor turned ``mount_deg`` about z in the coil frame 'coil'."""
    rng = np.random.default_rng(rng_seed)
    reference = rng.normal(size=(120, 3))
    reference *= FIELD_T / np.linalg.norm(reference, axis=1)[:, None]
    matrix = Rotation.from_euler('z', mount_deg, degrees=True).as_matrix() @ np.array(
        [[1.002, 0.0006, 0.0], [0.0006, 0.999, -0.0008], [0.0, -0.0008, 1.0011]])
    offset = np.array([250e-9, -120e-9, 60e-9])
    noise = rng.normal(scale=1e-9, size=(120, 3))
    raw = np.linalg.solve(matrix, reference.T).T + offset + noise
    result = fit(CalibrationData(raw=raw, reference_vector=reference, frame_id=frame_id),
                 model='linear12', method='vector')
    assert result.success, result.message
    return dataclasses.replace(result, reference_frame_id='coil')


class Graph:
    """Corrector nodes and a test node on one private context and executor."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        domain = 10 + (os.getpid() * 7 + 3) % 90
        rclpy.init(context=self.context, domain_id=domain)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.node = rclpy.create_node('corrector_test', context=self.context)
        self.executor.add_node(self.node)
        self.nodes = [self.node]

    def corrector(self, namespace: str, **params):
        from rclpy.parameter import Parameter

        from magcal_node.nodes.magnetometer_corrector import MagnetometerCorrector

        node = MagnetometerCorrector(
            context=self.context, namespace=namespace,
            parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def spin_until(self, condition, timeout_s: float = 20.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def graph():
    g = Graph()
    yield g
    g.close()


def reading(raw, frame_id='mag0', stamp_s=100.0):
    from sensor_msgs.msg import MagneticField

    msg = MagneticField()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec = int(stamp_s)
    msg.header.stamp.nanosec = int(round((stamp_s % 1) * 1e9))
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (float(v) for v in raw)
    msg.magnetic_field_covariance = list((np.eye(3) * SIGMA_T2).ravel())
    return msg


def stream(graph, namespace):
    """Return (publisher of raw readings, list the corrected readings land in)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import MagneticField

    got = []
    graph.node.create_subscription(MagneticField, f'{namespace}/magnetic_field/calibrated',
                                   got.append,
                                   QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    pub = graph.node.create_publisher(MagneticField, f'{namespace}/magnetic_field', 10)
    assert graph.spin_until(lambda: pub.get_subscription_count() == 1
                            and graph.node.count_publishers(
                                f'{namespace}/magnetic_field/calibrated') == 1)
    return pub, got


def publish_until(graph, pub, got, msg, count):
    assert graph.spin_until(lambda: (pub.publish(msg), len(got) >= count)[1]), len(got)


def test_mounted_90_deg_sensor_frame_keeps_axes_reference_frame_gives_the_coil_field(
        graph, tmp_path):
    result = mounted_fit(90.0)
    path = tmp_path / 'cal.yaml'
    save_calibration(path, result)
    graph.corrector('/s', calibration_file=str(path))
    graph.corrector('/r', calibration_file=str(path), output_frame='reference')
    # The coil's field along its +x: the sensor, turned +90 deg about z, sees it along -y.
    raw = np.array([0.0, -FIELD_T, 0.0]) + result.offset
    for namespace, frame, want, output_frame in (
            ('/s', 'mag0', [0.0, -FIELD_T, 0.0], 'sensor'),
            ('/r', 'coil', [FIELD_T, 0.0, 0.0], 'reference')):
        pub, got = stream(graph, namespace)
        publish_until(graph, pub, got, reading(raw), 1)
        msg = got[0]
        field = np.array([msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z])
        assert msg.header.frame_id == frame
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (100, 0)
        assert_allclose(field, want, atol=FIELD_T * 3e-3)
        expected = Correction(result, output_frame).correct(raw, np.eye(3) * SIGMA_T2)
        assert_allclose(field, expected.field[0], rtol=0, atol=1e-20)
        assert_allclose(np.array(msg.magnetic_field_covariance).reshape(3, 3),
                        expected.covariance[0], rtol=1e-12)


def test_load_calibration_refuses_bad_files_and_keeps_the_old_one(graph, tmp_path):
    from magcal_msgs.srv import LoadCalibration

    first, second = mounted_fit(0.0, rng_seed=4), mounted_fit(0.0, rng_seed=5)
    other_frame = mounted_fit(0.0, frame_id='mag1', rng_seed=6)
    paths = {}
    for name, result in (('first', first), ('second', second), ('other', other_frame)):
        paths[name] = tmp_path / f'{name}.yaml'
        save_calibration(paths[name], result)
    (tmp_path / 'bad.yaml').write_text('model: [linear12\n')
    graph.corrector('/c', calibration_file=str(paths['first']))
    pub, got = stream(graph, '/c')
    raw = np.array([20e-6, -30e-6, 33e-6])
    client = graph.node.create_client(LoadCalibration, '/c/magnetometer_corrector/'
                                      'load_calibration')
    assert graph.spin_until(client.service_is_ready)

    def load(path):
        future = client.call_async(LoadCalibration.Request(path=str(path)))
        assert graph.spin_until(future.done)
        return future.result()

    stamps = iter(range(100, 1000))

    def corrected():
        # A fresh stamp per call: the output of a reading an earlier call sent, still in
        # flight, must not be taken for the answer to this one.
        stamp = next(stamps)
        msg = reading(raw, stamp_s=stamp)

        def answered():
            pub.publish(msg)
            return any(m.header.stamp.sec == stamp for m in got)
        assert graph.spin_until(answered)
        out = next(m for m in got if m.header.stamp.sec == stamp)
        got.clear()
        return np.array([out.magnetic_field.x, out.magnetic_field.y, out.magnetic_field.z])

    want_first = Correction(first).correct(raw).field[0]
    assert_allclose(corrected(), want_first, rtol=0, atol=1e-20)
    for path, fragment in ((tmp_path / 'absent.yaml', 'no such calibration file'),
                           (tmp_path / 'bad.yaml', 'malformed YAML at line'),
                           (tmp_path, 'is a directory'),
                           (paths['other'], "sensor frame 'mag1', the readings are of 'mag0'"),
                           ('', 'no path given')):
        answer = load(path)
        assert not answer.success and fragment in answer.message, answer.message
        assert '\n' not in answer.message
        assert_allclose(corrected(), want_first, rtol=0, atol=1e-20)
    answer = load(paths['second'])
    assert answer.success, answer.message
    assert_allclose(corrected(), Correction(second).correct(raw).field[0], rtol=0, atol=1e-20)


def test_diagnostics_name_the_node_and_say_a_missing_temperature_costs(
        graph, tmp_path, orsted_calibration):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    path = tmp_path / 'orsted.yaml'
    save_calibration(path, orsted_calibration)
    graph.corrector('/o', calibration_file=str(path), diagnostics_period_s=0.2)
    status = []
    graph.node.create_subscription(DiagnosticArray, '/diagnostics',
                                   lambda m: status.extend(m.status), 10)
    pub, got = stream(graph, '/o')
    publish_until(graph, pub, got, reading([20e-6, -30e-6, 33e-6], stamp_s=1500.0), 1)
    assert graph.spin_until(lambda: any('missing' in s.message for s in status))
    last = [s for s in status if 'missing' in s.message][-1]
    assert last.name == '/o/magnetometer_corrector' and last.level == DiagnosticStatus.WARN
    assert 'temperature/sensor missing: reference 20 degC used, covariance widened for ' \
        '10 degC' in last.message
    values = {kv.key: kv.value for kv in last.values}
    assert values['calibration_file'] == str(path)
    assert float(values['calibration_age_s']) >= 0.0
    assert values['temperature_sensor_age_s'] == 'none received'


@pytest.mark.parametrize('params, fragment', [
    ({'calibration_file': '/nonexistent/cal.yaml'}, 'no such calibration file'),
    ({}, 'calibration_file is not set'),
    ({'output_frame': 'reference'}, 'has none (reference_frame_id)'),
    ({'output_frame': 'body'}, 'output_frame must be one of sensor, reference'),
    ({'interference_sources': ['battery']},
     "interference_sources: 'battery' is no NAME=TOPIC[:FIELD]"),
])
def test_a_bad_configuration_is_one_line_and_exit_1(params, fragment, tmp_path, run_domain):
    from magcal_node.cli.ros_graph import ros_args

    path = tmp_path / 'cal.yaml'
    save_calibration(path, dataclasses.replace(mounted_fit(), reference_frame_id=''))
    if 'calibration_file' not in params and 'not set' not in fragment:
        params = {**params, 'calibration_file': str(path)}
    out = subprocess.run([sys.executable, '-m', 'magcal_node.nodes.magnetometer_corrector',
                          *ros_args('magnetometer_corrector', params=params)],
                         capture_output=True, text=True, timeout=120,
                         # this process's own domain (locked), not one drawn from the pid
                         env=dict(os.environ, ROS_DOMAIN_ID=str(run_domain),
                                  ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))
    assert out.returncode == 1
    lines = [line for line in (out.stdout + out.stderr).splitlines() if line.strip()]
    assert len(lines) == 1 and fragment in lines[0], lines


# -- a fit in operation: the interference applied live, as magcal apply does ---------------


@pytest.fixture
def calibration_file(tmp_path, interference_calibration):
    """Return the path of the fit in operation's calibration file, and the fit."""
    path = tmp_path / 'cal.yaml'
    save_calibration(path, interference_calibration)
    kept = load_calibration(path).interference
    assert [t.to_dict() for t in kept] == [t.to_dict()
                                           for t in interference_calibration.interference]
    return path, interference_calibration


def flight(result, rng_seed=7):
    """Return stamps [s], raw readings [T] and the battery current [A] of a short flight."""
    rng = np.random.default_rng(rng_seed)
    (term,) = result.interference
    stamps = 200.0 + np.arange(N) / RATE_HZ
    current = 18.0 + 15.0 * np.sin(2.0 * (stamps - 200.0)) + rng.normal(scale=0.3, size=N)
    # BatteryState carries float32: the same numbers in the CSV.
    current = current.astype(np.float32).astype(float)
    field = rng.normal(size=(N, 3))
    field *= 48e-6 / np.linalg.norm(field, axis=1)[:, None]
    raw = np.linalg.solve(result.matrix, field.T).T + result.offset
    raw += np.outer(np.interp(stamps - term.delay_s, stamps, current), term.coefficient)
    return stamps, raw, current


def _stamp(msg, seconds):
    msg.header.stamp.sec = int(seconds)
    msg.header.stamp.nanosec = int(round((seconds - int(seconds)) * 1e9))


def _publisher(graph, msg_type, topic):
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return graph.node.create_publisher(
        msg_type, topic, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))


def _corrected(graph, namespace):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import MagneticField

    got = []
    graph.node.create_subscription(MagneticField, f'{namespace}/magnetic_field/calibrated',
                                   got.append,
                                   QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    return got


def _reading(raw, stamp):
    from sensor_msgs.msg import MagneticField

    msg = MagneticField()
    msg.header.frame_id = 'mag0'
    _stamp(msg, stamp)
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (float(v) for v in raw)
    msg.magnetic_field_covariance = list((np.eye(3) * SIGMA_T2).ravel())
    return msg


def test_the_corrector_applies_the_battery_current_as_magcal_apply_does(
        graph, tmp_path, calibration_file):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import BatteryState, MagneticField

    path, result = calibration_file
    (term,) = result.interference
    stamps, raw, current = flight(result)
    # magcal apply: the current as a CSV column, at the rows' t
    table = tmp_path / 'flight.csv'
    with open(table, 'w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(['t', 'bx', 'by', 'bz', term.name])
        for t, b, c in zip(stamps, raw, current):
            writer.writerow([repr(float(v)) for v in (t, *b, c)])
    out = tmp_path / 'out.csv'
    assert magcal(['apply', '--calibration', str(path), str(table), '--out', str(out),
                   '--output-frame', 'sensor']) == 0
    with open(out, newline='') as handle:
        applied = np.array([[float(r['cal_x']), float(r['cal_y']), float(r['cal_z'])]
                            for r in csv.DictReader(handle)])

    # the corrector: the current as BatteryState messages, at the same stamps, on a topic
    # of another name than the fit's (interference_sources)
    node = graph.corrector('/v', calibration_file=str(path), reliable_input=True,
                           diagnostics_period_s=0.2,
                           interference_sources=[f'{term.name}=/pack/battery'])
    status = []
    graph.node.create_subscription(DiagnosticArray, '/diagnostics',
                                   lambda m: status.extend(m.status), 10)
    battery = _publisher(graph, BatteryState, '/pack/battery')
    assert graph.spin_until(lambda: battery.get_subscription_count() == 1)
    for t, c in zip(stamps, current):
        msg = BatteryState()
        _stamp(msg, t)
        msg.current = float(c)
        battery.publish(msg)
    assert graph.spin_until(lambda: node._regressors.received[term.name] == N)
    got = _corrected(graph, '/v')
    mag = _publisher(graph, MagneticField, '/v/magnetic_field')
    assert graph.spin_until(lambda: mag.get_subscription_count() == 1
                            and graph.node.count_publishers('/v/magnetic_field/calibrated'))
    for t, b in zip(stamps, raw):
        mag.publish(_reading(b, t))
    assert graph.spin_until(lambda: len(got) == N), len(got)
    live = np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z] for m in got])
    assert_allclose(live, applied, rtol=0, atol=1e-20)
    # ... which is the model with the stray field at t - tau taken out, and its covariance
    value, slope = regressor_values(stamps, current, stamps - term.delay_s, 1.0)
    want = Correction(result, 'sensor').correct(raw, np.eye(3) * SIGMA_T2,
                                                regressors=value[:, None],
                                                regressor_slopes=slope[:, None])
    assert_allclose(live, want.field, rtol=0, atol=1e-20)
    assert_allclose([np.reshape(m.magnetic_field_covariance, (3, 3)) for m in got],
                    want.covariance, rtol=1e-12)
    # the first readings want the current before its first sample: the reference value
    missing = np.isnan(value)
    assert missing[:3].all() and not missing[3:].any()
    assert node._counts['readings_regressor_substituted'] == 3
    # a reading 3.02 s after the last current sample: stale, and /diagnostics says so
    mag.publish(_reading(raw[-1], stamps[-1] + 3.02))
    assert graph.spin_until(lambda: any('stale' in s.message for s in status))
    last = [s for s in status if 'stale' in s.message][-1]
    assert last.level == DiagnosticStatus.WARN
    age = 3.02 - term.delay_s    # from the reading's t - tau back to the last sample
    share = np.linalg.norm(term.coefficient) * term.value_std * 1e9
    assert (f'regressor {term.name} (/pack/battery:current) stale ({age:.1f} s): reference '
            f'12 A used, covariance widened for {share:.0f} nT' in last.message), last.message
    values = {kv.key: kv.value for kv in last.values}
    assert float(values[f'regressor_{term.name}_age_s']) == pytest.approx(age, abs=1e-6)
    assert values['readings_regressor_substituted'] == '4'


def test_a_missing_channel_is_a_warning_and_the_reference_value(graph, calibration_file):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import MagneticField

    path, result = calibration_file
    graph.corrector('/m', calibration_file=str(path), reliable_input=True,
                    diagnostics_period_s=0.2)
    status = []
    graph.node.create_subscription(DiagnosticArray, '/diagnostics',
                                   lambda m: status.extend(m.status), 10)
    got = _corrected(graph, '/m')
    mag = _publisher(graph, MagneticField, '/m/magnetic_field')
    assert graph.spin_until(lambda: mag.get_subscription_count() == 1
                            and graph.node.count_publishers('/m/magnetic_field/calibrated'))
    raw = np.array([20e-6, -30e-6, 33e-6])
    mag.publish(_reading(raw, 300.0))
    assert graph.spin_until(lambda: got and any('regressor' in s.message for s in status))
    last = [s for s in status if 'regressor' in s.message][-1]
    assert last.name == '/m/magnetometer_corrector' and last.level == DiagnosticStatus.WARN
    (term,) = result.interference
    share = np.linalg.norm(term.coefficient) * term.value_std * 1e9
    assert (f'regressor {term.name} (/battery_state:current) missing, its topic not on the '
            f'graph: reference 12 A used, covariance widened for {share:.0f} nT'
            in last.message), last.message
    values = {kv.key: kv.value for kv in last.values}
    assert values[f'regressor_{term.name}_age_s'] == 'none received'
    want = Correction(result, 'sensor').correct(raw, np.eye(3) * SIGMA_T2)
    field = got[0].magnetic_field
    assert_allclose([field.x, field.y, field.z], want.field[0], rtol=0, atol=1e-20)
    assert_allclose(np.reshape(got[0].magnetic_field_covariance, (3, 3)),
                    want.covariance[0], rtol=1e-12)


def test_a_calibration_loaded_at_run_time_brings_its_channels(graph, tmp_path,
                                                              calibration_file):
    from magcal_msgs.srv import LoadCalibration
    from sensor_msgs.msg import BatteryState, MagneticField

    path, result = calibration_file
    (term,) = result.interference
    plain = tmp_path / 'plain.yaml'
    save_calibration(plain, mounted_fit(0.0))
    node = graph.corrector('/w', calibration_file=str(plain), reliable_input=True)
    battery = _publisher(graph, BatteryState, '/battery_state')
    client = graph.node.create_client(LoadCalibration, '/w/magnetometer_corrector/'
                                      'load_calibration')
    assert graph.spin_until(client.service_is_ready)
    future = client.call_async(LoadCalibration.Request(path=str(path)))
    assert graph.spin_until(future.done) and future.result().success, future.result()
    assert graph.spin_until(lambda: battery.get_subscription_count() == 1)
    for stamp in 10.0 + 0.1 * np.arange(11):
        msg = BatteryState()
        _stamp(msg, stamp)
        msg.current = 30.0
        battery.publish(msg)
    assert graph.spin_until(lambda: node._regressors.received[term.name] == 11)
    got = _corrected(graph, '/w')
    mag = _publisher(graph, MagneticField, '/w/magnetic_field')
    assert graph.spin_until(lambda: mag.get_subscription_count() == 1
                            and graph.node.count_publishers('/w/magnetic_field/calibrated'))
    raw = np.array([20e-6, -30e-6, 33e-6])
    mag.publish(_reading(raw, 11.0))
    assert graph.spin_until(lambda: got)
    want = Correction(result, 'sensor').correct(raw, np.eye(3) * SIGMA_T2, regressors=[[30.0]],
                                                regressor_slopes=[[0.0]])
    field = got[0].magnetic_field
    assert_allclose([field.x, field.y, field.z], want.field[0], rtol=0, atol=1e-20)
    assert node._counts['readings_regressor_substituted'] == 0
