"""``magcal fit SOURCE --attitude``: a ULog, a DataFlash log and a bag through one command."""

from __future__ import annotations

import json
import math
import os
import sys

import numpy as np
import pytest

_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
try:
    import magcal_node  # noqa: F401
except ImportError:  # a source checkout without the workspace installed
    sys.path.insert(0, _PACKAGE_ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from magcal_node.cli import main  # noqa: E402
from magcal_node.ingest.bags import BagWriter  # noqa: E402
from magcal_node.ingest.vehicle_bag import imu_messages, write_vehicle_bag  # noqa: E402
import vehicle_log_synth as synth  # noqa: E402


@pytest.fixture(scope='module')
def flight():
    return synth.flight(duration_s=120.0, rng_seed=11)


def _bag(path, sim, *, attitude_time=None, quat=None, fixes=None):
    time = sim.t_att if attitude_time is None else attitude_time
    quat = sim.q_enu if quat is None else quat
    fixes = np.tile(synth.SITE, (len(sim.t_gps), 1)) if fixes is None else fixes
    return write_vehicle_bag(path, magnetometer=('/imu/mag', sim.t_mag, sim.raw, 'imu_link'),
                             attitude=('/imu/data', time, quat),
                             currents=[('/battery_state', sim.t_bat, sim.current)],
                             position=('/gps/fix', sim.t_gps, fixes))


def _fit(capsys, *args):
    code = main(['fit', *map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize('kind', ['ulog', 'dataflash', 'bag'])
def test_one_flight_fits_through_the_same_command(kind, flight, tmp_path, capsys):
    """The flight as a ULog, a DataFlash log and a bag: offsets and coupling within 4 sigma."""
    if kind == 'ulog':
        path, topics = synth.write_ulog(tmp_path / 'f.ulg', flight), ('vehicle_attitude',
                                                                      'battery_status')
    elif kind == 'dataflash':
        path, topics = synth.write_dataflash(tmp_path / 'f.bin', flight), ('ATT', 'BAT')
    else:
        path, topics = _bag(tmp_path / 'f', flight), ('/imu/data', '/battery_state')
    out_yaml = tmp_path / 'cal.yaml'
    code, out, err = _fit(capsys, path, '--attitude', topics[0], '--current', topics[1],
                          '--date', synth.DATE.isoformat(), '--json', '--out', out_yaml)
    result = json.loads(out)
    assert code == 0 and result['success'] and result['method'] == 'attitude', err
    assert out_yaml.is_file()
    assert 'IGRF-14 at' in err and '1200 readings' in err
    std = result['std']
    for axis, truth in zip('xyz', flight.offset):
        value = result['offset'][('xyz').index(axis)]
        assert abs(value - truth) < 4 * std[f'b_{axis}'], (axis, value, truth)
    (term,) = result['interference']
    for j in range(3):
        assert abs(term['coefficient'][j] - flight.coupling[j]) < 4 * term['coefficient_std'][j]
    assert result['operation']['heldout_rms_T'] < 0.2 * \
        result['operation']['heldout_rms_without_interference_T']


@pytest.mark.parametrize('name, attitude, current', [
    ('px4_ulog/sim_flight.ulg', 'vehicle_attitude', 'battery_status'),
    ('ardupilot_bin/sim_flight.bin', 'ATT', 'BAT')])
def test_the_shipped_simulator_logs_are_the_generators_and_fit(name, attitude, current, tmp_path,
                                                               capsys):
    """bags/*/sim_flight.*: written by vehicle_log_synth's default flight, fitted as shipped."""
    shipped = synth.REPO / 'bags' / name
    writer = synth.write_ulog if name.endswith('.ulg') else synth.write_dataflash
    again = writer(tmp_path / shipped.name, synth.flight())
    assert again.read_bytes() == shipped.read_bytes(), 'regenerate it (bags/README.md)'
    code, out, err = _fit(capsys, shipped, '--attitude', attitude, '--current', current,
                          '--json')
    result = json.loads(out)
    assert code == 0 and result['success'], err
    truth = synth.flight()
    for axis, value in zip('xyz', truth.offset):
        assert abs(result['parameters'][f'b_{axis}'] - value) < 4 * result['std'][f'b_{axis}']


def test_real_ulog_fails_by_name_and_real_dataflash_in_one_line(capsys):
    code, out, err = _fit(capsys, synth.ULOG_TEMPLATE, '--attitude', 'vehicle_attitude',
                          '--json')
    result = json.loads(out)
    assert code == 1 and not result['success'] and result['method'] == 'attitude'
    assert result['unobservable'], 'a level vehicle heading north determines no offsets'
    assert 'Traceback' not in err
    code, out, err = _fit(capsys, synth.ARDUPILOT_BIN, '--attitude', 'ATT', '--topic', 'MAG')
    lines = err.strip().splitlines()
    assert code == 1 and out == ''
    assert lines[-1].startswith('magcal fit: error: ') and '8' in lines[-1]
    assert 'undid COMPASS_OFS, DIA, ODI' in err


def _one_line_error(capsys, *args):
    code, out, err = _fit(capsys, *args)
    assert code == 1 and out == '', (out, err)
    last = err.strip().splitlines()[-1]
    assert last.startswith('magcal fit: error: ') and 'Traceback' not in err
    return last


def test_the_attitude_bias_options_state_the_nuisance_s_prior(flight, tmp_path, capsys):
    good = _bag(tmp_path / 'good', flight)
    for text in ('1,2', 'x', '-1'):
        assert '--attitude-bias-std is one or three values 0..90 deg' in _one_line_error(
            capsys, good, '--attitude', '/imu/data', '--attitude-bias-std', text)
    assert '--attitude-bias-time must be positive' in _one_line_error(
        capsys, good, '--attitude', '/imu/data', '--attitude-bias-time', '0')
    code, out, _ = _fit(capsys, good, '--attitude', '/imu/data', '--current', '/battery_state',
                        '--date', synth.DATE.isoformat(), '--attitude-bias-std', '0.1,0.1,0.3',
                        '--attitude-bias-time', '20', '--json')
    operation = json.loads(out)['operation']
    assert code == 0 and operation['attitude_bias_frame'] == 'world'
    assert abs(operation['attitude_bias_std_rad']
               - math.radians(math.sqrt((0.01 + 0.01 + 0.09) / 3.0))) < 1e-12
    assert operation['attitude_bias_knots'] > 1 and operation['attitude_bias_spacing_s'] <= 2.5


def test_readings_in_an_attitude_gap_are_left_out_and_named(flight, tmp_path, capsys):
    """A logger's dropout of the attitude: its readings are left out, as the node does."""
    keep = (flight.t_att < flight.t0 + 40.0) | (flight.t_att > flight.t0 + 45.0)
    path = _bag(tmp_path / 'gap', flight, attitude_time=flight.t_att[keep],
                quat=flight.q_enu[keep])
    code, out, err = _fit(capsys, path, '--attitude', '/imu/data', '--current',
                          '/battery_state', '--date', synth.DATE.isoformat(), '--json')
    assert code == 0, err
    assert '51 of 1200 readings in 1 gap of the attitude longer than 0.5 s, the longest ' \
           '5.080 s from 1039.960 s to 1045.040 s left out' in err
    left_out = json.loads(out)['n_samples']
    # slerped across when the user says the gap is short enough
    code, out, err = _fit(capsys, path, '--attitude', '/imu/data', '--current',
                          '/battery_state', '--date', synth.DATE.isoformat(), '--json',
                          '--max-attitude-gap', '6')
    assert code == 0 and 'gap' not in err and json.loads(out)['n_samples'] == left_out + 51
    assert 'must be positive' in _one_line_error(capsys, path, '--attitude', '/imu/data',
                                                 '--max-attitude-gap', '0')


def test_attitude_gaps_and_coverage_holding_too_many_readings_are_named(flight, tmp_path,
                                                                        capsys):
    holes = np.zeros(len(flight.t_att), bool)
    for start in (20.0, 50.0, 80.0):   # three dropouts of 10 s: 300 of 1200 readings
        holes |= (flight.t_att > flight.t0 + start) & (flight.t_att < flight.t0 + start + 10.0)
    path = _bag(tmp_path / 'gaps', flight, attitude_time=flight.t_att[~holes],
                quat=flight.q_enu[~holes])
    line = _one_line_error(capsys, path, '--attitude', '/imu/data')
    assert 'the attitude stamps do not cover the readings: 3 gaps of the attitude longer ' \
           'than 0.5 s, the longest' in line and 'of 1200 readings' in line
    late = flight.t_att >= flight.t0 + 100.0
    path = _bag(tmp_path / 'late', flight, attitude_time=flight.t_att[late],
                quat=flight.q_enu[late])
    line = _one_line_error(capsys, path, '--attitude', '/imu/data')
    assert 'the attitude stamps do not cover the readings: a gap of 99.987 s (the attitude ' \
           'covers 1100.000 s to 1119.960 s, the readings 1000.013 s to 1119.913 s; 1000 of ' \
           '1200 readings outside)' in line


def test_bad_attitude_position_and_magnetometer_are_one_line(flight, tmp_path, capsys):
    quat = flight.q_enu.copy()
    quat[7] *= 0.9
    path = _bag(tmp_path / 'nonunit', flight, quat=quat)
    assert 'a non-unit (norm 0.9) quaternion at sample 7' in \
        _one_line_error(capsys, path, '--attitude', '/imu/data')
    good = _bag(tmp_path / 'good', flight)
    assert 'a type that gives no attitude (the attitude topics: /imu/data)' in \
        _one_line_error(capsys, good, '--attitude', '/gps/fix')
    far = np.tile([95.0, 8.5, 400.0], (len(flight.t_gps), 1))
    path = _bag(tmp_path / 'far', flight, fixes=far)
    assert "latitude 95 deg (position 0) is outside IGRF's range -90..90 deg" in \
        _one_line_error(capsys, path, '--attitude', '/imu/data')
    assert 'latitude must be in -90..90 deg' in \
        _one_line_error(capsys, good, '--attitude', '/imu/data', '--site', '95,8')
    assert 'not both' in _one_line_error(capsys, good, '--attitude', '/imu/data', '--site',
                                         '47,8', '--position', '/gps/fix')
    assert '--field igrf (the default), not --field 50uT' in \
        _one_line_error(capsys, good, '--attitude', '/imu/data', '--field', '50uT')
    nomag = tmp_path / 'nomag'
    with BagWriter(nomag) as writer:
        writer.add_topic('/imu/data', 'sensor_msgs/msg/Imu')
        for t, data in zip(flight.t_att[:50], imu_messages(flight.t_att[:50],
                                                           flight.q_enu[:50], 'base')):
            writer.write('/imu/data', int(t * 1e9), data)
    assert 'no raw magnetometer data in the log (it has /imu/data (sensor_msgs/msg/Imu))' in \
        _one_line_error(capsys, nomag, '--attitude', '/imu/data', '--site', '47,8')


def test_a_ulog_without_attitude_fits_its_modulus(flight, tmp_path, capsys):
    path = synth.write_ulog(tmp_path / 'f.ulg', flight)
    code, out, err = _fit(capsys, path, '--field', 'igrf', '--site', '47.3977,8.5456,488',
                          '--date', '2024-03-18', '--json')
    result = json.loads(out)
    assert result['method'] == 'scalar' and result['n_samples'] == len(flight.raw)


def test_a_bag_of_px4s_bridge_fits(flight, tmp_path, capsys):
    """PX4's VehicleAttitude (NED/FRD, PX4 boot-time stamps) beside a ROS MagneticField."""
    from rosbags.typesys import get_types_from_msg
    from scipy.spatial.transform import Rotation

    from magcal_node.ingest.bag_types import magcal_typestore
    from magcal_node.ingest.vehicle_bag import magnetic_field_messages

    store = magcal_typestore()
    store.register(get_types_from_msg('uint64 timestamp\nuint64 timestamp_sample\n'
                                      'float32[4] q\nfloat32[4] delta_q_reset\n'
                                      'uint8 quat_reset_counter\n',
                                      'px4_msgs/msg/VehicleAttitude'))
    cls = store.types['px4_msgs/msg/VehicleAttitude']
    wxyz = synth.ned_frd(flight.q_enu).as_quat()[:, [3, 0, 1, 2]]
    t0 = 1.7e9  # ROS wall-clock time of the flight's start; PX4 counts from its boot
    path = tmp_path / 'bridge'
    with BagWriter(path, typestore=store) as writer:
        writer.add_topic('/fmu/out/vehicle_attitude', 'px4_msgs/msg/VehicleAttitude')
        writer.add_topic('/mag', 'sensor_msgs/msg/MagneticField')
        items = [(t, 'a', i) for i, t in enumerate(flight.t_att)]
        items += [(t, 'm', i) for i, t in enumerate(flight.t_mag)]
        mags = magnetic_field_messages(flight.t_mag + t0, flight.raw, 'sensor_mag')
        for t, kind, i in sorted(items):
            if kind == 'm':
                writer.write('/mag', int((t + t0) * 1e9), mags[i])
                continue
            boot_us = int(t * 1e6)
            msg = cls(timestamp=boot_us, timestamp_sample=boot_us,
                      q=np.ascontiguousarray(wxyz[i], dtype=np.float32),
                      delta_q_reset=np.zeros(4, np.float32), quat_reset_counter=0)
            writer.write('/fmu/out/vehicle_attitude', int((t + t0) * 1e9),
                         store.serialize_cdr(msg, 'px4_msgs/msg/VehicleAttitude'))
    code, out, err = _fit(capsys, path, '--attitude', '/fmu/out/vehicle_attitude', '--site',
                          ','.join(map(str, synth.SITE)), '--date', synth.DATE.isoformat(),
                          '--json')
    result = json.loads(out)
    assert 'stamped by the receive time' in err
    assert result['method'] == 'attitude'
    # No current channel: the stray field c I(t) stays in the residual, but the attitude is
    # the vehicle's: the sensor's FRD frame is the body's (PX4 rotation NONE), i.e. the
    # sensor -> FLU body rotation is diag(1, -1, -1), within the soft iron's few degrees.
    assert result['mounting']['name'] == 'NONE' and result['mounting']['angle_off_deg'] < 3.0
    rotation = np.asarray(result['mounting']['rotation'])
    off = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]) @ rotation).magnitude()
    assert off < np.radians(3.0)
