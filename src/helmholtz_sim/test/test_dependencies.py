"""helmholtz_sim's package.xml declares every import of its code (the session's too)."""

from __future__ import annotations

import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / 'magcal_node' / 'test'))
from dependency_checks import needed_dependencies, undeclared  # noqa: E402


def test_package_xml_declares_what_helmholtz_sim_imports():
    needed = needed_dependencies('helmholtz_sim')
    # what the session (session/) and the launch file brought with them
    assert {'magcal_node', 'magcal_msgs', 'rclpy', 'std_srvs', 'python3-numpy',
            'python3-yaml', 'ament_index_python', 'launch', 'launch_ros'} <= set(needed)
    assert undeclared('helmholtz_sim') == {}
