"""Fixtures of the magcal_node tests: the driver in a process of its own, an Ørsted calibration."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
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
        args = [sys.executable, '-m', 'magcal_node.nodes.magnetometer_driver', '--ros-args',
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


@pytest.fixture
def orsted_calibration():
    """Return an Ørsted calibration with every eq. 7 term and a correlated covariance."""
    from magcal_node.calibration import CalibrationData, fit
    from magcal_node.calibration.models.orsted import ORSTED_NAMES, orsted_matrix

    values = np.array([
        120e-9, -80e-9, 40e-9,            # b0 [T]
        1.0012, 0.9991, 1.0004,           # S0
        1.1e-3, -0.7e-3, 0.4e-3,          # u [rad]
        0.4e-9, -0.3e-9, 0.5e-9,          # bA [T/degC]
        2e-12, -1e-12, 3e-12,             # bt [T/s]
        8e-6, -5e-6, 12e-6,               # SA [1/degC]
        30e-6, 22e-6, -18e-6,             # SS [1/degC]
        1e-9, -2e-9, 5e-10])              # St [1/s]
    std = np.repeat([0.1e-9, 1e-6, 2e-6, 0.01e-9, 1e-13, 2e-7, 2e-7, 1e-11], 3)
    rng = np.random.default_rng(11)
    a = rng.normal(size=(24, 24))
    corr = np.corrcoef(a @ a.T + 24 * np.eye(24))
    cov = corr * np.outer(std, std)
    reference = rng.normal(size=(60, 3))
    reference *= 50e-6 / np.linalg.norm(reference, axis=1)[:, None]
    base = fit(CalibrationData(raw=reference + rng.normal(scale=1e-9, size=(60, 3)),
                               reference_vector=reference, frame_id='mag0'),
               model='linear12', method='vector')
    matrix, offset = orsted_matrix(values)
    return dataclasses.replace(
        base, model='orsted', method='orsted', parameter_names=list(ORSTED_NAMES),
        parameters=values, covariance=cov, std=std, crlb_std=std, matrix=matrix,
        offset=offset, reference_temperature_sensor=20.0,
        reference_temperature_electronics=25.0, reference_time=1000.0,
        parameter_units=[''] * 24, unobservable=[], reference_frame_id='')


#: The interference channel of :func:`interference_calibration`, as a fit in operation names it.
INTERFERENCE_SOURCE = '/battery_state:current'


@pytest.fixture
def interference_calibration():
    """Return a fit in operation by hand: linear12 mounted 30 deg, a battery-current term.

    Parameters: the linear12 ones, then ``c_battery_state_current_x/y/z`` [T/A] and
    ``tau_battery_state_current`` [s], with a correlated covariance over all 16.
    """
    from scipy.spatial.transform import Rotation

    from magcal_node.calibration import CalibrationData, fit
    from magcal_node.calibration.models.interference import channel_name, InterferenceTerm

    rng = np.random.default_rng(23)
    mount = Rotation.from_euler('zyx', [30.0, 5.0, -3.0], degrees=True).as_matrix()
    matrix = mount @ np.array([[1.02, 0.01, -0.004], [0.01, 0.985, 0.006],
                               [-0.004, 0.006, 1.01]])
    offset = np.array([2.1e-6, -1.3e-6, 0.6e-6])
    reference = rng.normal(size=(200, 3))
    reference *= 50e-6 / np.linalg.norm(reference, axis=1)[:, None]
    noise = rng.normal(scale=2e-9, size=(200, 3))
    raw = np.linalg.solve(matrix, reference.T).T + offset + noise
    base = fit(CalibrationData(raw=raw, reference_vector=reference, frame_id='mag0',
                               reference_frame_id='base_link'),
               model='linear12', method='vector')
    name = channel_name(INTERFERENCE_SOURCE)
    coefficient = np.array([310e-9, -140e-9, 520e-9])       # [T/A]
    delay = 0.05                                            # [s]
    std = np.concatenate([base.std * 20.0, [3e-9, 3e-9, 4e-9, 0.01]])
    a = rng.normal(size=(16, 16))
    cov = np.corrcoef(a @ a.T + 16 * np.eye(16)) * np.outer(std, std)
    names = list(base.parameter_names) + [f'c_{name}_{a}' for a in 'xyz'] + [f'tau_{name}']
    term = InterferenceTerm(name=name, source=INTERFERENCE_SOURCE, unit='A',
                            coefficient=coefficient, coefficient_std=std[12:15],
                            delay_s=delay, delay_std_s=0.01, reference_value=12.0,
                            value_std=7.5)
    return dataclasses.replace(
        base, method='attitude', parameter_names=names,
        parameters=np.concatenate([base.parameters, coefficient, [delay]]),
        parameter_units=list(base.parameter_units) + ['T/A'] * 3 + ['s'], covariance=cov,
        std=std, crlb_std=std, interference=[term])
