#!/usr/bin/env python3
"""The reference receiver: a bare rclpy subscriber of ``magnetic_field`` that only counts.

Same QoS as the calibration node's reliable input (reliable, KEEP_LAST depth 1e5), spun by
one single-threaded executor for the whole run, as ``rclpy.spin`` spins the node (not by
``rclpy.spin_once(node)``, which adds and removes the node on every call); ``--executor
events`` spins rclpy's experimental EventsExecutor instead. Prints JSON when ``--count``
messages have arrived (or at the time-out): how many, and the wall times of the first and the
last.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main() -> int:
    """Count messages until ``--count`` arrived; print the summary."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--count', type=int, required=True)
    parser.add_argument('--timeout', type=float, default=300.0)
    parser.add_argument('--executor', choices=('single', 'events'), default='single')
    args = parser.parse_args()

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import MagneticField

    rclpy.init()
    node = rclpy.create_node('bench_bare_subscriber')
    state = {'n': 0, 'first': 0.0, 'last': 0.0}

    def on_message(msg: MagneticField) -> None:
        now = time.time()
        if state['n'] == 0:
            state['first'] = now
        state['n'] += 1
        state['last'] = now

    node.create_subscription(MagneticField, 'magnetic_field', on_message,
                             QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE))
    if args.executor == 'events':
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + args.timeout
    while state['n'] < args.count and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    print(json.dumps({'received': state['n'], 'first_wall': state['first'],
                      'last_wall': state['last'], 'executor': args.executor}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
