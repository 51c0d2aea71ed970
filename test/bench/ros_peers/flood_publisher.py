#!/usr/bin/env python3
"""Publish a coil sequence and magnetometer readings, flat out or paced, then report as JSON.

The coil commands (one settled announcement per step and the end-of-sequence marker, reliable
and transient local as the coil publishes them) go out first; then ``count`` readings on
``magnetic_field``, stamped on a 1 ms grid so that ``count / steps`` of them fall in each step,
plus one closing reading at the marker's stamp. Every reading is built and serialized before
the clock starts, and the loop publishes the bytes (``publish_raw``), so that the publisher
costs as little per message as rclpy allows and outpaces the receiver it measures.
The writer is reliable KEEP_LAST with a depth of every reading, so it never waits for a slow
reader (a reliable reader with a history as deep keeps all of them): flat out, the publisher
runs at its own rate and the receiver drains at its own. When DDS refuses a reading anyway,
the publisher waits 1 ms and publishes the same bytes again, and counts the retries.
``--rate 0`` publishes as fast as it can, a positive rate paces the readings by the
monotonic clock. Readings are ``inv(M) B + b + noise`` of the commanded field B, so a fit of
them succeeds; ``--turning`` makes them a sensor turned slowly through every direction in a
constant 50 uT field instead (free mode: no coil commands needed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def main() -> int:
    """Publish, wait for the readers to acknowledge everything, print a JSON summary."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--count', type=int, required=True)
    parser.add_argument('--steps', type=int, default=100)
    parser.add_argument('--rate', type=float, default=0.0)
    parser.add_argument('--subscribers', type=int, default=1)
    parser.add_argument('--commands', action='store_true')
    parser.add_argument('--turning', action='store_true')
    args = parser.parse_args()

    import rclpy
    from geometry_msgs.msg import Vector3
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import MagneticField

    from magcal_msgs.msg import FieldCommand

    rclpy.init()
    node = rclpy.create_node('bench_flood_publisher')
    readings_qos = QoSProfile(depth=args.count + 1, history=HistoryPolicy.KEEP_LAST,
                              reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(MagneticField, 'magnetic_field', readings_qos)
    cmd_pub = node.create_publisher(
        FieldCommand, 'field_command',
        QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() < args.subscribers or (
            args.commands and cmd_pub.get_subscription_count() < 1):
        if time.monotonic() > deadline:
            print(json.dumps({'error': 'no subscriber matched within 30 s'}))
            return 1
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)

    rng = np.random.default_rng(11)
    steps = args.steps
    per_step = args.count // steps
    count = per_step * steps
    k = np.arange(steps) + 0.5
    z = 1.0 - 2.0 * k / steps
    phi = np.pi * (1.0 + 5 ** 0.5) * k
    fields = 50e-6 * np.column_stack([np.sqrt(1 - z * z) * np.cos(phi),
                                      np.sqrt(1 - z * z) * np.sin(phi), z])
    inverse = np.linalg.inv(np.array([[1.02, 0.004, -0.003], [0.0, 0.985, 0.006],
                                      [0.0, 0.0, 1.011]]))
    step_of = np.repeat(np.arange(steps), per_step)
    if args.turning:
        # one slow turn a minute through every direction (at 1 kHz), no coil
        t = np.arange(count) * 1e-3
        phase, tilt = 2 * np.pi * t / 60.0, np.pi * (0.5 + 0.45 * np.sin(2 * np.pi * t / 17.0))
        turned = 50e-6 * np.column_stack([np.sin(tilt) * np.cos(phase),
                                          np.sin(tilt) * np.sin(phase), np.cos(tilt)])
        raw = turned @ inverse.T + np.array([2e-6, -1e-6, 0.5e-6])
    else:
        raw = fields[step_of] @ inverse.T + np.array([2e-6, -1e-6, 0.5e-6])
    raw += 1e-9 * rng.standard_normal(raw.shape)
    t0_ns = 1_000_000_000_000
    tick = 1_000_000                                  # 1 ms stamp grid
    step_ns = per_step * tick

    def stamp(msg, ns: int) -> None:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(ns), 1_000_000_000)

    if args.commands:
        for index in range(steps + 1):
            cmd = FieldCommand()
            stamp(cmd, t0_ns + index * step_ns)
            cmd.header.frame_id = 'coil'
            cmd.step_index, cmd.step_count, cmd.settled, cmd.sequence_id = (
                index, steps, True, 3)
            if index < steps:
                cmd.field = Vector3(x=float(fields[index, 0]), y=float(fields[index, 1]),
                                    z=float(fields[index, 2]))
            cmd_pub.publish(cmd)
        time.sleep(0.5)
    msg = MagneticField()
    msg.header.frame_id = 'magnetometer'
    values = raw.tolist()
    wire = []
    for i in range(count + 1):
        stamp(msg, t0_ns + i * tick)
        x, y, zz = values[min(i, count - 1)]
        msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = x, y, zz
        wire.append(serialize_message(msg))
    lateness = 0.0
    retries = 0
    start_wall, start = time.time(), time.monotonic()
    for i, data in enumerate(wire):
        if args.rate > 0.0:
            due = start + i / args.rate
            now = time.monotonic()
            if now < due:
                time.sleep(due - now)
            else:
                lateness = max(lateness, now - due)
        while True:
            try:
                pub.publish(data)
                break
            except RCLError:
                # Fast DDS refused the reading (its history full after its blocking time);
                # waiting and publishing the same reading again keeps the flow control.
                retries += 1
                time.sleep(0.001)
    published = time.monotonic() - start
    acked = pub.wait_for_all_acked(rclpy.duration.Duration(seconds=300))
    drained = time.monotonic() - start
    print(json.dumps({'count': count, 'published': count + 1, 'start_wall': start_wall,
                      'publish_s': published, 'acked_s': drained, 'all_acked': bool(acked),
                      'publish_rate': (count + 1) / published, 'max_lateness_s': lateness,
                      'publish_retries': retries}),
          flush=True)
    time.sleep(1.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
