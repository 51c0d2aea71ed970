"""The calibration node's ``~/status`` message, made of the engine's :class:`Status`.

The engine (:meth:`~magcal_node.calibrator.engine.CalibrationEngine.status`) says what the
node is doing and what it has taken in plain numbers; this is the message's edge.
"""

from __future__ import annotations

import dataclasses

from magcal_msgs.msg import CalibrationStatus

from ...calibrator.settings import Status


def status_msg(status: Status, stamp) -> CalibrationStatus:
    """Return the magcal_msgs/CalibrationStatus of ``status``, stamped ``stamp``."""
    msg = CalibrationStatus()
    msg.header.stamp = stamp
    msg.header.frame_id = status.frame_id
    for field in dataclasses.fields(Status):
        if field.name != 'frame_id':
            setattr(msg, field.name, getattr(status, field.name))
    return msg
