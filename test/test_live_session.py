"""End to end: the simulated coil, the driver and the calibration node as separate processes.

Each test runs real node processes on this test run's private ROS domain and checks what a user
sees: the session's JSON against the sensor's known truth, the service before and after data,
two sensors calibrated at once in two namespaces.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import threading

import numpy as np
import pytest
import yaml

from magcal_node.calibration import CalibrationData, cramer_rao_bound, default_parameter_names
from magcal_node.cli.ros_graph import spin_until
from magcal_node.sensor.model import SensorConfig, calibration_truth

from helmholtz_sim.field_sequence import field_sequence

#: Every test here runs nodes or an rclpy context on the graph.
pytestmark = pytest.mark.ros

REPO = pathlib.Path(__file__).resolve().parents[1]

#: A linear sensor with known errors (no non-linearity, quantization or thermal terms), so that
#: the 12-parameter model is exact and the truth is known.
SENSOR = {
    'offset_T': [212.0e-9, -148.0e-9, 75.0e-9],
    'sensitivity': [1.0021, 0.9978, 1.0009],
    'nonorthogonality_rad': [1.5e-3, -0.9e-3, 0.6e-3],
    'misalignment_rad': [0.8e-3, -1.2e-3, 2.0e-3],
    'noise_T': 0.5e-9,
    'nonlinearity_T': 0.0,
    'quantization_T': 0.0,
    'offset_tempco_T_per_C': [0.0, 0.0, 0.0],
    'sensitivity_tempco_per_C': [0.0, 0.0, 0.0],
    'sensitivity_tempco_electronics_per_C': [0.0, 0.0, 0.0],
    'temperature_noise_C': 0.0,
}
STEPS = 200
FIELD_T = 50e-6
#: Readings per settled step: 0.5 s dwell at 100 Hz (the coil's and driver's defaults).
READINGS_PER_STEP = 50


def write_sensor(path: pathlib.Path, **changes) -> pathlib.Path:
    path.write_text(yaml.safe_dump({**SENSOR, **changes}))
    return path


def truth_vector(config: dict) -> np.ndarray:
    """Return the linear12 truth (M row-major, then b) of a sensor config."""
    truth = calibration_truth(SensorConfig.from_mapping(config))
    return np.concatenate([truth.matrix.ravel(), truth.offset])


class TestSession:
    """`./magcal session` with a known sensor and an ideal coil recovers the sensor's truth.

    `make test` runs a session of 100 steps, `make soak` also the default 200: the same
    assertions, each against the bound and noise floor of its own length.
    """

    @pytest.fixture(scope='class', params=[
        pytest.param(100, id='100_steps'),
        pytest.param(STEPS, id='default', marks=pytest.mark.slow)])
    @classmethod
    def steps(cls, request) -> int:
        return request.param

    @pytest.fixture(scope='class')
    @classmethod
    def session(cls, tmp_path_factory, steps):
        tmp = tmp_path_factory.mktemp('session')
        sensor = write_sensor(tmp / 'sensor.yaml')
        out = subprocess.run(
            [str(REPO / 'magcal'), 'session', '--sensor-config', str(sensor), '--ideal-coil',
             '--steps', str(steps), '--json', '--out', str(tmp / 'cal.yaml'),
             '--report', str(tmp / 'report'),
             '--domain-id', os.environ['ROS_DOMAIN_ID'], '--log-dir', str(tmp / 'logs')],
            capture_output=True, text=True, timeout=300, cwd=tmp)
        return out, tmp

    def test_exits_zero_with_json_and_writes_the_file(self, session, steps):
        out, tmp = session
        assert out.returncode == 0, out.stderr
        result = json.loads(out.stdout)
        assert result['success'] and result['model'] == 'linear12'
        assert result['method'] == 'vector'
        assert result['n_samples'] == steps
        saved = yaml.safe_load((tmp / 'cal.yaml').read_text())
        assert saved['model'] == 'linear12'

    def test_the_live_fit_carries_the_coils_frame_and_its_polar_split(self, session):
        """The node's file names the frame the coil stamps FieldCommand with ('coil')."""
        saved = yaml.safe_load((session[1] / 'cal.yaml').read_text())
        assert saved['reference_frame_id'] == 'coil'
        rotation, soft_iron = np.array(saved['rotation']), np.array(saved['soft_iron'])
        assert np.allclose(rotation @ soft_iron, saved['matrix'], rtol=0, atol=1e-14)
        assert len(saved['rotation_quaternion_xyzw']) == 4

    def test_writes_the_report_of_the_session(self, session):
        report = session[1] / 'report'
        page = (report / 'index.html').read_text()
        for figure in ('sphere.png', 'residual_histogram.png', 'coverage.png'):
            assert (report / figure).read_bytes()[:4] == b'\x89PNG'
            assert figure in page

    def test_parameters_within_four_sigma_of_truth(self, session):
        result = json.loads(session[0].stdout)
        names = default_parameter_names('linear12', 'vector')
        estimate = np.array([result['parameters'][n] for n in names])
        sigma = np.array([result['std'][n] for n in names])
        error = np.abs(estimate - truth_vector(SENSOR))
        assert np.all(error <= 4.0 * sigma), dict(zip(names, error / sigma))

    def test_reported_sigma_within_one_and_a_half_of_the_bound(self, session, steps):
        result = json.loads(session[0].stdout)
        names = default_parameter_names('linear12', 'vector')
        sigma = np.array([result['std'][n] for n in names])
        truth = truth_vector(SENSOR)
        reference = field_sequence(steps, FIELD_T, rng_seed=0)
        matrix, offset = truth[:9].reshape(3, 3), truth[9:]
        raw = np.linalg.solve(matrix, reference.T).T + offset
        design = CalibrationData(raw=raw, reference_vector=reference)
        bound = cramer_rao_bound(design, 'linear12', 'vector', truth,
                                 noise_std=SENSOR['noise_T'] / np.sqrt(READINGS_PER_STEP))
        ratio = sigma / bound
        assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), dict(zip(names, ratio))

    def test_residual_matches_the_simulated_noise_floor(self, session, steps):
        result = json.loads(session[0].stdout)
        floor = (SENSOR['noise_T'] / np.sqrt(READINGS_PER_STEP)
                 * np.sqrt(1.0 - 12.0 / (3.0 * steps)))
        assert abs(result['residual_rms_T'] / floor - 1.0) < 0.2


