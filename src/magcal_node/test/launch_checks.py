"""What a launch file names must exist: the checks of magcal_node's and helmholtz_sim's.

``launch`` is not installable in this workspace, so the files are read as Python ASTs, not
run. Every ``Node(package=..., executable=...)`` must be an installed entry point of that
package; every ``PathJoinSubstitution([FindPackageShare(P), 'config', F])`` an installed
config file of P whose parameters the node declares; every key of a parameter dict a
parameter the node declares (asked of the node itself, built in this process); every
``LaunchConfiguration`` a declared launch argument. helmholtz_sim's tests load this module
from here (``sys.path``), as they depend on magcal_node; magcal_node's own test names only
magcal_node's nodes.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import importlib.metadata
import pathlib

import numpy as np
import yaml

#: The workspace's src/ (a package's config files are under ``SRC / package / 'config'``).
SRC = pathlib.Path(__file__).resolve().parents[2]

#: magcal_node's nodes: the node class each executable runs (``module:Class``).
MAGCAL_NODE_CLASSES = {
    ('magcal_node', 'magnetometer_driver'):
        'magcal_node.nodes.magnetometer_driver:MagnetometerDriver',
    ('magcal_node', 'calibration_node'): 'magcal_node.nodes.calibration_node.node:CalibrationNode',
    ('magcal_node', 'magnetometer_corrector'):
        'magcal_node.nodes.magnetometer_corrector:MagnetometerCorrector',
}


@dataclasses.dataclass
class LaunchedNode:
    package: str
    executable: str
    params_files: list[tuple[str, str]]
    param_names: list[str]


def _const(node: ast.AST) -> str:
    assert isinstance(node, ast.Constant) and isinstance(node.value, str), ast.dump(node)
    return node.value


def _call_name(node: ast.AST) -> str:
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
        return node.func.id
    return ''


def _config_path(call: ast.Call) -> tuple[str, str]:
    """Return (package, file) of ``PathJoinSubstitution([FindPackageShare(P), 'config', F])``."""
    (parts,) = call.args
    share, folder, name = parts.elts
    assert _call_name(share) == 'FindPackageShare' and _const(folder) == 'config'
    return _const(share.args[0]), _const(name)


def read_launch_file(path: pathlib.Path):
    """Return (nodes, declared arguments, used arguments) of a launch file."""
    tree = ast.parse(path.read_text(), str(path))
    variables = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and _call_name(node.value) == 'PathJoinSubstitution':
            (target,) = node.targets
            variables[target.id] = _config_path(node.value)
    declared, used, nodes = set(), set(), []
    for node in ast.walk(tree):
        name = _call_name(node)
        if name == 'DeclareLaunchArgument':
            declared.add(_const(node.args[0]))
        elif name == 'LaunchConfiguration':
            used.add(_const(node.args[0]))
        elif name == 'Node':
            kw = {k.arg: k.value for k in node.keywords}
            files, names = [], []
            for item in kw.get('parameters', ast.List(elts=[])).elts:
                if isinstance(item, ast.Name):
                    files.append(variables[item.id])
                elif _call_name(item) == 'PathJoinSubstitution':
                    files.append(_config_path(item))
                else:
                    assert isinstance(item, ast.Dict), ast.dump(item)
                    names += [_const(k) for k in item.keys]
            nodes.append(LaunchedNode(_const(kw['package']), _const(kw['executable']),
                                      files, names))
    return nodes, declared, used


def declared_parameters(node_class: str, calibration_file: str) -> set[str]:
    """Build the node of ``node_class`` (``module:Class``) here; return the names it declares."""
    import rclpy

    module_name, _, class_name = node_class.partition(':')
    cls = getattr(importlib.import_module(module_name), class_name)
    args = ['--ros-args', '-p', f'magnetometer_corrector:calibration_file:={calibration_file}']
    rclpy.init(args=args)
    try:
        node = cls()
        try:
            return set(node.list_parameters([], 0).names)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()


def write_calibration_file(path: pathlib.Path) -> str:
    """Write a linear12 calibration to ``path`` (the corrector loads one); return the path."""
    from magcal_node.calibration import CalibrationData, fit, save_calibration

    rng = np.random.default_rng(1)
    reference = rng.normal(size=(60, 3))
    reference *= 50e-6 / np.linalg.norm(reference, axis=1)[:, None]
    raw = reference + rng.normal(scale=1e-9, size=reference.shape)
    save_calibration(path, fit(CalibrationData(raw=raw, reference_vector=reference),
                               model='linear12', method='vector'))
    return str(path)


def check_launch_file(path: pathlib.Path, node_classes: dict, calibration_file: str) -> None:
    """Assert that every name ``path`` uses exists (``node_classes``: as MAGCAL_NODE_CLASSES)."""
    from ament_index_python.packages import get_package_share_directory

    nodes, declared, used = read_launch_file(path)
    assert used <= declared, f'undeclared launch arguments: {used - declared}'
    points = importlib.metadata.entry_points(group='console_scripts')
    for launched in nodes:
        key = (launched.package, launched.executable)
        (point,) = [p for p in points if p.name == launched.executable
                    and p.dist.name.replace('-', '_') == launched.package]
        assert point.value.partition(':')[0] == node_classes[key].partition(':')[0]
        names = declared_parameters(node_classes[key], calibration_file)
        assert set(launched.param_names) <= names, set(launched.param_names) - names
        for package, file_name in launched.params_files:
            assert (SRC / package / 'config' / file_name).is_file()
            installed = pathlib.Path(get_package_share_directory(package)) / 'config' / file_name
            doc = yaml.safe_load(installed.read_text())
            ((node_key, body),) = doc.items()
            assert node_key.split('/')[-1] == launched.executable, node_key
            unknown = set(body['ros__parameters']) - names
            assert not unknown, f'{file_name}: parameters the node does not declare: {unknown}'
