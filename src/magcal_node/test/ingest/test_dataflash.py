"""The ArduPilot DataFlash reader against pymavlink read directly, and what it undoes."""

from __future__ import annotations

import os
import sys

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.ingest.vehicle_log import (
    attitude, AttitudeError, enu_yaw_deg, LogTopicError, magnetometer, position, scalar)
from magcal_node.ingest.vehicle_sources import open_vehicle_log

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import vehicle_log_synth as synth  # noqa: E402 - the synthetic flights, beside conftest.py

REAL = synth.ARDUPILOT_BIN


def _direct(path, name):
    """Return pymavlink's messages ``name`` of ``path`` and the log's parameters."""
    from pymavlink import DFReader

    reader = DFReader.DFReader_binary(str(path), zero_time_base=False)
    messages = []
    while True:
        msg = reader.recv_match(type=name)
        if msg is None:
            break
        messages.append(msg.to_dict())
    return messages, reader.params


@pytest.mark.parametrize('topic, message, suffix',
                         [('MAG', 'MAG', ''), ('MAG2', 'MAG2', '2'), ('MAG[2]', 'MAG3', '3')])
def test_mag_is_pymavlinks_with_the_logged_calibration_undone(topic, message, suffix):
    messages, params = _direct(REAL, message)
    dia = [params[f'COMPASS_DIA{suffix}_{a}'] for a in 'XYZ']
    odi = [params[f'COMPASS_ODI{suffix}_{a}'] for a in 'XYZ']
    ofs = np.array([params[f'COMPASS_OFS{suffix}_{a}'] for a in 'XYZ'])
    matrix = np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]],
                       [odi[1], odi[2], dia[2]]])
    logged = np.array([[m['MagX'], m['MagY'], m['MagZ']] for m in messages], dtype=float)
    motor = np.array([[m['MOfsX'], m['MOfsY'], m['MOfsZ']] for m in messages], dtype=float)
    middle = logged + 0.5 * np.sign(logged) - (motor + 0.5 * np.sign(motor))
    expected = (np.linalg.solve(matrix, middle.T).T - ofs) * 1e-7
    mag = magnetometer(open_vehicle_log(REAL), topic)
    assert mag.name == f'MAG/{int(suffix or 1) - 1}'
    assert_allclose(mag.values, expected, rtol=0, atol=1e-15)
    assert_array_equal(mag.time, [m['TimeUS'] * 1e-6 for m in messages])
    assert 'undid COMPASS_OFS' in mag.note


def test_att_bat_gps_are_pymavlinks_fields():
    log = open_vehicle_log(REAL)
    att = attitude(log, 'ATT')
    messages, _ = _direct(REAL, 'ATT')
    euler = np.array([[m['Yaw'], m['Pitch'], m['Roll']] for m in messages])
    ned = Rotation.from_euler('ZYX', euler, degrees=True).as_matrix()
    t_enu_ned = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
    expected = t_enu_ned @ ned @ np.diag([1.0, -1.0, -1.0])
    assert_allclose(Rotation.from_quat(att.values).as_matrix(), expected, atol=1e-12)
    assert_allclose(enu_yaw_deg(att.values), (90.0 - euler[:, 0] + 180.0) % 360.0 - 180.0,
                    atol=1e-9)
    bat, _ = _direct(REAL, 'BAT')
    assert_array_equal(scalar(log, 'BAT').values, [m['Curr'] for m in bat])
    gps, _ = _direct(REAL, 'GPS')
    fixes = position(log, None)
    assert_array_equal(fixes.values, [[m['Lat'], m['Lng'], m['Alt']] for m in gps])
    assert log.utc_date().isoformat() == '2017-10-29'


def test_synthetic_flight_reads_back_within_the_logs_milligauss(tmp_path):
    sim = synth.flight(duration_s=30.0)
    path = synth.write_dataflash(tmp_path / 'flight.bin', sim)
    log = open_vehicle_log(path)
    assert sorted(log.topics_of_kind('magnetometer')) == ['MAG/0']
    mag = magnetometer(log, None)
    error = mag.values - sim.raw
    # The logged field and motor offset are whole milligauss (truncated): the reader takes
    # each for the middle of its interval, so the error is within about 1 mG and unbiased.
    assert np.max(np.abs(error)) < 1.3e-7
    assert np.all(np.abs(error.mean(axis=0)) < 1e-8)
    att = attitude(log, 'ATT')
    assert_allclose(np.abs(np.sum(att.values * sim.q_enu, axis=1)), 1.0, atol=1e-6)
    assert_allclose(scalar(log, 'BAT/0').values, sim.current, rtol=1e-6)


def test_parameters_of_the_compass_of_each_priority(tmp_path):
    """Since ArduPilot 4.0 MAG/N is by priority: PRIO1_ID names the device OFS2.. apply to."""
    sim = synth.flight(duration_s=20.0)
    second = {}
    for key, value in synth.AP_PARAMS.items():
        for name in ('OFS', 'DIA', 'ODI', 'MOT'):
            key = key.replace(f'COMPASS_{name}_', f'COMPASS_{name}2_')
        second[key.replace('COMPASS_SCALE', 'COMPASS_SCALE2')] = value
    logged = {**second, 'COMPASS_OFS_X': 300.0, 'COMPASS_OFS_Y': -300.0,
              'COMPASS_OFS_Z': 50.0, 'COMPASS_DIA_X': 1.2, 'COMPASS_DEV_ID': 11.0,
              'COMPASS_DEV_ID2': 97539.0, 'COMPASS_PRIO1_ID': 97539.0}
    path = synth.write_dataflash(tmp_path / 'prio.bin', sim, logged, applied=synth.AP_PARAMS)
    mag = magnetometer(open_vehicle_log(path), 'MAG/0')
    assert 'COMPASS_OFS2' in mag.note and 'priority 1 is device id 97539' in mag.note
    assert np.max(np.abs(mag.values - sim.raw)) < 1.3e-7