class TestHardIronSession:
    """`./magcal session` calibrates a MEMS compass with tens of uT of hard iron.

    The shipped config/sensor_mems_hard_iron.yaml, the default (non-ideal) coil: the
    offsets land within 20 nT of the sensor's and ``M D`` within 300 ppm of the identity
    (D the sensor's distortion; the coil's own constants and residual field, of 120 ppm and
    5 nT, are part of what a vector calibration is relative to).
    """

    CONFIG = REPO / 'src' / 'magcal_node' / 'config' / 'sensor_mems_hard_iron.yaml'

    @pytest.fixture(scope='class')
    @classmethod
    def session(cls, tmp_path_factory):
        tmp = tmp_path_factory.mktemp('hard_iron')
        out = subprocess.run(
            [str(REPO / 'magcal'), 'session', '--sensor-config', str(cls.CONFIG),
             '--json', '--out', str(tmp / 'cal.yaml'),
             '--domain-id', os.environ['ROS_DOMAIN_ID'], '--log-dir', str(tmp / 'logs')],
            capture_output=True, text=True, timeout=300, cwd=tmp)
        return out

    def test_the_hard_iron_sensor_calibrates(self, session):
        assert session.returncode == 0, session.stderr[-2000:]
        result = json.loads(session.stdout)
        assert result['success'] and result['method'] == 'vector', result['message']
        assert result['n_samples'] == STEPS
        assert not [w for w in result['warnings'] if 'left out' in w], result['warnings']
        truth = calibration_truth(SensorConfig.from_mapping(
            yaml.safe_load(self.CONFIG.read_text())))
        assert np.all(np.abs(np.array(result['offset_T']) - truth.offset) < 20e-9), (
            np.array(result['offset_T']) - truth.offset)
        product = np.array(result['matrix']) @ np.linalg.inv(truth.matrix)
        assert np.max(np.abs(product - np.eye(3))) < 300e-6, product - np.eye(3)


