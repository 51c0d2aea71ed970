"""The PX4 ULog reader against pyulog read directly, its frame conversion and its bad input."""

from __future__ import annotations

import os
import sys

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.field.geomagnetic import igrf_enu
from magcal_node.ingest.vehicle_log import (
    attitude, AttitudeError, enu_flu_from_euler_ned, enu_flu_from_ned_frd, enu_yaw_deg,
    LogTopicError, magnetometer, position, scalar)
from magcal_node.ingest.vehicle_sources import open_vehicle_log

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import vehicle_log_synth as synth  # noqa: E402 - the synthetic flights, beside conftest.py

REAL = synth.ULOG_TEMPLATE


@pytest.fixture(scope='module')
def direct():
    from pyulog import ULog
    return ULog(str(REAL))


def test_readings_are_pyulogs_gauss_in_tesla_at_timestamp_sample(direct):
    log = open_vehicle_log(REAL)
    mag = magnetometer(log, 'sensor_mag')
    data = direct.get_dataset('sensor_mag').data
    assert mag.name == 'sensor_mag/0' and mag.frame_id == 'sensor_mag/0'
    assert_array_equal(mag.time, data['timestamp_sample'] * 1e-6)
    expected = np.stack([data['x'], data['y'], data['z']], axis=1).astype(float) * 1e-4
    assert_array_equal(mag.values, expected)


def test_attitude_is_pyulogs_q_turned_into_enu_flu(direct):
    log = open_vehicle_log(REAL)
    att = attitude(log, 'vehicle_attitude/0')
    data = direct.get_dataset('vehicle_attitude').data
    wxyz = np.stack([data[f'q[{i}]'] for i in range(4)], axis=1).astype(float)
    ned = Rotation.from_quat(wxyz[:, [1, 2, 3, 0]])
    t_enu_ned = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
    t_frd_flu = np.diag([1.0, -1.0, -1.0])
    expected = t_enu_ned @ ned.as_matrix() @ t_frd_flu
    assert_allclose(Rotation.from_quat(att.values).as_matrix(), expected, atol=1e-6)
    assert_array_equal(att.time, data['timestamp_sample'] * 1e-6)


def test_attitude_resets_of_the_estimator_are_named_with_their_time_and_size(direct):
    data = direct.get_dataset('vehicle_attitude').data
    steps = np.flatnonzero(np.diff(data['quat_reset_counter'].astype(int))) + 1
    assert len(steps) == 2   # the real log: EKF2 reset its attitude twice
    note = attitude(open_vehicle_log(REAL), 'vehicle_attitude').note
    for k in steps:
        size = np.degrees(2.0 * np.arccos(min(1.0, abs(float(data['delta_q_reset[0]'][k])))))
        assert f'{data["timestamp_sample"][k] * 1e-6:.3f} s ({size:.2f} deg)' in note
    assert 'reset its attitude 2 times (quat_reset_counter)' in note


def test_a_log_without_attitude_resets_says_none():
    from magcal_node.ingest.vehicle_log import attitude_reset_note
    time = np.arange(4.0)
    assert attitude_reset_note(time, np.zeros(4, np.uint8)) == ''
    assert attitude_reset_note(time, None) == ''
    note = attitude_reset_note(time, np.array([3, 3, 4, 4], np.uint8))
    assert 'reset its attitude 1 time (quat_reset_counter) at 2.000 s (size not logged)' in note


def test_current_and_position_are_pyulogs_fields(direct):
    log = open_vehicle_log(REAL)
    current = scalar(log, 'battery_status')
    battery = direct.get_dataset('battery_status').data
    assert current.source == 'battery_status/0:current_a' and current.unit == 'A'
    assert_array_equal(current.values, battery['current_a'].astype(float))
    fixes = position(log, None)
    gps = direct.get_dataset('vehicle_gps_position').data
    assert fixes.name == 'vehicle_gps_position/0'
    good = gps['latitude_deg'] != 0
    assert_array_equal(fixes.values[:, 0], gps['latitude_deg'][good])
    assert_array_equal(fixes.values[:, 2], gps['altitude_msl_m'][good].astype(float))
    assert log.utc_date().isoformat() == '2024-03-18'


