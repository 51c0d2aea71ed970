"""Workspace-level test fixtures: the run's private ROS domain, paths of the workspace."""

from __future__ import annotations

import os
import pathlib
import sys

import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
# The test modules import the harness modules beside them (synthetic_session.py); with
# --import-mode=importlib pytest does not put this directory on sys.path itself.
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
SHARED = REPO_ROOT.parent / 'shared'


@pytest.fixture(scope='session', autouse=True)
def ros_private_domain(run_domain: int) -> int:
    """Put every ROS participant of this test run on its own domain, on localhost only.

    ``run_domain`` (the workspace's conftest.py) is locked for this process and was checked
    free, so each xdist worker has a domain of its own.
    """
    domain = run_domain
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return domain


@pytest.fixture(autouse=True)
def run_domain_kept(ros_private_domain: int):
    """After each test, check that the environment still names this process's domain.

    A test that leaves another domain there sends every later test of its worker onto a
    domain nobody locked (it happened: "ROS domain 1 is in use by /test_harness_8284").
    """
    yield
    assert os.environ.get('ROS_DOMAIN_ID') == str(ros_private_domain), (
        f'the test left ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID")} in the environment, '
        f'not the run domain {ros_private_domain}')


class NodeGroup:
    """Node processes one test starts (found as ``ros2 run`` finds them), stopped at teardown."""

    def __init__(self, log_dir: pathlib.Path) -> None:
        self.log_dir = log_dir
        self.processes: list = []

    def start(self, name: str, package: str, executable: str, namespace: str = '',
              params: dict | None = None, remaps: dict | None = None, tag: str = ''):
        """Start node ``name`` of ``executable``; its log is ``<namespace>_<name><tag>.log``."""
        from magcal_node.cli.ros_graph import NodeProcess, ros_args

        proc = NodeProcess(f'{namespace.strip("/")}_{name}{tag}', package, executable,
                           ros_args(name, namespace, params, remaps), self.log_dir,
                           env=dict(os.environ))
        self.processes.append(proc)
        return proc

    def stop(self) -> None:
        """Stop every process, the last started first."""
        for proc in reversed(self.processes):
            proc.stop()


@pytest.fixture
def node_group(tmp_path):
    """Yield a NodeGroup logging under ``tmp_path/logs``; stop its processes afterwards."""
    group = NodeGroup(tmp_path / 'logs')
    yield group
    group.stop()


@pytest.fixture
def repo_root() -> pathlib.Path:
    """Return the workspace root (the folder holding src/, test/ and bags/)."""
    return REPO_ROOT
