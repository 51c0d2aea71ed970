"""The magnetometer_driver node, sim backend, in its own process, fed by a fake coil of ours.

The test publishes ``/clock`` and ``sim/produced_field`` itself, so it knows every field and
stamp the driver sees; replaying them through a :class:`SensorModel` of the same config, in
the driver's order, gives the exact readings the driver must publish, noise included.
"""

from __future__ import annotations

from dataclasses import replace

from magcal_node.sensor.model import SampleGrid, SensorConfig, SensorModel
import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

#: Every test here runs nodes or an rclpy context on the graph.
pytestmark = pytest.mark.ros

TICK_NS = 10_000_000
START_NS = 1_000_000_000


def _field_at(stamp_ns: int) -> np.ndarray:
    """Return a field of 50 uT turning about z, a different one on every tick."""
    angle = 0.7 * stamp_ns * 1e-9
    return 50e-6 * np.array([np.cos(angle) * 0.8, np.sin(angle) * 0.8, 0.6])


def _write_config(path, config: SensorConfig) -> None:
    path.write_text(yaml.safe_dump({k: list(v) if isinstance(v, tuple) else v
                                    for k, v in config.__dict__.items()}))


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def test_sim_driver_samples_the_produced_field_through_the_sensor_model(
        harness_factory, tmp_path):
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.time import Time
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import MagneticField, Temperature

    config = SensorConfig(noise_T=0.3e-9, quantization_T=1e-11, temperature_noise_C=0.05,
                          temperature_C=15.0, temperature_time_constant_s=30.0,
                          electronics_temperature_drift_C_per_s=0.2, rng_seed=42)
    path = tmp_path / 'sensor.yaml'
    _write_config(path, replace(config, rng_seed=3))  # the rng_seed parameter overrides it
    h = harness_factory({'use_sim_time': 'true', 'sensor_config': str(path), 'rng_seed': '42',
                         'rate_hz': '50.0', 'temperature_rate_hz': '10.0',
                         'reliable': 'true', 'frame_id': 'mag0'})
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    samples: list[MagneticField] = []
    temps: dict[str, list[Temperature]] = {'sensor': [], 'electronics': []}
    node = h.node
    node.create_subscription(MagneticField, 'magnetic_field', samples.append, reliable)
    for which in temps:
        node.create_subscription(Temperature, f'temperature/{which}', temps[which].append,
                                 reliable)
    field_pub = node.create_publisher(Vector3Stamped, 'sim/produced_field', reliable)
    clock_pub = node.create_publisher(Clock, '/clock', 10)
    assert h.spin_until(lambda: field_pub.get_subscription_count() == 1
                        and node.count_publishers('magnetic_field') == 1), h.output()
    info = node.get_publishers_info_by_topic('magnetic_field')[0]
    assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE

    stamps = [START_NS + n * TICK_NS for n in range(100)]  # 1.00 s .. 1.99 s of sim time
    for stamp_ns in stamps:
        msg = Vector3Stamped()
        msg.header.stamp = Time(nanoseconds=stamp_ns).to_msg()
        msg.header.frame_id = 'coil'
        msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in _field_at(stamp_ns))
        field_pub.publish(msg)
        clock_pub.publish(Clock(clock=msg.header.stamp))
    assert h.spin_until(lambda: len(samples) >= 50 and len(temps['electronics']) >= 10), (
        len(samples), h.output())
    h.spin_until(lambda: False, timeout_s=0.3)  # spin a little longer: nothing more comes
    assert len(samples) == 50 and len(temps['sensor']) == 10

    # Replay the driver's work: per produced field, its field samples, then temperatures.
    model = SensorModel(config)
    fields_grid, temps_grid = SampleGrid(20_000_000), SampleGrid(100_000_000)
    want_raw, want_stamps, want_temps = [], [], []
    for stamp_ns in stamps:
        for grid_ns, held in fields_grid.push(stamp_ns, _field_at(stamp_ns)):
            want_stamps.append(grid_ns)
            want_raw.append(model.raw(held, grid_ns * 1e-9))
        for grid_ns, _ in temps_grid.push(stamp_ns, None):
            reading = model.temperatures(grid_ns * 1e-9)
            want_temps.append((grid_ns, reading.sensor_C, reading.electronics_C))

    assert [_ns(s.header.stamp) for s in samples] == want_stamps
    assert want_stamps == list(range(START_NS, START_NS + 100 * TICK_NS, 2 * TICK_NS))
    raw = np.array([[s.magnetic_field.x, s.magnetic_field.y, s.magnetic_field.z]
                    for s in samples])
    assert_allclose(raw, np.array(want_raw), rtol=0, atol=0)
    # Consistent with the field through the sensor's truth, to the noise level.
    matrix, offset = model.effective_calibration(1.5)
    calibrated = (matrix @ (raw - offset).T).T
    truth = np.array([_field_at(t) for t in want_stamps])
    assert np.max(np.abs(calibrated - truth)) < 3e-9
    variance = 0.3e-9 ** 2 + 1e-22 / 12
    assert_allclose(np.array(samples[0].magnetic_field_covariance).reshape(3, 3),
                    np.eye(3) * variance, rtol=1e-12)
    assert {s.header.frame_id for s in samples} == {'mag0'}

    got_temps = [(_ns(a.header.stamp), a.temperature, b.temperature)
                 for a, b in zip(temps['sensor'], temps['electronics'])]
    assert got_temps == want_temps
    assert temps['sensor'][0].variance == pytest.approx(0.05 ** 2, rel=1e-12)
    assert h.stop() == 0