def test_real_log_heading_north_reads_the_field_the_attitude_predicts():
    """The real SITL log: level heading north, its readings are IGRF in the body.

    ENU yaw +90 deg, and the sensor (FRD) reads IGRF rotated into the body by the reader's
    attitude: the mean differs by less than 0.5 uT (the simulator's own field model), the
    readings scatter by its ~0.6 uT noise; a flipped axis or yaw would differ by tens of uT.
    """
    log = open_vehicle_log(REAL)
    mag, att = magnetometer(log, None), attitude(log, None)
    yaw = enu_yaw_deg(att.values)
    assert np.all(np.abs(yaw - 90.0) < 3.0)
    index = np.searchsorted(att.time, mag.time).clip(0, len(att) - 1)
    world = igrf_enu(47.3977, 8.5456, 488.0, log.utc_date())[0]
    body_flu = Rotation.from_quat(att.values[index]).inv().apply(world)
    body_frd = body_flu * np.array([1.0, -1.0, -1.0])
    difference = mag.values - body_frd
    assert np.linalg.norm(difference.mean(axis=0)) < 0.5e-6
    assert np.max(np.linalg.norm(difference, axis=1)) < 3e-6
    assert body_frd[0, 0] > 15e-6 and body_frd[0, 2] > 35e-6  # north and down


def test_yaw_sign_ned_to_enu():
    """A yaw of 90 deg to the east in NED is a yaw of -90 deg about ENU up.

    NED yaw 0 (heading north) is ENU yaw +90; NED yaw +90 (heading east) is ENU yaw 0, the
    nose along ENU +x (east), the FLU left axis north, up up.
    """
    q = enu_flu_from_euler_ned([0.0, 0.0], [0.0, 0.0], [0.0, 90.0])
    assert_allclose(enu_yaw_deg(q), [90.0, 0.0], atol=1e-12)
    nose = Rotation.from_quat(q).apply([1.0, 0.0, 0.0])
    assert_allclose(nose, [[0, 1, 0], [1, 0, 0]], atol=1e-12)
    left = Rotation.from_quat(q[1]).apply([0.0, 1.0, 0.0])   # FLU left of an east heading
    assert_allclose(left, [0, 1, 0], atol=1e-12)            # is north
    up = Rotation.from_quat(q).apply([0.0, 0.0, 1.0])
    assert_allclose(up, [[0, 0, 1], [0, 0, 1]], atol=1e-12)
    turned = Rotation.from_quat(q[0]).inv() * Rotation.from_quat(q[1])
    assert_allclose(turned.as_rotvec(), [0, 0, -np.pi / 2], atol=1e-12)
    px4 = Rotation.from_euler('ZYX', [[90.0, 0, 0]], degrees=True).as_quat()
    assert_allclose(enu_flu_from_ned_frd(px4), q[1:], atol=1e-12)


def test_synthetic_ulog_reads_back_the_flight(tmp_path):
    sim = synth.flight(duration_s=30.0)
    path = synth.write_ulog(tmp_path / 'flight.ulg', sim)
    log = open_vehicle_log(path)
    mag, att = magnetometer(log, None), attitude(log, None)
    assert_allclose(mag.values, sim.raw, atol=1e-11)  # float32 gauss
    assert_allclose(mag.time, sim.t_mag, atol=1e-6)
    same = np.abs(np.sum(att.values * sim.q_enu, axis=1))
    assert_allclose(same, 1.0, atol=1e-6)


def _broken_ulog(tmp_path, scale):
    from pyulog import ULog

    ulog = ULog(str(REAL))
    data = ulog.get_dataset('vehicle_attitude').data
    data['q[0]'] = (data['q[0]'] * scale).astype(np.float32)
    path = tmp_path / 'broken.ulg'
    ulog.write_ulog(str(path))
    return path


def test_non_unit_quaternion_is_named(tmp_path):
    log = open_vehicle_log(_broken_ulog(tmp_path, 1.5))
    with pytest.raises(AttitudeError, match=r'a non-unit \(norm 1\.\d+\) quaternion at '
                                            r'sample 0'):
        attitude(log, 'vehicle_attitude')


def test_nan_quaternion_is_named(tmp_path):
    log = open_vehicle_log(_broken_ulog(tmp_path, np.nan))
    with pytest.raises(AttitudeError, match='a NaN quaternion at sample 0'):
        attitude(log, 'vehicle_attitude')


def test_attitude_topic_of_another_type_lists_the_attitude_topics():
    log = open_vehicle_log(REAL)
    with pytest.raises(LogTopicError, match=r'--attitude battery_status is battery_status, '
                                            r'a type that gives no attitude \(the attitude '
                                            r'topics: vehicle_attitude/0\)'):
        attitude(log, 'battery_status')


def test_log_without_raw_magnetometer_data(tmp_path):
    from pyulog import ULog

    path = tmp_path / 'nomag.ulg'
    ULog(str(REAL), message_name_filter_list=['vehicle_attitude']).write_ulog(str(path))
    with pytest.raises(LogTopicError, match='no raw magnetometer data in the log'):
        magnetometer(open_vehicle_log(path), None)


def test_not_a_ulog(tmp_path):
    from magcal_node.ingest.ulog import ULogError

    path = tmp_path / 'text.ulg'
    path.write_text('not a log\n')
    with pytest.raises(ULogError, match='not a readable ULog'):
        open_vehicle_log(path)
