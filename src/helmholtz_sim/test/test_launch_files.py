"""helmholtz_sim's launch file, the coil session's graph, names only what exists.

``calibration.launch.py`` starts the simulated coil beside magcal_node's driver and
calibration node, so it is this package's (magcal_node depends on nothing of the lab). The
checks are magcal_node's (``src/magcal_node/test/launch_checks.py``, read as text and ASTs).
"""

from __future__ import annotations

import pathlib
import sys

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(PACKAGE.parent / 'magcal_node' / 'test'))
from launch_checks import (check_launch_file, MAGCAL_NODE_CLASSES,  # noqa: E402
                           read_launch_file, write_calibration_file)

pytestmark = pytest.mark.ros

LAUNCH_FILES = sorted((PACKAGE / 'launch').glob('*.launch.py'))

#: The node class each executable of the launch file runs (checked against its entry point).
NODE_CLASSES = {
    ('helmholtz_sim', 'helmholtz_coil'): 'helmholtz_sim.helmholtz_coil:HelmholtzCoil',
    **MAGCAL_NODE_CLASSES,
}


@pytest.fixture(scope='module')
def calibration_file(tmp_path_factory) -> str:
    return write_calibration_file(tmp_path_factory.mktemp('cal') / 'cal.yaml')


def test_there_is_the_calibration_launch_file_and_setup_installs_it():
    assert [p.name for p in LAUNCH_FILES] == ['calibration.launch.py']
    setup = (PACKAGE / 'setup.py').read_text()
    assert "glob('launch/*.launch.py')" in setup
    manifest = (PACKAGE / 'package.xml').read_text()
    assert '<exec_depend>launch</exec_depend>' in manifest
    assert '<exec_depend>launch_ros</exec_depend>' in manifest


def test_the_calibration_launch_takes_namespace_backend_and_sensor_config():
    nodes, declared, _ = read_launch_file(PACKAGE / 'launch' / 'calibration.launch.py')
    assert {'namespace', 'backend', 'sensor_config'} <= declared
    assert [n.executable for n in nodes] == ['helmholtz_coil', 'magnetometer_driver',
                                             'calibration_node']


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_every_name_a_launch_file_uses_exists(path, calibration_file):
    check_launch_file(path, NODE_CLASSES, calibration_file)