def same_numbers(a, b, path=''):
    """Return where JSON values ``a`` and ``b`` differ (numbers beyond 1e-12 relative)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f'{path}: keys {sorted(a.keys() ^ b.keys())}']
        return [d for k in a for d in same_numbers(a[k], b[k], f'{path}/{k}')]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f'{path}: lengths {len(a)} and {len(b)}']
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in same_numbers(x, y, f'{path}/{i}')]
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return [] if abs(a - b) <= 1e-12 * max(abs(a), abs(b)) else [f'{path}: {a!r} != {b!r}']
    return [] if a == b else [f'{path}: {a!r} != {b!r}']


@pytest.mark.parametrize('scenario, steps', [
    pytest.param(('--steps', '24'), 24, id='coil'),
    pytest.param(('--scenario', 'orsted', '--date', '2026-12-14', '--attitudes', '24',
                  '--plateaus', '25', '--plateau-settle', '2', '--model', 'orsted9'),
                 24, id='orsted')])
def test_a_session_is_reproducible_from_its_rng_seed(tmp_path, scenario, steps):
    """Two runs of one session with one rng_seed give the same calibration (to 1e-12).

    The realistic coil and sensor, so noise, coil drift and random walk are all in play (for
    the Ørsted scenario the site's diurnal variation and the scalar reference's noise); the
    coil or platform starts at a fixed sim time and the noise is keyed by sim time, so neither
    when the nodes came up nor when the driver joined changes a reading.
    """
    results = []
    for run in range(2):
        tmp = tmp_path / f'run{run}'
        tmp.mkdir()
        out = subprocess.run(
            [str(REPO / 'magcal'), 'session', *scenario, '--rng-seed', '7', '--json',
             '--out', str(tmp / 'cal.yaml'), '--domain-id', os.environ['ROS_DOMAIN_ID'],
             '--log-dir', str(tmp / 'logs')],
            capture_output=True, text=True, timeout=300, cwd=tmp)
        assert out.returncode == 0, out.stderr[-2000:]
        assert 'not reproducible' not in out.stderr, out.stderr[-2000:]
        results.append(json.loads(out.stdout))
    assert results[0]['success'] and results[0]['n_samples'] == steps, results[0]['message']
    assert not same_numbers(results[0], results[1]), same_numbers(results[0], results[1])


class Graph:
    """The coil, driver and calibration node processes of one test."""

    def __init__(self, group) -> None:
        self.start = group.start

    def coil(self, steps):
        # At 0.1x until the start and from 2 s of sim time after the end, as in a session:
        # the coil does not spend the waits for discovery and for the fits at full speed.
        return self.start('helmholtz_coil', 'helmholtz_sim', 'helmholtz_coil', params={
            'steps': steps, 'ideal': True, 'autostart': False, 'speed': 10.0,
            'start_delay_s': 1.0, 'speed_until_start': 0.1})

    def driver(self, namespace='', sensor=None):
        return self.start('magnetometer_driver', 'magcal_node', 'magnetometer_driver',
                          namespace, params={'use_sim_time': True, 'reliable': True,
                                             'sensor_config': str(sensor or '')},
                          remaps={'sim/produced_field': '/sim/produced_field'})

    def calibration_node(self, namespace='', **params):
        return self.start('calibration_node', 'magcal_node', 'calibration_node', namespace,
                          params={'reliable_input': True, **params},
                          remaps={'field_command': '/field_command'})


@pytest.fixture
def graph(node_group):
    return Graph(node_group)


def start_coil(node, namespaces=('',)):
    """Start the coil once each namespace's driver and calibration node hear what they need."""
    from std_srvs.srv import Trigger

    from magcal_node.cli.ros_graph import (call_service, service_available, wait_for_links,
                                           wait_for_readings)

    spin_until(node, lambda: service_available(node, '/helmholtz_coil/start'), 60, 'the coil')
    links = [('/field_command', '/helmholtz_coil', f'{ns}/calibration_node')
             for ns in namespaces]
    links += [('/sim/produced_field', '/helmholtz_coil', f'{ns}/magnetometer_driver')
              for ns in namespaces]
    links += [(f'{ns}/magnetic_field', f'{ns}/magnetometer_driver', f'{ns}/calibration_node')
              for ns in namespaces]
    wait_for_links(node, links, 60)
    wait_for_readings(node, [f'{ns}/calibration_node' for ns in namespaces], 60)
    assert call_service(node, Trigger, '/helmholtz_coil/start', Trigger.Request()).success