def test_offsets_learnt_without_parm_come_from_the_logged_offsets(tmp_path):
    """Logged OfsX..Z that disagree with COMPASS_OFS (learnt in flight) are the ones applied."""
    sim = synth.flight(duration_s=20.0)
    stale = {**synth.AP_PARAMS, 'COMPASS_OFS_X': 0.0, 'COMPASS_OFS_Y': 0.0,
             'COMPASS_OFS_Z': 0.0}
    path = synth.write_dataflash(tmp_path / 'learnt.bin', sim, stale, applied=synth.AP_PARAMS)
    mag = magnetometer(open_vehicle_log(path), 'MAG/0')
    assert f'{len(sim.raw)} readings used the logged (learnt) offsets' in mag.note
    # The logged offsets are whole milligauss too: within about 1.5 mG.
    assert np.max(np.abs(mag.values - sim.raw)) < 1.8e-7


def test_yaw_90_to_the_east_is_enu_yaw_0(tmp_path):
    sim = synth.flight(duration_s=4.0)
    sim.q_enu[:] = Rotation.from_euler('z', 0.0).as_quat()  # nose east in ENU
    path = synth.write_dataflash(tmp_path / 'east.bin', sim)
    messages, _ = _direct(path, 'ATT')
    assert_allclose([m['Yaw'] for m in messages], 90.0, atol=1e-4)
    assert_allclose(enu_yaw_deg(attitude(open_vehicle_log(path), 'ATT').values), 0.0,
                    atol=1e-4)


def test_the_ekfs_attitude_jumps_its_texts_announce_are_named(tmp_path):
    sim = synth.flight(duration_s=4.0)
    texts = ((1000.5, 'EKF3 IMU0 tilt alignment complete'),
             (1001.25, 'EKF3 IMU0 yaw aligned using GPS'), (1002.0, 'EKF3 lane switch 1'),
             (1003.0, 'EKF3 IMU1 emergency yaw reset'), (1003.5, 'Mission: 1 WP'))
    path = synth.write_dataflash(tmp_path / 'events.bin', sim, texts=texts)
    note = attitude(open_vehicle_log(path), 'ATT').note
    assert 'reset or switched its attitude 3 times (MSG: "EKF3 IMU0 yaw aligned using GPS" ' \
           'at 1001.250 s, "EKF3 lane switch 1" at 1002.000 s, "EKF3 IMU1 emergency yaw ' \
           'reset" at 1003.000 s)' in note
    quiet = attitude(open_vehicle_log(synth.write_dataflash(tmp_path / 'quiet.bin', sim)),
                     'ATT').note
    assert 'switched' not in quiet


def test_nan_attitude_is_named(tmp_path):
    sim = synth.flight(duration_s=4.0)
    path = synth.write_dataflash(tmp_path / 'nan.bin', sim, nan_attitude=(5,))
    with pytest.raises(AttitudeError, match=r'ATT: a NaN attitude \(Roll, Pitch, Yaw\) at '
                                            r'sample 5 \(t = 1000\.200000 s; 1 of 100 bad\)'):
        attitude(open_vehicle_log(path), 'ATT')


def test_log_without_mag_and_attitude_of_another_type():
    log = open_vehicle_log(REAL)
    with pytest.raises(LogTopicError, match=r'--attitude GPS is GPS, a type that gives no '
                                            r'attitude \(the attitude topics: ATT\)'):
        attitude(log, 'GPS')
    with pytest.raises(LogTopicError, match=r'several raw magnetometer data topics: MAG/0, '
                                            r'MAG/1, MAG/2; pick one with --topic'):
        magnetometer(log, None)


def test_log_without_raw_magnetometer_data(tmp_path):
    sim = synth.flight(duration_s=4.0)
    path = synth.write_dataflash(tmp_path / 'nomag.bin', sim, messages=('ATT', 'BAT', 'GPS'))
    with pytest.raises(LogTopicError, match='no raw magnetometer data in the log'):
        magnetometer(open_vehicle_log(path), None)


def test_any_field_of_one_instance(tmp_path):
    sim = synth.flight(duration_s=4.0)
    path = synth.write_dataflash(tmp_path / 'esc.bin', sim,
                                 messages=('MAG', 'ATT', 'BAT', 'GPS', 'ESC'))
    log = open_vehicle_log(path)
    esc = scalar(log, 'ESC/1:Curr')
    assert esc.source == 'ESC/1:Curr'
    assert_allclose(esc.values, sim.current / 4 + 1, rtol=1e-6)
    assert_allclose(scalar(log, 'ESC[0]:Curr').values, sim.current / 4, rtol=1e-6)
    with pytest.raises(LogTopicError, match=r'ESC is logged for instances 0, 1: name one, '
                                            r'as ESC/0:Curr'):
        scalar(log, 'ESC:Curr')
    with pytest.raises(LogTopicError, match=r'ATT has no numeric field Thr \(fields: '
                                            r'DesRoll, Roll'):
        scalar(log, 'ATT:Thr')
