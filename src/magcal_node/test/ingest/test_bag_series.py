"""A bag's topics as vehicle series: attitude by type, PX4's VehicleAttitude, any field."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.ingest.bag_series import BagLog
from magcal_node.ingest.bags import BagWriter
from magcal_node.ingest.vehicle_bag import (
    encode_stamped, imu_messages, magnetic_field_messages, write_vehicle_bag)
from magcal_node.ingest.vehicle_log import (
    attitude, AttitudeError, enu_yaw_deg, LogTopicError, magnetometer, position, scalar)

#: PX4's msg/VehicleAttitude.msg (v1.14), as the uXRCE-DDS bridge's px4_msgs defines it.
PX4_VEHICLE_ATTITUDE = """uint64 timestamp
uint64 timestamp_sample
float32[4] q
float32[4] delta_q_reset
uint8 quat_reset_counter
"""

T0 = 1.7e9


def _flight(n=200, seed=3):
    rng = np.random.default_rng(seed)
    time = T0 + np.arange(n) * 0.01
    quat = Rotation.random(n, random_state=seed).as_quat()
    field = rng.normal(scale=3e-5, size=(n, 3))
    return time, quat, field


def test_vehicle_bag_reads_back_and_rosbags_agrees(tmp_path):
    from rosbags.typesys import get_typestore, Stores

    time, quat, field = _flight()
    current = np.linspace(-3.0, 25.0, 20)
    fixes = np.tile([47.4, 8.5, 500.0], (10, 1))
    path = write_vehicle_bag(tmp_path / 'bag', magnetometer=('/imu/mag', time, field, 'imu'),
                             attitude=('/imu/data', time, quat),
                             currents=[('/battery_state', time[::10], current)],
                             position=('/gps/fix', time[::20], fixes))
    log = BagLog(path)
    log.prefetch(log.topics())
    mag = magnetometer(log, None)
    assert_array_equal(mag.values, field)
    assert mag.frame_id == 'imu'
    assert_allclose(mag.time, time, atol=1e-6)
    assert_allclose(attitude(log, '/imu/data').values, quat, atol=1e-15)
    assert_allclose(scalar(log, '/battery_state').values, current, rtol=1e-7)  # float32
    assert_allclose(position(log, None).values, fixes)
    store = get_typestore(Stores.ROS2_JAZZY)
    msg = store.deserialize_cdr(magnetic_field_messages(time[:1], field[:1], 'imu')[0],
                                'sensor_msgs/msg/MagneticField')
    assert_array_equal([msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z],
                       field[0])
    imu = store.deserialize_cdr(imu_messages(time[:1], quat[:1], 'base_link')[0],
                                'sensor_msgs/msg/Imu')
    assert_array_equal([imu.orientation.x, imu.orientation.y, imu.orientation.z,
                        imu.orientation.w], quat[0])
    assert imu.angular_velocity_covariance[0] == -1.0
    assert imu.header.stamp.sec == int(time[0])


def _typestore_with_px4():
    from rosbags.typesys import get_types_from_msg

    from magcal_node.ingest.bag_types import magcal_typestore

    store = magcal_typestore()
    store.register(get_types_from_msg(PX4_VEHICLE_ATTITUDE, 'px4_msgs/msg/VehicleAttitude'))
    return store


def _write(path, store, topic, msgtype, msgs, stamps_ns):
    with BagWriter(path, typestore=store) as writer:
        writer.add_topic(topic, msgtype)
        for msg, stamp in zip(msgs, stamps_ns):
            writer.write(topic, int(stamp), store.serialize_cdr(msg, msgtype))


def test_px4_vehicle_attitude_is_ned_frd_and_stamped_by_receive_time(tmp_path):
    """PX4's q (w, x, y, z) FRD->NED: heading east (NED yaw +90) is ENU yaw 0."""
    store = _typestore_with_px4()
    cls = store.types['px4_msgs/msg/VehicleAttitude']
    yaws = np.array([0.0, 90.0, 180.0, -90.0])
    ned = Rotation.from_euler('ZYX', np.c_[yaws, np.zeros(4), np.zeros(4)], degrees=True)
    wxyz = ned.as_quat()[:, [3, 0, 1, 2]].astype(np.float32)
    msgs = [cls(timestamp=1000 + i, timestamp_sample=990 + i, q=np.ascontiguousarray(wxyz[i]),
                delta_q_reset=np.zeros(4, np.float32), quat_reset_counter=0)
            for i in range(4)]
    receive = (T0 + np.arange(4) * 0.1) * 1e9
    _write(tmp_path / 'px4', store, '/fmu/out/vehicle_attitude',
           'px4_msgs/msg/VehicleAttitude', msgs, receive)
    log = BagLog(tmp_path / 'px4')  # decoded from the definition the bag embeds
    att = attitude(log, '/fmu/out/vehicle_attitude')
    assert_allclose(enu_yaw_deg(att.values), [90.0, 0.0, -90.0, 180.0], atol=1e-5)
    assert_allclose(att.time, receive * 1e-9, atol=1e-6)
    assert 'receive time' in att.note and 'reset' not in att.note


