"""Fixtures of every test of the workspace: the ROS domains the test harnesses run on.

A domain comes from test/ros_domains.py: locked on this machine and checked free with the
``magcal session``'s own check, so parallel workers (``pytest -n``), other suites and other
graphs on the machine never share one. Each pytest process (each xdist worker) holds one
domain for the whole run; harnesses that want a fresh domain per test take one more.
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys
from typing import Callable, Iterator

import pytest

_PATH = pathlib.Path(__file__).resolve().parent / 'test' / 'ros_domains.py'
_SPEC = importlib.util.spec_from_file_location('magcal_test_ros_domains', _PATH)
ros_domains = importlib.util.module_from_spec(_SPEC)
sys.modules[_SPEC.name] = ros_domains
_SPEC.loader.exec_module(ros_domains)


@pytest.fixture(scope='session')
def run_domain() -> Iterator[int]:
    """Yield the ROS domain this pytest process (xdist worker) holds for the whole run."""
    with ros_domains.reserved() as domain:
        yield domain


@pytest.fixture
def fresh_domain() -> Iterator[Callable[[], int]]:
    """Yield a function that reserves one more free ROS domain, held until the test ends."""
    held: list = []

    def take() -> int:
        held.append(ros_domains.reserve())
        return held[-1].domain

    yield take
    for reservation in held:
        reservation.release()
