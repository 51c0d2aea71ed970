"""Every import of a Python package's code is declared in its package.xml (issue 27).

rosdep installs what package.xml names and nothing else, so a module imported by a package's
code (its modules and launch files) but not declared there works here, where the venv has
everything, and fails on a robot that installed the one package. The test reads each
package's imports from its source (ast, so an import inside a function counts too) and looks
each third-party top-level module up in :data:`ROSDEP_KEYS`; an import inside
``try: ... except ImportError`` is optional and not required.
"""

from __future__ import annotations

import ast
import pathlib
import sys
import xml.etree.ElementTree as ElementTree

import pytest

SRC = pathlib.Path(__file__).resolve().parents[1] / 'src'

#: The rosdep key of each third-party top-level module our code imports. A ROS package's
#: Python module is its own key (rclpy, sensor_msgs, launch_ros, ...).
ROSDEP_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'serial': 'python3-serial',
    'matplotlib': 'python3-matplotlib',
    'ppigrf': 'python3-ppigrf-pip',
    'pyulog': 'python3-pyulog-pip',
    'pymavlink': 'python3-pymavlink-pip',
    'dask': 'python3-dask-distributed-pip',
    'distributed': 'python3-dask-distributed-pip',
    'pyarrow': 'python3-pyarrow-pip',
    'rosbags': 'python3-rosbags-pip',
    'mcap': 'python3-mcap-pip',
    'sgp4': 'python3-sgp4-pip',
}

#: The ROS packages whose Python modules our code may import (key = module name).
ROS_PACKAGES = {
    'rclpy', 'std_msgs', 'std_srvs', 'sensor_msgs', 'geometry_msgs', 'nav_msgs',
    'rosgraph_msgs', 'diagnostic_msgs', 'builtin_interfaces', 'rcl_interfaces',
    'ament_index_python', 'magcal_msgs', 'magcal_node', 'helmholtz_sim', 'launch',
    'launch_ros', 'px4_msgs',
}

PYTHON_PACKAGES = ('magcal_node', 'helmholtz_sim')


def _optional(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> bool:
    """Whether ``node`` sits in the body of a ``try`` that catches ImportError."""
    while node in parents:
        node = parents[node]
        if isinstance(node, ast.Try):
            for handler in node.handlers:
                names = ([] if handler.type is None else
                         [handler.type] if not isinstance(handler.type, ast.Tuple)
                         else list(handler.type.elts))
                caught = {n.id for n in names if isinstance(n, ast.Name)}
                if caught & {'ImportError', 'ModuleNotFoundError'}:
                    return True
    return False


def required_imports(path: pathlib.Path) -> set[str]:
    """Return the top-level modules ``path`` imports absolutely, optional ones left out."""
    tree = ast.parse(path.read_text(), str(path))
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        if not _optional(node, parents):
            roots.update(name.split('.')[0] for name in names)
    return roots - set(sys.stdlib_module_names) - {'__future__'}


def declared(package: str) -> set[str]:
    """Return every key that ``package``'s package.xml depends on (any kind of depend)."""
    root = ElementTree.parse(SRC / package / 'package.xml').getroot()
    return {element.text.strip() for element in root
            if element.tag.endswith('depend') and element.text}


def code_files(package: str) -> list[pathlib.Path]:
    """Return the package's modules and launch files (its tests are not its code)."""
    base = SRC / package
    return sorted(list((base / package).rglob('*.py')) + list(base.glob('launch/*.py')))


@pytest.mark.parametrize('package', PYTHON_PACKAGES)
def test_every_import_of_a_package_is_declared_in_its_manifest(package):
    keys = declared(package)
    missing = []
    for path in code_files(package):
        for module in sorted(required_imports(path) - {package}):
            key = module if module in ROS_PACKAGES else ROSDEP_KEYS.get(module)
            assert key is not None, (
                f'{path.relative_to(SRC)} imports {module}: no rosdep key known for it '
                '(add it to ROSDEP_KEYS and to package.xml)')
            if key not in keys:
                missing.append(f'{path.relative_to(SRC)}: {module} ({key})')
    assert not missing, f'{package}/package.xml does not declare: {missing}'


def test_the_scan_sees_imports_inside_functions_and_leaves_out_optional_ones(tmp_path):
    source = tmp_path / 'module.py'
    source.write_text('import os\n'
                      'def f():\n    from pyulog import ULog\n'
                      'try:\n    import threadpoolctl\nexcept ImportError:\n    pass\n'
                      'from . import sibling\n')
    assert required_imports(source) == {'pyulog'}


def test_a_missing_declaration_is_found(monkeypatch):
    # the manifest without numpy: the package's numpy imports are then undeclared
    real = declared('magcal_node')
    monkeypatch.setattr(sys.modules[__name__], 'declared',
                        lambda package: real - {'python3-numpy'})
    with pytest.raises(AssertionError, match='python3-numpy'):
        test_every_import_of_a_package_is_declared_in_its_manifest('magcal_node')