def test_px4_vehicle_attitude_resets_in_a_bag_are_named(tmp_path):
    store = _typestore_with_px4()
    cls = store.types['px4_msgs/msg/VehicleAttitude']
    jump = Rotation.from_euler('z', 3.0, degrees=True).as_quat()[[3, 0, 1, 2]]
    msgs = [cls(timestamp=1000 + i, timestamp_sample=990 + i,
                q=np.array([1.0, 0.0, 0.0, 0.0], np.float32),
                delta_q_reset=(jump if i >= 2 else np.array([1.0, 0, 0, 0])).astype(np.float32),
                quat_reset_counter=int(i >= 2)) for i in range(4)]
    receive = (T0 + np.arange(4) * 0.1) * 1e9
    _write(tmp_path / 'px4', store, '/fmu/out/vehicle_attitude',
           'px4_msgs/msg/VehicleAttitude', msgs, receive)
    note = attitude(BagLog(tmp_path / 'px4'), '/fmu/out/vehicle_attitude').note
    assert f'reset its attitude 1 time (quat_reset_counter) at {T0 + 0.2:.3f} s (3.00 deg)' \
        in note


def test_quaternion_pose_and_odometry_attitudes(tmp_path):
    from magcal_node.ingest.bag_types import magcal_typestore

    store = magcal_typestore()
    types = store.types
    time, quat, _ = _flight(n=5)
    stamp = [types['builtin_interfaces/msg/Time'](sec=int(t), nanosec=int(round(t % 1 * 1e9)))
             for t in time]
    head = [types['std_msgs/msg/Header'](stamp=s, frame_id='map') for s in stamp]
    q = [types['geometry_msgs/msg/Quaternion'](x=a, y=b, z=c, w=d) for a, b, c, d in quat]
    point = types['geometry_msgs/msg/Point'](x=1.0, y=2.0, z=3.0)
    pose = [types['geometry_msgs/msg/Pose'](position=point, orientation=o) for o in q]
    cov = types['geometry_msgs/msg/PoseWithCovariance']
    twist = types['geometry_msgs/msg/TwistWithCovariance'](
        twist=types['geometry_msgs/msg/Twist'](
            linear=types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0),
            angular=types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)),
        covariance=np.zeros(36))
    cases = {
        'geometry_msgs/msg/QuaternionStamped': [
            types['geometry_msgs/msg/QuaternionStamped'](header=h, quaternion=o)
            for h, o in zip(head, q)],
        'geometry_msgs/msg/PoseStamped': [
            types['geometry_msgs/msg/PoseStamped'](header=h, pose=p) for h, p in zip(head, pose)],
        'nav_msgs/msg/Odometry': [
            types['nav_msgs/msg/Odometry'](header=h, child_frame_id='base_link',
                                           pose=cov(pose=p, covariance=np.zeros(36)),
                                           twist=twist) for h, p in zip(head, pose)],
    }
    for k, (msgtype, msgs) in enumerate(cases.items()):
        _write(tmp_path / f'b{k}', store, '/att', msgtype, msgs, time * 1e9)
        att = attitude(BagLog(tmp_path / f'b{k}'), '/att')
        assert_allclose(att.values, quat, atol=1e-15, err_msg=msgtype)
        assert_allclose(att.time, time, atol=1e-6)


def test_any_numeric_field_with_and_without_header(tmp_path):
    from magcal_node.ingest.bag_types import magcal_typestore

    store = magcal_typestore()
    throttle = store.types['std_msgs/msg/Float64']
    values = [0.1, 0.5, 0.9]
    stamps = (T0 + np.arange(3)) * 1e9
    _write(tmp_path / 'thr', store, '/throttle', 'std_msgs/msg/Float64',
           [throttle(data=v) for v in values], stamps)
    log = BagLog(tmp_path / 'thr')
    series = scalar(log, '/throttle:data')
    assert_array_equal(series.values, values)
    assert_allclose(series.time, stamps * 1e-9)
    assert series.source == '/throttle:data'
    with pytest.raises(LogTopicError, match=r"no field 'speed' \(fields: data\)"):
        scalar(log, '/throttle:speed')
    with pytest.raises(LogTopicError, match='which has no current: name a numeric field'):
        scalar(log, '/throttle')


def test_imu_without_orientation_is_refused(tmp_path):
    time, quat, field = _flight(n=10)
    raws = imu_messages(time, quat, 'imu')
    raws[3] = raws[3][:len(raws[3]) - 37 * 8] + encode_stamped(
        time[3:4], 'imu', np.r_[quat[3], -1.0, np.zeros(32)][None])[0][-37 * 8:]
    store = _typestore_with_px4()
    with BagWriter(tmp_path / 'imu', typestore=store) as writer:
        writer.add_topic('/imu', 'sensor_msgs/msg/Imu')
        for t, data in zip(time, raws):
            writer.write('/imu', int(t * 1e9), data)
    with pytest.raises(AttitudeError, match=r'without orientation \(orientation_covariance'
                                            r'\[0\] = -1 at message 3\)'):
        attitude(BagLog(tmp_path / 'imu'), '/imu')


def test_non_unit_quaternion_and_other_type(tmp_path):
    time, quat, field = _flight(n=10)
    quat[4] *= 1.01
    path = write_vehicle_bag(tmp_path / 'bag', magnetometer=('/mag', time, field),
                             attitude=('/imu', time, quat))
    log = BagLog(path)
    with pytest.raises(AttitudeError, match=r'/imu: a non-unit \(norm 1\.01\) quaternion at '
                                            r'sample 4'):
        attitude(log, '/imu')
    with pytest.raises(LogTopicError, match=r'--attitude /mag is sensor_msgs/msg/MagneticField, '
                                            r'a type that gives no attitude \(the attitude '
                                            r'topics: /imu\)'):
        attitude(log, '/mag')
    with pytest.raises(LogTopicError, match=r'no topic /nope in the log \(attitude topics: '
                                            r'/imu\)'):
        attitude(log, '/nope')
