"""A custom magcal message crosses from one process to another over DDS on a private domain."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pytest

#: Every test here runs nodes or an rclpy context on the graph.
pytestmark = pytest.mark.ros

PUBLISHER = textwrap.dedent("""
    import time
    import rclpy
    from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy
    from geometry_msgs.msg import Vector3
    from magcal_msgs.msg import FieldCommand

    rclpy.init()
    node = rclpy.create_node('roundtrip_publisher')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = node.create_publisher(FieldCommand, 'roundtrip', qos)
    msg = FieldCommand(step_index=41, step_count=200, settled=True, sequence_id=9,
                       field=Vector3(x=12.5e-6, y=-33e-6, z=35.25e-6))
    msg.header.frame_id = 'coil'
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and pub.get_subscription_count() == 0:
        rclpy.spin_once(node, timeout_sec=0.05)
    pub.publish(msg)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
""")


def test_field_command_round_trip_between_processes():
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from magcal_msgs.msg import FieldCommand

    publisher = subprocess.Popen([sys.executable, '-c', PUBLISHER], env=dict(os.environ))
    received = []
    rclpy.init()
    try:
        node = rclpy.create_node('roundtrip_subscriber')
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(FieldCommand, 'roundtrip', received.append, qos)
        deadline = time.monotonic() + 30.0
        while not received and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
        publisher.wait(timeout=30)
    assert publisher.returncode == 0
    assert len(received) == 1
    msg = received[0]
    assert (msg.step_index, msg.step_count, msg.settled, msg.sequence_id) == (41, 200, True, 9)
    assert (msg.field.x, msg.field.y, msg.field.z) == (12.5e-6, -33e-6, 35.25e-6)
    assert msg.header.frame_id == 'coil'
