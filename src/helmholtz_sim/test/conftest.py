"""ROS test harness: nodes under test in their own processes, on a private domain per test."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable

import pytest

#: The Fast DDS profile the started nodes read: a service waits for its client's reply reader.
SERVICE_REPLIES_PROFILE = os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                       'service_replies.xml')


def _ros_value(value: Any) -> str:
    """Format a parameter value for ``--ros-args -p name:=value`` (floats keep a point)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_ros_value(v) for v in value) + ']'
    return str(value)


class RosHarness:
    """Processes running nodes, plus an rclpy node of the test's own in a private context."""

    def __init__(self, domain_id: int) -> None:
        """Create the test's context and node on ``domain_id`` (localhost discovery)."""
        import rclpy
        from rclpy.context import Context

        self.domain_id = domain_id
        # A reply is not given up while the server learns of a new client (the profile's
        # comment says why): each request of a test is answered or the node hung.
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
                        ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1',
                        FASTRTPS_DEFAULT_PROFILES_FILE=SERVICE_REPLIES_PROFILE)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(f'test_harness_{os.getpid()}', context=self.context)
        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.processes: list[subprocess.Popen] = []
        self._logs: dict[int, Any] = {}
        self._clients: dict[str, Any] = {}

    def launch(self, module: str, params: dict[str, Any],
               ros_args: tuple[str, ...] = ()) -> subprocess.Popen:
        """Run ``python -m module --ros-args [ros_args] -p ...`` in the test's domain."""
        args = [sys.executable, '-m', module, '--ros-args', *ros_args]
        for name, value in params.items():
            args += ['-p', f'{name}:={_ros_value(value)}']
        log = tempfile.TemporaryFile(mode='w+')
        process = subprocess.Popen(args, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                   text=True)
        self.processes.append(process)
        self._logs[process.pid] = log
        return process

    def spin_until(self, condition: Callable[[], bool], timeout_s: float = 20.0) -> bool:
        """Spin the test node until ``condition()`` holds or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def call(self, srv_type: Any, name: str, request: Any = None,
             timeout_s: float = 20.0) -> Any:
        """Call a service (empty request by default); return the response."""
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv_type, name)
        client = self._clients[name]
        assert self.spin_until(client.service_is_ready, timeout_s), f'{name} not available'
        future = client.call_async(srv_type.Request() if request is None else request)
        assert self.spin_until(future.done, timeout_s), f'{name} did not answer'
        return future.result()

    def parameters(self, node_name: str, names: list[str]) -> dict[str, Any]:
        """Return the values of parameters of a running node."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        response = self.call(GetParameters, f'/{node_name}/get_parameters',
                             GetParameters.Request(names=names))
        return {n: parameter_value_to_python(v) for n, v in zip(names, response.values)}

    def output(self, process: subprocess.Popen) -> str:
        """Stop ``process`` if needed and return everything it printed."""
        self.stop(process)
        log = self._logs[process.pid]
        log.seek(0)
        return log.read()

    def stop(self, process: subprocess.Popen) -> int:
        """Stop a process with SIGINT (as Ctrl-C would), kill it if it hangs; return code."""
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        return process.returncode

    def close(self) -> None:
        """Stop every process and shut the test's context down."""
        import rclpy

        for process in self.processes:
            self.stop(process)
            self._logs[process.pid].close()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros(fresh_domain) -> RosHarness:
    """Yield a harness on a ROS domain of this test's own (locked, and checked free)."""
    harness = RosHarness(fresh_domain())
    try:
        yield harness
    finally:
        harness.close()
