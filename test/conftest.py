"""Workspace-level test fixtures: a private ROS domain per test run, paths of the workspace."""

from __future__ import annotations

import os
import pathlib

import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED = REPO_ROOT.parent / 'shared'


def private_domain_id() -> int:
    """Return a ROS domain id (10..99) private to this test process, derived from its pid."""
    return 10 + os.getpid() % 90


@pytest.fixture(scope='session', autouse=True)
def ros_private_domain() -> int:
    """Put every ROS participant of this test run on its own domain, on localhost only."""
    domain = private_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return domain


@pytest.fixture
def repo_root() -> pathlib.Path:
    """Return the workspace root (the folder holding src/, test/ and bags/)."""
    return REPO_ROOT
