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


#: The test files that run longest (sessions and the three-sensor load), longest first:
#: ``make test`` (tools/run_tests.sh) hands files to its workers in collection order, so these
#: start first and the short files fill in around them. Measured 17 Dec 2026, in wall seconds
#: on three workers: 143, 112, 97, 74, 62, 48, 46, 36, 32. A file missing here only runs later.
LONGEST_FIRST = (
    'test/test_live_session.py',
    'test/test_orsted_session.py',
    'test/test_reliability.py',
    'test/test_load.py',
    'test/test_calibrate_live.py',
    'test/test_bags.py',
    'test/test_tumble_session.py',
    'src/helmholtz_sim/test/test_helmholtz_coil_node.py',
    'test/test_corrector_restart.py',
)


def pytest_collection_modifyitems(config: pytest.Config, items: list) -> None:
    """Put the files of :data:`LONGEST_FIRST` first, in that order; keep the rest in order."""
    rank = {path: i for i, path in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split('::')[0], len(rank)))
