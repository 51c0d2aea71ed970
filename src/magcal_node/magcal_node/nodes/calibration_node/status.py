"""The calibration node's state, ``~/status`` and ``/diagnostics``.

A mixin of :class:`magcal_node.nodes.calibration_node.node.CalibrationNode`: the state and its
message, the counts of the step accumulator (or of the free-mode sample set, through
``_mode_status``) published every 0.5 s on ``~/status``, and the node's line on
``/diagnostics``.
"""

from __future__ import annotations

import time

import numpy as np

from magcal_msgs.msg import CalibrationStatus

from ...calibration.robust import coverage
from ...ros.diagnostics import calibration_node_status


class CalibrationStatusMixin:
    """Publish what the calibration node is doing and what it has taken."""

    def _set_state(self, state: str, message: str) -> None:
        """Record the node's state (call with the lock held)."""
        self._state = state
        self._state_message = message

    def _publish_status(self) -> None:
        with self._lock:
            if self._journal is not None:
                # Whatever this status counts is in the journal file first (acknowledged).
                self._journal.flush()
            acc = self._accumulator
            msg = CalibrationStatus()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = acc.frame_id
            msg.steps_seen = acc.steps_seen
            msg.steps_expected = acc.step_count
            msg.samples = acc.counts.used
            msg.samples_rejected = acc.counts.rejected
            msg.temperature_readings = acc.counts.temperature
            msg.scalar_readings = acc.counts.scalar
            msg.coverage = coverage(np.array([s.reference for s in acc.samples]).reshape(-1, 3))
            msg.running_residual = (float(self._result.residual_rms)
                                    if self._result is not None else 0.0)
            msg.state = self._state
            counts = acc.counts
            msg.message = (f'{self._state_message} (readings {counts.readings}: used '
                           f'{counts.used}, settling {counts.settling}, outliers '
                           f'{counts.outliers}, late {counts.stale}, before the sequence '
                           f'{counts.before_sequence}, other frame {counts.other_frame}, '
                           f'non-finite {counts.nonfinite}, duplicate {counts.duplicate}, '
                           f'time jump {counts.time_jump})')
            if self._attitude is not None:
                msg.message = self._attitude.status(msg, self._state_message, self._result)
            else:
                msg.message = self._mode_status(msg, msg.message)
        self._status_pub.publish(msg)

    def _publish_diagnostics(self) -> None:
        with self._lock:
            acc = self._accumulator
            level, message, values = calibration_node_status(
                self._state, self._state_message, acc.steps_seen, acc.step_count,
                coverage(np.array([s.reference for s in acc.samples]).reshape(-1, 3)),
                self._result, self._committed,
                None if self._committed_wall is None
                else time.monotonic() - self._committed_wall,
                self._correction is not None)
        self._diagnostics.publish(level, message, values, hardware_id=acc.frame_id)
