"""Every executable resolves the way `ros2 run <pkg> <exe>` resolves it, and its entry point loads.

`ros2 run` looks up the package prefix in the ament index and runs `<prefix>/lib/<pkg>/<exe>`.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import pathlib
import subprocess

import pytest

EXECUTABLES = [
    ('magcal_node', 'calibration_node'),
    ('magcal_node', 'magnetometer_driver'),
    ('magcal_node', 'magnetometer_corrector'),
    ('magcal_node', 'magcal'),
    ('helmholtz_sim', 'drone'),
    ('helmholtz_sim', 'helmholtz_coil'),
    ('helmholtz_sim', 'orbit'),
    ('helmholtz_sim', 'rotating_platform'),
    ('helmholtz_sim', 'scalar_reference'),
    ('helmholtz_sim', 'tumbling_robot'),
]


@pytest.mark.parametrize(('package', 'executable'), EXECUTABLES)
def test_executable_resolves_like_ros2_run(package, executable):
    from ament_index_python.packages import get_package_prefix

    path = pathlib.Path(get_package_prefix(package)) / 'lib' / package / executable
    assert path.is_file(), path
    assert os.access(path, os.X_OK), path


@pytest.mark.parametrize(('package', 'executable'), EXECUTABLES)
def test_entry_point_names_a_callable(package, executable):
    points = importlib.metadata.entry_points(group='console_scripts')
    (point,) = [p for p in points if p.name == executable
                and p.dist.name.replace('-', '_') == package]
    module_name, _, attr = point.value.partition(':')
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        pytest.fail(f'{executable}: module {module_name} is not there ({err})')
    assert callable(getattr(module, attr))


def test_installed_magcal_lists_its_subcommands():
    from ament_index_python.packages import get_package_prefix

    exe = pathlib.Path(get_package_prefix('magcal_node')) / 'lib' / 'magcal_node' / 'magcal'
    out = subprocess.run([str(exe), '--help'], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for name in ('session', 'get', 'fit', 'apply', 'replay'):
        assert name in out.stdout