def latched_calibrations(node, names):
    """Subscribe to each node's ~/calibration; return the dict the messages land in."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from magcal_msgs.msg import Calibration

    got = {}
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    for name in names:
        node.create_subscription(Calibration, f'{name}/calibration',
                                 lambda msg, name=name: got.__setitem__(name, msg), qos)
    return got


def last_status(node, name):
    """Return the latest ~/status of calibration node ``name`` (for failure messages)."""
    from magcal_msgs.msg import CalibrationStatus

    got = []
    node.create_subscription(CalibrationStatus, f'{name}/status', got.append, 10)
    return got


def test_service_answers_before_data_and_after(graph, tmp_path):
    from magcal_msgs.srv import GetCalibration

    from magcal_node.cli.ros_graph import call_service, client_node, service_available

    graph.calibration_node(method='vector')
    with client_node('test_client') as node:
        spin_until(node, lambda: service_available(node, '/calibration_node/get_calibration'),
                   60, 'the calibration node')
        before = call_service(node, GetCalibration, '/calibration_node/get_calibration',
                              GetCalibration.Request(refit=True))
        assert not before.success
        assert 'no magnetometer readings' in before.message
        assert not before.calibration.parameter_names

        got = latched_calibrations(node, ['/calibration_node'])
        status = last_status(node, '/calibration_node')
        # A refused fit before any reading leaves the node waiting: that state is what the
        # harnesses wait on before they start the coil (an 'error' here let a coil start
        # before the readings reached the node, and the fit lost its first steps).
        spin_until(node, lambda: status, 30, 'a status')
        assert status[-1].state == 'waiting', status[-1].message
        assert 'no magnetometer readings' in status[-1].message
        graph.coil(steps=24)
        graph.driver(sensor=write_sensor(tmp_path / 'sensor.yaml'))
        start_coil(node)
        spin_until(node, lambda: '/calibration_node' in got, 120, 'the automatic fit')
        assert status and 'readings' in status[-1].message
        after = call_service(node, GetCalibration, '/calibration_node/get_calibration',
                             GetCalibration.Request(refit=False))
    assert after.success and after.calibration.success
    assert after.calibration.samples_used == 24, status[-1].message
    offset = np.array(after.calibration.offset)
    assert np.allclose(offset, SENSOR['offset_T'], atol=2e-10)


def test_two_clients_during_a_slow_fit_both_get_answers(graph, tmp_path):
    from magcal_msgs.srv import GetCalibration

    from magcal_node.cli.ros_graph import client_node

    graph.calibration_node(method='vector')
    with client_node('test_client') as node:
        got = latched_calibrations(node, ['/calibration_node'])
        graph.coil(steps=24)
        graph.driver(sensor=write_sensor(tmp_path / 'sensor.yaml'))
        start_coil(node)
        spin_until(node, lambda: '/calibration_node' in got, 120, 'the automatic fit')
    answers = {}

    def ask(who):
        # Each client is its own process-level rclpy participant in a thread of this test.
        import rclpy
        from rclpy.context import Context

        context = Context()
        rclpy.init(context=context)
        try:
            client = rclpy.create_node(f'client_{who}', context=context)
            cli = client.create_client(GetCalibration, '/calibration_node/get_calibration')
            assert cli.wait_for_service(timeout_sec=30)
            future = cli.call_async(GetCalibration.Request(refit=True,
                                                           method='thin_shell_bisection'))
            executor = rclpy.executors.SingleThreadedExecutor(context=context)
            executor.add_node(client)
            executor.spin_until_future_complete(future, timeout_sec=120)
            answers[who] = future.result()
            client.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)

    threads = [threading.Thread(target=ask, args=(who,)) for who in ('a', 'b')]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=180)
    assert set(answers) == {'a', 'b'}
    for answer in answers.values():
        assert answer.success, answer.message
        assert answer.calibration.method == 'thin_shell_bisection'
    assert answers['a'].calibration.parameter_values == answers['b'].calibration.parameter_values


def test_two_sensors_in_two_namespaces_do_not_mix(graph, tmp_path):
    from magcal_node.cli.ros_graph import client_node

    offsets = {'/mag_a': [300e-9, -200e-9, 100e-9], '/mag_b': [-150e-9, 250e-9, -50e-9]}
    for ns, offset in offsets.items():
        sensor = write_sensor(tmp_path / f'{ns.strip("/")}.yaml', offset_T=offset)
        graph.driver(ns, sensor)
        graph.calibration_node(ns, method='vector')
    with client_node('test_client') as node:
        got = latched_calibrations(node, [f'{ns}/calibration_node' for ns in offsets])
        graph.coil(steps=24)
        start_coil(node, tuple(offsets))
        spin_until(node, lambda: len(got) == 2, 120, 'both automatic fits')
    for ns, offset in offsets.items():
        msg = got[f'{ns}/calibration_node']
        assert msg.success and msg.samples_used + msg.samples_rejected == 24, (
            msg.samples_used, msg.samples_rejected, msg.message)
        assert np.allclose(msg.offset, offset, atol=2e-10), (ns, list(msg.offset))
