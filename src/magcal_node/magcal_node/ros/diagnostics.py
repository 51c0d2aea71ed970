"""``/diagnostics`` for the suite's nodes, in the form the ROS tools read per node.

One ``diagnostic_msgs/DiagnosticArray`` per period on the absolute topic ``/diagnostics``
(reliable, depth 10, as ``diagnostic_updater`` publishes), holding one status named with the
node's fully qualified name (``/ns/magnetometer_driver``), so rqt_robot_monitor and
diagnostic_aggregator tell the nodes of several namespaces apart.
"""

from __future__ import annotations

import datetime
from typing import Mapping, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR


class DiagnosticsPublisher:
    """Publish one node's status on ``/diagnostics``."""

    def __init__(self, node: Node) -> None:
        """Create the publisher of ``node``."""
        self._node = node
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)

    def publish(self, level: bytes, message: str, values: Mapping[str, object],
                hardware_id: str = '') -> DiagnosticStatus:
        """Publish a status of ``level`` with ``message`` and key/values; return it."""
        status = DiagnosticStatus(level=level, name=self._node.get_fully_qualified_name(),
                                  message=message, hardware_id=hardware_id)
        status.values = [KeyValue(key=str(k), value=_text(v)) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(array)
        return status


def _text(value: object) -> str:
    """Return a diagnostic value as text (floats with 6 significant digits, bools lower)."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


def age_s(created: Optional[str], now: Optional[datetime.datetime] = None) -> Optional[float]:
    """Return the age [s] of an ISO 8601 creation time (a calibration's ``created``), or None.

    A time without a zone is read as UTC; an unreadable one gives None.
    """
    if not created:
        return None
    try:
        when = datetime.datetime.fromisoformat(created)
    except ValueError:
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=datetime.timezone.utc)
    now = now or datetime.datetime.now(datetime.timezone.utc)
    return (now - when).total_seconds()


def describe_age(seconds: Optional[float]) -> str:
    """Return an age in words: '45 s', '3.2 h', '12.0 days' ('unknown' for None)."""
    if seconds is None:
        return 'unknown'
    if seconds < 120.0:
        return f'{seconds:.0f} s'
    if seconds < 2 * 86400.0:
        return f'{seconds / 3600.0:.1f} h'
    return f'{seconds / 86400.0:.1f} days'


#: A residual rms above this multiple of the noise floor is a WARN.
RESIDUAL_WARN_RATIO = 2.0


def calibration_node_status(state: str, state_message: str, steps: int, steps_expected: int,
                            coverage: float, latest, in_use, in_use_age_s: Optional[float],
                            correcting: bool) -> tuple[bytes, str, dict[str, object]]:
    """Return (level, message, values) of the calibration node's ``/diagnostics`` status.

    ``latest`` is the latest fit (a CalibrationResult, or None), ``in_use`` the calibration
    in use, ``in_use_age_s`` how long [s] it has been in use, ``correcting`` whether
    ``magnetic_field/calibrated`` is published with it.
    """
    values: dict[str, object] = {
        'state': state, 'steps_seen': steps, 'steps_expected': steps_expected,
        'coverage': coverage, 'calibration_in_use': 'none' if in_use is None
        else f'{in_use.model}/{in_use.method}',
        'calibration_in_use_age_s': '' if in_use_age_s is None else in_use_age_s}
    level = ERROR if state == 'error' else OK
    words = [f'{state}: {state_message}']
    if latest is not None:
        ratio = latest.residual_rms / latest.noise_floor if latest.noise_floor > 0 else None
        values.update(residual_rms_T=latest.residual_rms, noise_floor_T=latest.noise_floor,
                      residual_to_noise_floor='' if ratio is None else ratio)
        if ratio is not None and ratio > RESIDUAL_WARN_RATIO:
            level = max(level, WARN)
            words.append(f'residual {latest.residual_rms * 1e9:.3g} nT is {ratio:.2g} x the '
                         f'noise floor {latest.noise_floor * 1e9:.3g} nT')
    if in_use is None:
        words.append('no calibration in use')
    elif not correcting:
        level = max(level, WARN)
        words.append('the calibration in use cannot correct magnetic_field')
    else:
        words.append(f'calibration in use for {describe_age(in_use_age_s)}')
    return level, '; '.join(words), values
