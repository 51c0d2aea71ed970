"""The attitude mode's messages as numbers: attitude types, positions, current channels."""

from __future__ import annotations

import math
from types import SimpleNamespace as Msg

import pytest

from magcal_node.ingest.attitude_messages import (attitude_of, attitude_type, AttitudeTypeError,
                                                  BATTERY_STATE, parse_channel, position_of,
                                                  stamp_of)
from magcal_node.ingest.errors import SourceError

Q = Msg(x=0.1, y=0.2, z=0.3, w=0.927)


def test_attitude_types_take_short_names_and_name_the_ones_there_are_for_others():
    assert attitude_type('Imu') == attitude_type('sensor_msgs/Imu') == 'sensor_msgs/msg/Imu'
    assert attitude_type('nav_msgs/msg/Odometry') == 'nav_msgs/msg/Odometry'
    with pytest.raises(AttitudeTypeError, match='not one of sensor_msgs/msg/Imu, '
                       'geometry_msgs/msg/QuaternionStamped, geometry_msgs/msg/PoseStamped, '
                       'nav_msgs/msg/Odometry'):
        attitude_type('std_msgs/msg/String')


def test_each_attitude_type_gives_its_quaternion_and_an_imu_without_orientation_none():
    imu = Msg(orientation=Q, orientation_covariance=[0.0] * 9)
    assert attitude_of(imu, 'sensor_msgs/msg/Imu') == (0.1, 0.2, 0.3, 0.927)
    imu.orientation_covariance = [-1.0] + [0.0] * 8     # REP-145: no orientation
    assert attitude_of(imu, 'sensor_msgs/msg/Imu') is None
    assert attitude_of(Msg(quaternion=Q), 'geometry_msgs/msg/QuaternionStamped')[3] == 0.927
    assert attitude_of(Msg(pose=Msg(orientation=Q)), 'geometry_msgs/msg/PoseStamped')[0] == 0.1
    odometry = Msg(pose=Msg(pose=Msg(orientation=Q)))
    assert attitude_of(odometry, 'nav_msgs/msg/Odometry')[2] == 0.3


def test_a_fix_needs_a_position_and_not_no_fix_but_an_unknown_status_is_taken():
    def fix(status, lat=55.6, lon=11.7, alt=80.0):
        return Msg(status=Msg(status=status), latitude=lat, longitude=lon, altitude=alt)

    assert position_of(fix(0)) == (55.6, 11.7, 80.0)
    assert position_of(fix(-2)) == (55.6, 11.7, 80.0)       # STATUS_UNKNOWN, Jazzy's default
    assert position_of(fix(-1)) is None                     # STATUS_NO_FIX
    assert position_of(fix(0, lat=math.nan)) is None
    stamped = Msg(header=Msg(stamp=Msg(sec=12, nanosec=500_000_000)))
    assert stamp_of(stamped) == 12.5 and stamp_of(Msg(data=1.0), 3.0) == 3.0


def test_a_bare_topic_is_a_battery_current_and_topic_field_any_numeric_field():
    battery = parse_channel('/battery_state')
    assert (battery.topic, battery.field, battery.unit) == ('/battery_state', 'current', 'A')
    assert battery.source == '/battery_state:current' and battery.type_name == BATTERY_STATE
    assert battery.name == 'battery_state_current'
    assert battery.value_of(Msg(current=-12.5)) == -12.5
    throttle = parse_channel('/esc/status:motors[2].throttle')
    assert throttle.type_name == '' and throttle.unit == '1'
    assert throttle.name == 'esc_status_motors_2_throttle'
    esc = Msg(motors=[Msg(throttle=0.1), Msg(throttle=0.2), Msg(throttle=0.7)])
    assert throttle.value_of(esc) == 0.7
    assert math.isnan(throttle.value_of(Msg(motors=[])))
    for bad in ('', ':current', '/battery_state:', 'not a topic'):
        with pytest.raises(SourceError, match='a current channel is TOPIC'):
            parse_channel(bad)
