"""The helmholtz_coil node in its own process: sequence, sim time, services, with the driver."""

from __future__ import annotations

from geometry_msgs.msg import Vector3Stamped
from helmholtz_sim.field_sequence import field_sequence
from magcal_msgs.msg import FieldCommand
from magcal_node.sensor.model import SensorConfig, SensorModel
import numpy as np
from numpy.testing import assert_allclose
import pytest
from rcl_interfaces.srv import ListParameters, SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import MagneticField
from std_srvs.srv import Trigger
import yaml

#: Every test here runs nodes or an rclpy context on the graph.
pytestmark = pytest.mark.ros

COIL = 'helmholtz_sim.helmholtz_coil'
TICK_NS = 10_000_000
#: 6 steps of 5 settle ticks and 10 dwell ticks, 10 ms each, at 5x wall time: 500 ticks
#: per second, which a driver and this test keep up with even on a busy 2-core machine.
SHORT = {'steps': 6, 'settle_time_s': 0.05, 'dwell_time_s': 0.1, 'tick_s': 0.01,
         'speed': 5.0, 'start_delay_s': 0.0, 'autostart': False, 'ideal': True}
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _ns(stamp) -> int:
    return Time.from_msg(stamp).nanoseconds


def _complete(commands: list) -> bool:
    return any(c.step_index == c.step_count for c in commands)


