"""The drone node in its own process: its four topics, what they carry, its truth file."""

from __future__ import annotations

import datetime
import pathlib

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import BatteryState, Imu, MagneticField, NavSatFix
import yaml

from helmholtz_sim.drone_motion import DroneConfig, drone_truth, flight, geodetic, ned_to_enu
from helmholtz_sim.geomagnetic import AmbientField
from magcal_node.field.geomagnetic import igrf_ned, Site
from magcal_node.sensor.model import load_sensor_config, SensorModel

#: A MEMS compass with tens of uT of hard iron, ideal otherwise: the readings are exact.
SENSOR = {'offset_T': [32.0e-6, -24.0e-6, 38.0e-6], 'sensitivity': [1.082, 0.915, 1.037],
          'nonorthogonality_rad': [0.015, -0.011, 0.019],
          'misalignment_rad': [0.035, -0.052, 0.087], 'noise_T': 0.0, 'nonlinearity_T': 0.0,
          'quantization_T': 0.0, 'temperature_noise_C': 0.0}
RELIABLE = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE)
RUN = {'duration_s': 4.0, 'speed': 4.0, 'rng_seed': 3, 'date': '2026-12-14',
       'start_time_s': 1000.0, 'wait_for_subscribers': 1, 'reliable': True}
TOPICS = {'/imu/mag': MagneticField, '/imu/data': Imu, '/battery_state': BatteryState,
          '/gps/fix': NavSatFix}


def _s(stamp) -> float:
    return Time.from_msg(stamp).nanoseconds * 1e-9 - 1000.0


