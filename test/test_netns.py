"""Across machines: coil, driver, calibration node and client as four "hosts" (network namespaces).

The test builds its own network, private to its namespaces: a bridge in a fifth namespace (the
"switch") and one veth link per host, addresses in 10.213.0.0/24, no route anywhere else, so
no traffic leaves the namespaces. Every process runs under ``ip netns exec`` with the same
ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (LOCALHOST would not cross hosts), and
FastDDS restricted to UDPv4 (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``): the namespaces share one
/dev/shm, and FastDDS's shared-memory transport would otherwise carry the data around the
network. Discovery is FastDDS's default multicast over the bridge, plus ROS_STATIC_PEERS with
every host's address (what a lab network without multicast needs). The namespaces are removed
in a finally, even on failure.

Run as a script, this module is the client host: it starts the coil, waits for the automatic
fit and prints the answer of ``~/get_calibration`` as JSON.
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

#: Every test here runs nodes or an rclpy context on the graph.
pytestmark = pytest.mark.ros

HERE = pathlib.Path(__file__).resolve().parent
SUBNET = '10.213.0'
HOSTS = {'coil': 11, 'driver': 12, 'calib': 13, 'client': 14}
SENSOR = {
    'offset_T': [212.0e-9, -148.0e-9, 75.0e-9], 'sensitivity': [1.0021, 0.9978, 1.0009],
    'nonorthogonality_rad': [1.5e-3, -0.9e-3, 0.6e-3],
    'misalignment_rad': [0.8e-3, -1.2e-3, 2.0e-3], 'noise_T': 0.5e-9, 'nonlinearity_T': 0.0,
    'quantization_T': 0.0, 'offset_tempco_T_per_C': [0.0, 0.0, 0.0],
    'sensitivity_tempco_per_C': [0.0, 0.0, 0.0],
    'sensitivity_tempco_electronics_per_C': [0.0, 0.0, 0.0], 'temperature_noise_C': 0.0,
}
STEPS = 24


def ip(*args, check=True):
    return subprocess.run(['ip', *args], capture_output=True, text=True, check=check,
                          timeout=30)


class Lab:
    """The namespaces, links and processes of one test; :meth:`close` removes everything."""

    def __init__(self, tag: str) -> None:
        """Name the namespaces after ``tag`` (unique per test process)."""
        self.switch = f'mc{tag}sw'
        self.ns = {host: f'mc{tag}{host}' for host in HOSTS}
        self.created: list[str] = []
        self.processes: list[tuple[str, subprocess.Popen, object]] = []

    def build(self) -> None:
        ip('netns', 'add', self.switch)
        self.created.append(self.switch)
        ip('-n', self.switch, 'link', 'add', 'br0', 'type', 'bridge')
        ip('-n', self.switch, 'link', 'set', 'br0', 'up')
        ip('-n', self.switch, 'link', 'set', 'lo', 'up')
        for host, number in HOSTS.items():
            ns = self.ns[host]
            ip('netns', 'add', ns)
            self.created.append(ns)
            ip('-n', ns, 'link', 'add', 'eth0', 'type', 'veth', 'peer', 'name', f'p{number}',
               'netns', self.switch)
            ip('-n', self.switch, 'link', 'set', f'p{number}', 'master', 'br0')
            ip('-n', self.switch, 'link', 'set', f'p{number}', 'up')
            ip('-n', ns, 'addr', 'add', f'{SUBNET}.{number}/24', 'dev', 'eth0')
            ip('-n', ns, 'link', 'set', 'eth0', 'up')
            ip('-n', ns, 'link', 'set', 'lo', 'up')
            # Multicast (DDS discovery) goes out on the link; there is no other route.
            ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', 'eth0')

    def env(self) -> dict:
        env = dict(os.environ)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
        env['ROS_STATIC_PEERS'] = ';'.join(f'{SUBNET}.{n}' for n in HOSTS.values())
        env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
        return env

    def run(self, host: str, command: list[str], log: pathlib.Path) -> subprocess.Popen:
        handle = open(log, 'wb')
        proc = subprocess.Popen(['ip', 'netns', 'exec', self.ns[host], *command],
                                stdout=handle, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=self.env(),
                                start_new_session=True)
        self.processes.append((host, proc, handle))
        return proc

    def rx_bytes(self, host: str) -> int:
        out = subprocess.run(['ip', 'netns', 'exec', self.ns[host], 'cat',
                              '/sys/class/net/eth0/statistics/rx_bytes'],
                             capture_output=True, text=True, timeout=30)
        return int(out.stdout.strip() or 0)

    def close(self) -> None:
        for _, proc, handle in reversed(self.processes):
            for sig, wait in ((signal.SIGINT, 5.0), (signal.SIGKILL, 5.0)):
                if proc.poll() is not None:
                    break
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, sig)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=wait)
            handle.close()
        for ns in reversed(self.created):
            ip('netns', 'del', ns, check=False)


@pytest.fixture
def lab():
    # Network namespaces are made with iproute2's `ip`, as root. `make test` installs iproute2
    # where it is root and it is missing (tools/run_tests.sh), so as root a missing `ip` is a
    # failure. Only a developer's unprivileged run skips: no user but root may create hosts.
    if os.geteuid() == 0 or os.environ.get('CI'):
        missing = [what for what, absent in (('root', os.geteuid() != 0),
                                             ("iproute2's ip", shutil.which('ip') is None))
                   if absent]
        if missing:
            pytest.fail(f'the four-host test needs {" and ".join(missing)} (make test installs '
                        'iproute2 as root with apt-get; elsewhere install it)')
    else:
        pytest.skip('the four-host network-namespace test creates network namespaces, which '
                    'only root may do (run make test as root, or ./.ci/run)')
    lab = Lab(str(os.getpid() % 100_000))
    try:
        try:
            lab.build()
        except subprocess.CalledProcessError as err:
            # As root with iproute2 this must work (it does on this kind of machine and CI):
            # a failure here is a failure of the test, not a reason to skip it.
            pytest.fail(f'cannot create network namespaces: {err.stderr.strip()}')
        yield lab
    finally:
        lab.close()
        left = ip('netns', 'list').stdout
        assert not any(ns in left for ns in lab.created), left


def executable(package: str, name: str) -> str:
    from magcal_node.cli.ros_graph import executable_path

    return str(executable_path(package, name))


def test_a_session_across_four_hosts(lab, tmp_path):
    from magcal_node.cli.ros_graph import ros_args

    sensor = tmp_path / 'sensor.yaml'
    sensor.write_text(yaml.safe_dump(SENSOR))
    logs = tmp_path / 'logs'
    logs.mkdir()
    nodes = {
        'coil': ('helmholtz_sim', 'helmholtz_coil', {
            'steps': STEPS, 'ideal': True, 'autostart': False, 'speed': 20.0,
            'start_delay_s': 1.0, 'speed_until_start': 0.1}),
        'driver': ('magcal_node', 'magnetometer_driver', {
            'use_sim_time': True, 'reliable': True, 'sensor_config': str(sensor)}),
        'calib': ('magcal_node', 'calibration_node', {
            'reliable_input': True, 'method': 'vector', 'output_dir': str(tmp_path)}),
    }
    names = {'coil': 'helmholtz_coil', 'driver': 'magnetometer_driver',
             'calib': 'calibration_node'}
    procs = {}
    for host, (package, name, params) in nodes.items():
        procs[host] = lab.run(host, [executable(package, name),
                                     *ros_args(names[host], params=params)],
                              logs / f'{host}.log')
    before = {host: lab.rx_bytes(host) for host in HOSTS}
    client = lab.run('client', [sys.executable, str(HERE / 'test_netns.py')],
                     logs / 'client.log')
    try:
        client.wait(timeout=300)
    except subprocess.TimeoutExpired:
        pass
    tails = {p.name: p.read_text(errors='replace')[-2000:] for p in logs.iterdir()}
    assert client.returncode == 0, tails
    answer = json.loads((logs / 'client.log').read_text().strip().splitlines()[-1])
    assert answer['success'], answer
    assert answer['samples_used'] + answer['samples_rejected'] == STEPS, answer
    assert np.allclose(answer['offset'], SENSOR['offset_T'], atol=2e-10), answer
    for host in ('coil', 'driver', 'calib'):
        assert procs[host].poll() is None, tails
    # The data crossed the links: every host received over its veth (no shared memory).
    received = {host: lab.rx_bytes(host) - before[host] for host in HOSTS}
    assert received['calib'] > 200_000, received  # 24 steps x 50 readings of the driver
    assert all(v > 0 for v in received.values()), received


def _client() -> int:
    """Be the client host: start the coil, wait for the automatic fit, print the answer."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_srvs.srv import Trigger

    from magcal_msgs.msg import Calibration
    from magcal_msgs.srv import GetCalibration

    from magcal_node.cli.ros_graph import (GraphError, call_service, client_node,
                                           service_available, spin_for, wait_for_links,
                                           wait_for_readings)

    with client_node('netns_client') as node:
        got = []
        node.create_subscription(Calibration, '/calibration_node/calibration', got.append,
                                 QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        end = time.monotonic() + 120
        for service in ('/helmholtz_coil/start', '/calibration_node/get_calibration'):
            while not service_available(node, service):
                if time.monotonic() > end:
                    print(json.dumps({'success': False, 'message': f'no {service}'}))
                    return 1
                spin_for(node, 0.2)
        try:
            wait_for_links(node, [
                ('/sim/produced_field', '/helmholtz_coil', '/magnetometer_driver'),
                ('/magnetic_field', '/magnetometer_driver', '/calibration_node'),
                ('/field_command', '/helmholtz_coil', '/calibration_node')],
                max(end - time.monotonic(), 0.0), settle_s=2.0)
            wait_for_readings(node, ['/calibration_node'], max(end - time.monotonic(), 0.0))
        except GraphError as err:
            print(json.dumps({'success': False, 'message': str(err)}))
            return 1
        assert call_service(node, Trigger, '/helmholtz_coil/start', Trigger.Request(),
                            timeout=30).success
        end = time.monotonic() + 200
        while not got and time.monotonic() < end:
            spin_for(node, 0.2)
        answer = call_service(node, GetCalibration, '/calibration_node/get_calibration',
                              GetCalibration.Request(refit=False), timeout=60)
        cal = answer.calibration
        print(json.dumps({'success': answer.success, 'message': answer.message,
                          'samples_used': cal.samples_used,
                          'samples_rejected': cal.samples_rejected,
                          'offset': list(cal.offset)}), flush=True)
    return 0 if answer.success else 1


if __name__ == '__main__':
    sys.exit(_client())
