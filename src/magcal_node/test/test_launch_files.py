"""magcal_node's launch files name only what exists: executables, params files, parameters.

The checks are :mod:`launch_checks` (beside this file). The coil session's launch file,
``calibration.launch.py``, is helmholtz_sim's (it starts the simulated coil); its test is
there.
"""

from __future__ import annotations

import os
import pathlib
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from launch_checks import (check_launch_file, MAGCAL_NODE_CLASSES,  # noqa: E402 - beside it
                           write_calibration_file)

pytestmark = pytest.mark.ros

PACKAGE = pathlib.Path(__file__).resolve().parents[1]
LAUNCH_FILES = sorted((PACKAGE / 'launch').glob('*.launch.py'))


@pytest.fixture(scope='module')
def calibration_file(tmp_path_factory) -> str:
    return write_calibration_file(tmp_path_factory.mktemp('cal') / 'cal.yaml')


def test_there_is_the_corrector_launch_file_and_setup_installs_it():
    assert [p.name for p in LAUNCH_FILES] == ['corrector.launch.py']
    setup = (PACKAGE / 'setup.py').read_text()
    assert "glob('launch/*.launch.py')" in setup


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_every_name_a_launch_file_uses_exists(path, calibration_file):
    check_launch_file(path, MAGCAL_NODE_CLASSES, calibration_file)
