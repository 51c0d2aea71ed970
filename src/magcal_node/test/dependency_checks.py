"""What a package's code imports, read from its source, against what its package.xml declares.

Every ``import`` and ``from ... import`` of every module counts, at module level or inside a
function (a lazy import is a dependency as much as any), and so do the launch files. The
standard library and the package itself are left out; a PyPI module is named by its rosdep key
(:data:`ROSDEP_KEYS`), a ROS package by itself. helmholtz_sim's tests load this module from
here (``sys.path``), as they depend on magcal_node.
"""

from __future__ import annotations

import ast
import pathlib
import sys
import xml.etree.ElementTree as ElementTree

#: The workspace's src/.
SRC = pathlib.Path(__file__).resolve().parents[2]

#: The rosdep key of each imported module that is not a ROS package of that name.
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


def imports_of(path: pathlib.Path) -> set[str]:
    """Return the absolute module names a Python file imports (relative imports left out)."""
    tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def code_files(package: str) -> list[pathlib.Path]:
    """Return the package's Python modules and launch files."""
    root = SRC / package
    return sorted((root / package).rglob('*.py')) + sorted((root / 'launch').glob('*.py'))


def importers_of(files: list[pathlib.Path], forbidden: str) -> list[str]:
    """Return ``file: module`` for every import of ``forbidden`` (or a module in it)."""
    return [f'{path}: {name}' for path in files for name in sorted(imports_of(path))
            if name == forbidden or name.startswith(forbidden + '.')]


def needed_dependencies(package: str) -> dict[str, set[str]]:
    """Return the dependencies (rosdep keys) the package's code needs, with who needs each."""
    needed: dict[str, set[str]] = {}
    for path in code_files(package):
        for name in imports_of(path):
            top = name.partition('.')[0]
            if top in sys.stdlib_module_names or top == package:
                continue
            needed.setdefault(ROSDEP_KEYS.get(top, top), set()).add(
                str(path.relative_to(SRC)))
    return needed


def declared_dependencies(package: str, tags=('depend', 'exec_depend')) -> set[str]:
    """Return the dependencies the package's package.xml declares under ``tags``."""
    root = ElementTree.parse(SRC / package / 'package.xml').getroot()
    return {element.text.strip() for tag in tags for element in root.iter(tag)}


def undeclared(package: str) -> dict[str, list[str]]:
    """Return the dependencies the code needs that package.xml leaves out, with who needs each."""
    declared = declared_dependencies(package)
    return {key: sorted(users) for key, users in needed_dependencies(package).items()
            if key not in declared}
