"""Fixtures of the magcal_node tests: the magnetometer driver in a process of its own."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time

import pytest


class Harness:
    """The driver in its own process, and a test node of ours, on a private domain."""

    def __init__(self, domain: int, params: dict, ros_args: tuple[str, ...] = ()) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.domain = domain
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        args = [sys.executable, '-m', 'magcal_node.magnetometer_driver', '--ros-args',
                *ros_args]
        for name, value in params.items():
            args += ['-p', f'{name}:={value}']
        self.log = tempfile.TemporaryFile(mode='w+')
        self.process = subprocess.Popen(args, env=env, stdout=self.log,
                                        stderr=subprocess.STDOUT, text=True)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.node = rclpy.create_node('driver_test', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout_s: float = 20.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def output(self) -> str:
        self.stop()
        self.log.seek(0)
        return self.log.read()

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode

    def close(self) -> None:
        import rclpy

        self.stop()
        self.log.close()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def harness_factory(fresh_domain):
    made: list[Harness] = []

    def make(params: dict, ros_args: tuple[str, ...] = ()) -> Harness:
        # Each harness on a domain of its own (locked, and checked free).
        made.append(Harness(fresh_domain(), params, ros_args))
        return made[-1]

    yield make
    for harness in made:
        harness.close()