@pytest.mark.ros
def test_the_drone_publishes_its_mag_attitude_current_and_fix_as_its_flight_says(ros, tmp_path):
    config_path = tmp_path / 'sensor.yaml'
    config_path.write_text(yaml.safe_dump(SENSOR))
    truth_path = tmp_path / 'truth.yaml'
    got: dict[str, list] = {topic: [] for topic in TOPICS}
    for topic, kind in TOPICS.items():
        ros.node.create_subscription(kind, topic, got[topic].append, RELIABLE)
    drone = ros.launch('helmholtz_sim.drone', {**RUN, 'sensor_config': str(config_path),
                                               'truth_file': str(truth_path)})

    def topics():
        if ('drone', '/') not in ros.node.get_node_names_and_namespaces():
            return None
        return dict(ros.node.get_publisher_names_and_types_by_node('drone', '/'))
    assert ros.spin_until(lambda: got['/imu/mag'] and topics()), ros.output(drone)
    assert topics() == {'/imu/mag': ['sensor_msgs/msg/MagneticField'],
                        '/imu/data': ['sensor_msgs/msg/Imu'],
                        '/battery_state': ['sensor_msgs/msg/BatteryState'],
                        '/gps/fix': ['sensor_msgs/msg/NavSatFix'],
                        '/rosout': ['rcl_interfaces/msg/Log'],
                        '/parameter_events': ['rcl_interfaces/msg/ParameterEvent']}
    assert ros.spin_until(lambda: drone.poll() is not None, timeout_s=60.0), ros.output(drone)
    ros.spin_until(lambda: len(got['/imu/mag']) >= 400, timeout_s=5.0)
    out = ros.output(drone)
    assert drone.returncode == 0, out
    assert 'flight complete: 400 readings in 4 s of sim time' in out
    assert 'truth: calibrated = M (raw - b - c u(t - tau))' in out and 'mounting YAW_315' in out

    # reliable: every message, stamped on the tick grid from 1000 s; 100 Hz, 10 Hz, 5 Hz
    stamps = {t: np.array([_s(m.header.stamp) for m in got[t]]) for t in TOPICS}
    for topic, every in (('/imu/mag', 1), ('/imu/data', 1), ('/battery_state', 10),
                         ('/gps/fix', 20)):
        assert_allclose(stamps[topic], np.arange(0, 400, every) * 0.01, atol=1e-9)
    assert {m.header.frame_id for m in got['/imu/mag']} == {'mag_link'}
    assert {m.header.frame_id for m in got['/imu/data']} == {'base_link'}

    # the attitude is the AHRS's of the seeded flight (x, y, z, w), with its covariance
    c = DroneConfig(duration_s=4.0, rng_seed=3)
    run = flight(c)
    quats = np.array([[m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w]
                      for m in got['/imu/data']])
    assert_allclose(quats, run.ahrs_xyzw, atol=1e-15)
    std = np.hypot(np.radians(c.ahrs_noise_deg), np.radians(c.ahrs_bias_deg))
    assert_allclose(np.array(got['/imu/data'][0].orientation_covariance)[[0, 4, 8]], std ** 2)
    assert got['/imu/data'][0].angular_velocity_covariance[0] == -1.0

    # the reading: the sensor's view, through the mounting, of the site field in the body
    # frame plus the stray field of the current tau earlier
    ambient = AmbientField(main_T=tuple(igrf_ned(Site(55.625, 11.672, 80.0),
                                                 datetime.date(2026, 12, 14))),
                           crustal_T=(120.0e-9, -40.0e-9, 230.0e-9),
                           diurnal_amplitude_T=(20.0e-9, 8.0e-9, -12.0e-9),
                           time_of_day_s=36000.0)
    world = ned_to_enu(ambient.at(run.t_s))
    body = np.einsum('nji,nj->ni', run.attitudes, world)
    sensor = load_sensor_config(config_path)
    model = SensorModel(sensor)
    expected = np.array([model.raw(c.mounting.T @ (b + s), t)
                         for b, s, t in zip(body, run.stray_T, run.t_s)])
    raw = np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z]
                    for m in got['/imu/mag']])
    assert_allclose(raw, expected, rtol=0, atol=1e-15)
    # in the contract's form, with the truth file's numbers
    truth = yaml.safe_load(truth_path.read_text())
    assert truth['kind'] == 'drone_truth' and truth['site']['date'] == '2026-12-14'
    reference = drone_truth(c, sensor)
    for key in ('matrix', 'offset_T', 'mounting', 'interference'):
        assert truth[key] == reference[key], key
    term = truth['interference'][0]
    u = -np.interp(run.t_s - term['delay_s'], run.t_s, run.current_A)
    calibrated = (raw - truth['offset_T'] - np.outer(u, term['coefficient'])) @ np.array(
        truth['matrix']).T
    assert_allclose(calibrated, body, atol=1e-13)
    assert np.ptp(np.linalg.norm(raw, axis=1)) > 10e-6

    # the current, negative discharging, within 5 sigma of its noise; the voltage
    current = np.array([m.current for m in got['/battery_state']])
    assert np.all(np.abs(current + run.current_A[::10]) < 5 * 0.05)
    assert_allclose([m.voltage for m in got['/battery_state']], run.voltage_V[::10])
    assert {m.power_supply_status for m in got['/battery_state']} == {
        BatteryState.POWER_SUPPLY_STATUS_DISCHARGING}
    # the fix: the flight's position within 5 sigma of the GPS noise
    fixes = np.array([[m.latitude, m.longitude, m.altitude] for m in got['/gps/fix']])
    true = np.array([geodetic(p, 55.625, 11.672, 80.0) for p in run.positions_m[::20]])
    metres = (fixes - true) * [111195.0, 111195.0 * np.cos(np.radians(55.625)), 1.0]
    assert np.all(np.abs(metres) < 5 * np.array([1.5, 1.5, 3.0]))
    assert_array_equal([m.status.status for m in got['/gps/fix']], 0)


def test_the_config_file_spells_out_every_default():
    from helmholtz_sim.drone import PARAMETERS

    config = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'drone.yaml'
    params = yaml.safe_load(config.read_text())['/**/drone']['ros__parameters']
    assert params == {row.name: row.default for row in PARAMETERS}
