"""The calibration library is a leaf: importing it loads no ROS, no rosbags, no node code."""

from __future__ import annotations

import json
import subprocess
import sys

#: Run in a fresh interpreter: the test process itself has loaded rclpy and rosbags already.
_PROBE = """
import json, sys
import magcal_node.calibration
import magcal_node.calibration.fitting, magcal_node.calibration.files.persistence
print(json.dumps(sorted(sys.modules)))
"""


def _modules_after_import() -> set[str]:
    out = subprocess.run([sys.executable, '-c', _PROBE], check=True, capture_output=True,
                         text=True, timeout=120)
    return set(json.loads(out.stdout))


def test_importing_calibration_loads_neither_rclpy_nor_rosbags():
    loaded = _modules_after_import()
    assert 'magcal_node.calibration' in loaded
    ros = sorted(name for name in loaded
                 if name.split('.')[0] in ('rclpy', 'rosbags', 'magcal_msgs', 'rosidl_runtime_py'))
    assert ros == []
    outside = sorted(name for name in loaded if name.startswith('magcal_node.')
                     and not name.startswith('magcal_node.calibration'))
    assert outside == []