def test_coil_runs_a_short_sequence_on_sim_time(ros):
    commands: list[FieldCommand] = []
    clock: list[int] = []
    produced: list[Vector3Stamped] = []
    node = ros.node
    node.create_subscription(FieldCommand, 'field_command', commands.append, LATCHED)
    node.create_subscription(Clock, '/clock', lambda m: clock.append(_ns(m.clock)), 10)
    node.create_subscription(Vector3Stamped, 'sim/produced_field', produced.append, RELIABLE)
    coil = ros.launch(COIL, SHORT)
    assert ros.spin_until(lambda: produced and clock), ros.output(coil)
    assert not commands  # autostart false: idle, but sim time and the field run
    assert ros.call(Trigger, '/helmholtz_coil/start').success
    assert ros.spin_until(lambda: _complete(commands)), ros.output(coil)
    end_ns = _ns(commands[-1].header.stamp)
    assert ros.spin_until(lambda: clock[-1] >= end_ns and _ns(produced[-1].header.stamp) > end_ns)

    t0 = _ns(commands[0].header.stamp)
    got = [(c.step_index, c.settled, (_ns(c.header.stamp) - t0) // TICK_NS) for c in commands]
    want = [(k, settled, 15 * k + (5 if settled else 0)) for k in range(6)
            for settled in (False, True)] + [(6, False, 90)]
    assert got == want
    assert all((_ns(c.header.stamp) - t0) % TICK_NS == 0 for c in commands)
    assert {(c.step_count, c.sequence_id, c.header.frame_id) for c in commands} == {
        (6, 1, 'coil')}
    fields = np.array([[c.field.x, c.field.y, c.field.z] for c in commands[::2][:6]])
    assert_allclose(fields, field_sequence(6, 50e-6), rtol=0, atol=0)
    assert_allclose([commands[-1].field.x, commands[-1].field.y, commands[-1].field.z], 0.0)

    # Sim time: /clock never goes back; produced_field comes every tick, and the ideal coil
    # makes exactly what is commanded.
    assert all(b >= a for a, b in zip(clock, clock[1:]))
    stamps = np.array([_ns(m.header.stamp) for m in produced])
    assert np.all(np.diff(stamps) == TICK_NS)
    vectors = np.array([[m.vector.x, m.vector.y, m.vector.z] for m in produced])
    for k in range(6):
        window = (stamps >= t0 + 15 * k * TICK_NS) & (stamps < t0 + 15 * (k + 1) * TICK_NS)
        assert window.sum() == 15
        assert_allclose(vectors[window], np.tile(fields[k], (15, 1)), rtol=0, atol=0)
    assert_allclose(vectors[stamps >= end_ns], 0.0)
    assert_allclose(vectors[stamps < t0], 0.0)
    assert 'sequence 1 complete' in ros.output(coil)


def test_coil_services_start_stop_restart(ros):
    commands: list[FieldCommand] = []
    ros.node.create_subscription(FieldCommand, 'field_command', commands.append, LATCHED)
    coil = ros.launch(COIL, {**SHORT, 'dwell_time_s': 1000.0})

    def call(name: str) -> Trigger.Response:
        return ros.call(Trigger, f'/helmholtz_coil/{name}')

    stopped = call('stop')
    assert not stopped.success and 'idle' in stopped.message
    assert call('start').success
    assert ros.spin_until(lambda: len(commands) >= 2), ros.output(coil)
    again = call('start')
    assert not again.success and 'already running' in again.message
    assert call('stop').success
    assert ros.spin_until(lambda: len(commands) >= 3)
    off = commands[2]
    assert (off.step_index, off.settled, off.field.x, off.field.y, off.field.z) == (
        0, False, 0.0, 0.0, 0.0)
    assert call('start').success  # resumes step 0: settles again
    assert ros.spin_until(lambda: len(commands) >= 5)
    assert [(c.step_index, c.settled) for c in commands[3:5]] == [(0, False), (0, True)]
    assert commands[3].field.x == 50e-6
    restarted = call('restart')
    assert restarted.success and 'sequence 2' in restarted.message
    assert ros.spin_until(lambda: commands[-1].sequence_id == 2)
    assert (commands[-1].step_index, commands[-1].settled) in ((0, False), (0, True))

    # speed may change at run time; the sequence parameters may not.
    request = SetParameters.Request(parameters=[
        Parameter('speed', value=2.0).to_parameter_msg()])
    assert ros.call(SetParameters, '/helmholtz_coil/set_parameters', request).results[
        0].successful
    request = SetParameters.Request(parameters=[Parameter('steps', value=7).to_parameter_msg()])
    result = ros.call(SetParameters, '/helmholtz_coil/set_parameters', request).results[0]
    assert not result.successful and 'read-only' in result.reason
    assert ros.stop(coil) == 0
    assert 'speed set to 2x' in ros.output(coil)


def test_coil_starts_at_start_at_s_and_runs_at_speed_once_started(ros):
    """Step 0 lands on start_at_s; start and restart both leave the slow pre-start pace.

    At speed_until_start 0.01x one sequence (90 ticks) would take 90 s of wall time; at the
    speed of 5x it takes 0.2 s, so a sequence complete within 20 s shows the pace changed.
    Once the sequence is complete the coil keeps speed for idle_after_s, then idles at the
    slow pace again: a second of wall time then moves sim time by 0.01 s, not by 5 s.
    """
    commands: list[FieldCommand] = []
    clock: list[int] = []
    ros.node.create_subscription(FieldCommand, 'field_command', commands.append, LATCHED)
    ros.node.create_subscription(Clock, '/clock', lambda m: clock.append(_ns(m.clock)),
                                 RELIABLE)
    slow = {**SHORT, 'speed_until_start': 0.01, 'start_at_s': 0.5, 'idle_after_s': 0.2}
    for request, sequence_id in (('start', 1), ('restart', 2)):
        commands.clear()
        coil = ros.launch(COIL, slow)
        assert ros.call(Trigger, f'/helmholtz_coil/{request}').success, ros.output(coil)
        assert ros.spin_until(lambda: _complete(commands)), (request, ros.output(coil))
        first = next(c for c in commands if c.step_index == 0 and not c.settled)
        assert first.sequence_id == sequence_id
        if request == 'start':  # restart begins step 0 at the next tick, by design
            assert Time.from_msg(first.header.stamp).nanoseconds == 500_000_000
            idle_ns = _ns(commands[-1].header.stamp) + 200_000_000
            assert ros.spin_until(lambda: clock and clock[-1] >= idle_ns), ros.output(coil)
            ros.spin_until(lambda: False, timeout_s=1.0)
            assert clock[-1] < idle_ns + 100_000_000, (clock[-1] - idle_ns, ros.output(coil))
        assert ros.stop(coil) == 0


def test_coil_drives_the_simulated_magnetometer(ros, tmp_path):
    config = SensorConfig(offset_T=(300e-9, -150e-9, 80e-9), sensitivity=(1.003, 0.998, 1.001),
                          nonorthogonality_rad=(2e-3, -1e-3, 1.5e-3),
                          misalignment_rad=(1e-3, 2e-3, -3e-3), noise_T=0.0,
                          nonlinearity_T=0.0, quantization_T=1e-12, temperature_noise_C=0.0)
    path = tmp_path / 'sensor.yaml'
    path.write_text(yaml.safe_dump({k: list(v) if isinstance(v, tuple) else v
                                    for k, v in config.__dict__.items()}))
    commands: list[FieldCommand] = []
    samples: list[MagneticField] = []
    ros.node.create_subscription(FieldCommand, 'field_command', commands.append, LATCHED)
    ros.node.create_subscription(MagneticField, 'magnetic_field', samples.append, RELIABLE)
    driver = ros.launch('magcal_node.nodes.magnetometer_driver',
                        {'use_sim_time': True, 'sensor_config': str(path), 'reliable': True})
    coil = ros.launch(COIL, SHORT)
    assert ros.spin_until(lambda: samples), ros.output(driver) + ros.output(coil)
    assert ros.call(Trigger, '/helmholtz_coil/start').success
    assert ros.spin_until(lambda: _complete(commands)), ros.output(coil)
    end_ns = _ns(commands[-1].header.stamp)
    assert ros.spin_until(lambda: _ns(samples[-1].header.stamp) >= end_ns)

    model = SensorModel(config)
    stamps = np.array([_ns(s.header.stamp) for s in samples])
    raw = np.array([[s.magnetic_field.x, s.magnetic_field.y, s.magnetic_field.z]
                    for s in samples])
    assert np.all(stamps % TICK_NS == 0)  # on the 100 Hz sim-time grid
    settled = [c for c in commands if c.settled]
    for command, following in zip(settled, commands[2::2]):
        start, stop = _ns(command.header.stamp), _ns(following.header.stamp)
        window = (stamps >= start) & (stamps < stop)
        assert window.sum() == 10  # reliable end to end: every sample of the dwell
        field = [command.field.x, command.field.y, command.field.z]
        expected = np.array([model.raw(field, t * 1e-9) for t in stamps[window]])
        assert_allclose(raw[window], expected, rtol=1e-12)
    covariance = np.array(samples[-1].magnetic_field_covariance).reshape(3, 3)
    assert_allclose(covariance, np.eye(3) * 1e-24 / 12, rtol=1e-12)
    assert {s.header.frame_id for s in samples} == {'magnetometer'}


def test_params_file_is_installed_and_matches_the_node(ros):
    from ament_index_python.packages import get_package_share_directory

    path = f'{get_package_share_directory("helmholtz_sim")}/config/helmholtz_coil.yaml'
    with open(path) as stream:
        values = yaml.safe_load(stream)['/**/helmholtz_coil']['ros__parameters']
    coil = ros.launch(COIL, {'autostart': False}, ros_args=('--params-file', path))
    got = ros.parameters('helmholtz_coil', list(values))
    assert got == {**values, 'autostart': False}, ros.output(coil)
    listed = ros.call(ListParameters, '/helmholtz_coil/list_parameters').result.names
    assert set(listed) == set(values) | {'start_type_description_service'}
    # Every value is the node's own default (the file documents them).
    assert ros.stop(coil) == 0
    default = ros.launch(COIL, {'autostart': False})
    assert ros.parameters('helmholtz_coil', list(values)) == {
        **values, 'autostart': False}, ros.output(default)
