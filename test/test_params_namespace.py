"""Every node's params file applies to the node in a namespace (``/**/node_name:`` keys).

A params file keyed by the bare node name matches only the node in the root namespace; in the
multi-sensor set-up (one namespace per sensor) its values were silently not applied.
"""

from __future__ import annotations

import os

import pytest
import yaml

pytestmark = pytest.mark.ros

#: (package, executable = node name, a parameter, a value that is not its default).
NODES = [
    ('magcal_node', 'calibration_node', 'outlier_cut', 5.25),
    ('magcal_node', 'magnetometer_driver', 'rng_seed', 7),
    ('helmholtz_sim', 'helmholtz_coil', 'rng_seed', 7),
    ('helmholtz_sim', 'rotating_platform', 'rng_seed', 7),
    ('helmholtz_sim', 'scalar_reference', 'rng_seed', 7),
    ('helmholtz_sim', 'drone', 'rng_seed', 7),
    ('magcal_node', 'magnetometer_corrector', 'temperature_timeout_s', 7.5),
]


def _calibration_file(path):
    """Write a small vector calibration for the corrector, which needs one to start."""
    import numpy as np

    from magcal_node.calibration import CalibrationData, fit, save_calibration

    rng = np.random.default_rng(0)
    ref = rng.normal(size=(50, 3))
    ref *= 50e-6 / np.linalg.norm(ref, axis=1)[:, None]
    raw = ref + 1e-7 + rng.normal(scale=1e-9, size=ref.shape)
    save_calibration(path, fit(CalibrationData(raw, reference_vector=ref)))
    return str(path)


def _start(group, package, node, params_file, namespace):
    from magcal_node.cli.ros_graph import NodeProcess

    proc = NodeProcess(f'{namespace.strip("/")}_{node}', package, node,
                       ['--ros-args', '--params-file', str(params_file),
                        '-r', f'__ns:={namespace}'], group.log_dir, env=dict(os.environ))
    group.processes.append(proc)
    return proc


def _get(client, fqn: str, name: str, procs):
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    from magcal_node.cli.ros_graph import call_service

    for proc in procs:
        proc.check_running()
    response = call_service(client, GetParameters, f'{fqn}/get_parameters',
                            GetParameters.Request(names=[name]), timeout=60.0)
    return parameter_value_to_python(response.values[0])


def test_each_nodes_params_file_applies_in_a_namespace(tmp_path, node_group, repo_root):
    """Start each node in /ns1 with its params file plus one changed value; read it back."""
    from magcal_node.cli.ros_graph import client_node

    procs = []
    for package, node, name, value in NODES:
        doc = yaml.safe_load((repo_root / 'src' / package / 'config' / f'{node}.yaml')
                             .read_text())
        assert list(doc) == [f'/**/{node}'], node
        params = doc[f'/**/{node}']['ros__parameters']
        assert params[name] != value, (node, name)
        params[name] = value
        if node == 'magnetometer_corrector':
            params['calibration_file'] = _calibration_file(tmp_path / 'cal.yaml')
        path = tmp_path / f'{node}.yaml'
        path.write_text(yaml.safe_dump(doc))
        procs.append(_start(node_group, package, node, path, '/ns1'))
    # The control: the same change under a bare key does not reach a namespaced node.
    bare = tmp_path / 'bare_scalar_reference.yaml'
    bare.write_text(yaml.safe_dump({'scalar_reference': {'ros__parameters': {'rng_seed': 7}}}))
    procs.append(_start(node_group, 'helmholtz_sim', 'scalar_reference', bare, '/ns2'))
    with client_node('params_namespace_check') as client:
        for package, node, name, value in NODES:
            assert _get(client, f'/ns1/{node}', name, procs) == value, node
        assert _get(client, '/ns2/scalar_reference', 'rng_seed', procs) == 0
