"""The tumbling_robot node in its own process: only its two topics, the field it publishes."""

from __future__ import annotations

import datetime

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import MagneticField, Temperature
import yaml

from helmholtz_sim.geomagnetic import AmbientField
from helmholtz_sim.tumble_motion import TumbleConfig, TumbleMotion
from magcal_node.field.geomagnetic import igrf_ned, Site
from magcal_node.sensor.model import calibration_truth, load_sensor_config

#: A robot's MEMS compass with tens of uT of hard iron and about a degree of soft iron,
#: ideal otherwise (no noise, non-linearity or quantization): the modulus is exact.
SENSOR = {'offset_T': [32.0e-6, -24.0e-6, 38.0e-6], 'sensitivity': [1.082, 0.915, 1.037],
          'nonorthogonality_rad': [0.015, -0.011, 0.019],
          'misalignment_rad': [0.035, -0.052, 0.087], 'noise_T': 0.0, 'nonlinearity_T': 0.0,
          'quantization_T': 0.0, 'temperature_noise_C': 0.0}
#: Sensor-data QoS (best effort, as the robot publishes) with a reader history deep enough that
#: a loaded machine's late callbacks do not overwrite readings.
BEST_EFFORT = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.BEST_EFFORT)
RUN = {'duration_s': 4.0, 'speed': 4.0, 'rng_seed': 3, 'date': '2026-12-14',
       'start_time_s': 1000.0, 'wait_for_subscribers': 1, 'diurnal_period_s': 60.0}


def _s(stamp) -> float:
    return Time.from_msg(stamp).nanoseconds * 1e-9


@pytest.mark.ros
def test_robot_publishes_only_the_distorted_site_field_and_the_temperature(ros, tmp_path):
    config_path = tmp_path / 'sensor.yaml'
    config_path.write_text(yaml.safe_dump(SENSOR))
    fields: list[MagneticField] = []
    temps: list[Temperature] = []
    ros.node.create_subscription(MagneticField, 'imu/mag', fields.append,
                                 BEST_EFFORT)
    ros.node.create_subscription(Temperature, 'temperature/sensor', temps.append,
                                 BEST_EFFORT)
    robot = ros.launch('helmholtz_sim.tumbling_robot', {**RUN, 'sensor_config': str(config_path)})

    def topics():
        names = ros.node.get_node_names_and_namespaces()
        if ('tumbling_robot', '/') not in names:
            return None
        return dict(ros.node.get_publisher_names_and_types_by_node('tumbling_robot', '/'))
    assert ros.spin_until(lambda: fields and topics()), ros.output(robot)
    assert topics() == {'/imu/mag': ['sensor_msgs/msg/MagneticField'],
                        '/temperature/sensor': ['sensor_msgs/msg/Temperature'],
                        '/rosout': ['rcl_interfaces/msg/Log'],
                        '/parameter_events': ['rcl_interfaces/msg/ParameterEvent']}
    assert ros.node.get_subscriber_names_and_types_by_node('tumbling_robot', '/') == []
    assert ros.spin_until(lambda: robot.poll() is not None, timeout_s=60.0), ros.output(robot)
    ros.spin_until(lambda: False, timeout_s=0.3)   # the last messages in flight
    out = ros.output(robot)
    assert robot.returncode == 0, out
    assert 'truth: calibrated = M (raw - b)' in out and 'tumble complete: 400 readings' in out

    # stamps: 1000 s plus the tick, at 100 Hz; the best-effort stream may lose a few
    t = np.array([_s(m.header.stamp) for m in fields]) - 1000.0
    ticks = np.round(t / 0.01).astype(int)
    assert_allclose(t, ticks * 0.01, atol=1e-9)
    assert len(set(ticks)) == len(ticks) > 0.9 * 400 and ticks.max() <= 399
    assert {m.header.frame_id for m in fields} == {'imu_link'}
    raw = np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z]
                    for m in fields])

    # through the sensor's inverse the reading is the site field's modulus at its time
    ambient = AmbientField(main_T=tuple(igrf_ned(Site(55.625, 11.672, 80.0),
                                                 datetime.date(2026, 12, 14))),
                           crustal_T=(120.0e-9, -40.0e-9, 230.0e-9),
                           diurnal_amplitude_T=(20.0e-9, 8.0e-9, -12.0e-9),
                           diurnal_period_s=60.0, time_of_day_s=36000.0)
    truth = calibration_truth(load_sensor_config(config_path))
    site_modulus = np.linalg.norm(ambient.at(ticks * 0.01), axis=1)
    calibrated = (raw - truth.offset) @ truth.matrix.T
    assert_allclose(np.linalg.norm(calibrated, axis=1), site_modulus, rtol=1e-10)
    assert np.ptp(site_modulus) > 1e-9                            # the diurnal variation
    assert np.ptp(np.linalg.norm(raw, axis=1)) > 10e-6   # uncalibrated: hard and soft iron
    # and the field turns with the robot as the seeded motion says
    motion = TumbleMotion(TumbleConfig(duration_s=4.0, rng_seed=3))
    attitudes = np.array([motion.advance() for _ in range(400)])[ticks]
    body = np.einsum('nji,nj->ni', attitudes, ambient.at(ticks * 0.01))
    assert_allclose(calibrated, body, atol=1e-13)
    assert np.degrees(np.arccos(np.clip(body[0] @ body[-1] / (site_modulus[0]
                                                              * site_modulus[-1]), -1, 1))) > 5

    # the temperature once per second of sim time, stamped like the readings
    temp_t = [_s(m.header.stamp) - 1000.0 for m in temps]
    assert 3 <= len(temps) <= 4
    assert_allclose(temp_t, np.round(temp_t), atol=1e-9)
    assert_array_equal([m.temperature for m in temps], 20.0)


def test_the_config_file_spells_out_every_default():
    import pathlib

    from helmholtz_sim.tumbling_robot import PARAMETERS

    config = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'tumbling_robot.yaml'
    params = yaml.safe_load(config.read_text())['/**/tumbling_robot']['ros__parameters']
    assert params == {row.name: row.default for row in PARAMETERS}