def test_params_file_defaults_sensor_data_qos_and_waiting_diagnostics(harness_factory):
    from ament_index_python.packages import get_package_share_directory
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rcl_interfaces.srv import GetParameters, ListParameters
    from rclpy.parameter import parameter_value_to_python
    from rclpy.qos import ReliabilityPolicy

    path = f'{get_package_share_directory("magcal_node")}/config/magnetometer_driver.yaml'
    with open(path) as stream:
        values = yaml.safe_load(stream)['/**/magnetometer_driver']['ros__parameters']
    h = harness_factory({'diagnostics_period_s': '0.1'}, ros_args=('--params-file', path))
    status: list = []
    # the driver's own status (by its node name: /diagnostics is shared by every node)
    h.node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: status.extend(s for s in m.status if s.name == '/magnetometer_driver'), 10)
    assert h.spin_until(lambda: bool(status)), h.output()
    assert status[-1].level == DiagnosticStatus.WARN
    assert 'waiting for sim/produced_field' in status[-1].message
    (info,) = h.node.get_publishers_info_by_topic('magnetic_field')
    assert info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    # The file holds every parameter, and its values are the node's defaults.
    client = h.node.create_client(GetParameters, '/magnetometer_driver/get_parameters')
    assert h.spin_until(client.service_is_ready)
    future = client.call_async(GetParameters.Request(names=list(values)))
    assert h.spin_until(future.done)
    got = {n: parameter_value_to_python(v) for n, v in zip(values, future.result().values)}
    assert got == {**values, 'diagnostics_period_s': 0.1}
    declared = h.node.create_client(ListParameters, '/magnetometer_driver/list_parameters')
    assert h.spin_until(declared.service_is_ready)
    future = declared.call_async(ListParameters.Request())
    assert h.spin_until(future.done)
    assert set(future.result().result.names) == set(values) | {'start_type_description_service'}
    assert 'built-in LEMI-011B-class defaults' in h.output()


@pytest.mark.parametrize('text, fragment', [('noise_Tesla: 1.0e-9\n', "unknown key 'noise_Tesla'"),
                                            ('offset_T: [1.0, 2.0]\n', 'must have 3 values')])
def test_sim_driver_refuses_a_bad_sensor_config(harness_factory, tmp_path, text, fragment):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    h = harness_factory({'sensor_config': str(path)})
    assert h.process.wait(timeout=30) == 1
    log = h.output()
    assert fragment in log and 'cannot start' in log


def test_sim_driver_temperatures_follow_the_chamber_program(harness_factory, tmp_path):
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.time import Time
    from sensor_msgs.msg import Temperature

    config = SensorConfig(temperature_noise_C=0.0, temperature_time_constant_s=0.5,
                          electronics_temperature_time_constant_s=0.2)
    path = tmp_path / 'sensor.yaml'
    _write_config(path, config)
    h = harness_factory({'use_sim_time': 'true', 'sensor_config': str(path),
                         'reliable': 'true', 'temperature_rate_hz': '10.0'})
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    temps: dict[str, list[Temperature]] = {'sensor': [], 'electronics': []}
    node = h.node
    for which in temps:
        node.create_subscription(Temperature, f'temperature/{which}', temps[which].append,
                                 reliable)
    chamber = node.create_publisher(
        Temperature, 'sim/chamber_temperature',
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    program = [(1_200_000_000, 'sensor', 35.0), (1_200_000_000, 'electronics', 5.0),
               (1_600_000_000, 'sensor', 10.0)]
    for stamp_ns, zone, celsius in program:
        msg = Temperature()
        msg.header.stamp = Time(nanoseconds=stamp_ns).to_msg()
        msg.header.frame_id = zone
        msg.temperature = celsius
        chamber.publish(msg)
    field_pub = node.create_publisher(Vector3Stamped, 'sim/produced_field', reliable)
    assert h.spin_until(lambda: field_pub.get_subscription_count() == 1
                        and chamber.get_subscription_count() == 1), h.output()
    # give the driver's executor a moment to take the latched program before the fields
    # (they are two topics: DDS does not order them)
    h.spin_until(lambda: False, timeout_s=0.5)
    for n in range(100):
        msg = Vector3Stamped()
        msg.header.stamp = Time(nanoseconds=START_NS + n * TICK_NS).to_msg()
        msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in _field_at(n))
        field_pub.publish(msg)
    assert h.spin_until(lambda: len(temps['electronics']) >= 10), h.output()

    model = SensorModel(config)
    for stamp_ns, zone, celsius in program:
        model.set_chamber(zone, stamp_ns * 1e-9, celsius)
    grid = [START_NS + k * 100_000_000 for k in range(10)]
    want = [(ns, model.true_temperatures(ns * 1e-9)) for ns in grid]
    got = [(_ns(a.header.stamp), a.temperature, b.temperature)
           for a, b in zip(temps['sensor'], temps['electronics'])]
    assert got == [(ns, t.sensor_C, t.electronics_C) for ns, t in want]
    assert got[0][1:] == (20.0, 20.0) and got[4][1] > 24.0 and got[4][2] < 11.0
    assert got[9][1] < got[6][1]  # the sensor zone's second setpoint cools it again
    out = h.output()
    assert 'chamber sensor air 35 degC from sim time 1.2 s' in out
