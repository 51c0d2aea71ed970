"""Messages (rclpy's, or the ones rosbags deserializes) to the accumulator's plain numbers.

Duck-typed on the message fields, so that the live node and the offline bag reader convert a
FieldCommand the same way without this module importing ROS.
"""

from __future__ import annotations

from ..calibration.units import canonical_unit
from .accumulator import FieldCommandEvent
from .errors import SourceError


def stamp_to_seconds(stamp) -> float:
    """Return a builtin_interfaces/Time as seconds [s]."""
    return stamp.sec + stamp.nanosec * 1e-9


def field_command_event(msg) -> FieldCommandEvent:
    """Return a magcal_msgs/FieldCommand as the accumulator's event."""
    return FieldCommandEvent(
        stamp=stamp_to_seconds(msg.header.stamp), step_index=int(msg.step_index),
        step_count=int(msg.step_count),
        field=(float(msg.field.x), float(msg.field.y), float(msg.field.z)),
        settled=bool(msg.settled), sequence_id=int(msg.sequence_id),
        frame_id=str(msg.header.frame_id))


def magnetic_field_unit(units: str, path, error: type[SourceError]) -> str:
    """Return the canonical unit of a source of MagneticField values: 'T' or 'counts'.

    sensor_msgs/MagneticField carries tesla (or raw counts, from a driver that publishes
    them in it); any other unit is refused with ``error`` naming ``path``. The one check of
    the bag and journal readers.
    """
    unit = canonical_unit(units)
    if unit not in ('T', 'counts'):
        raise error(f'{path}: sensor_msgs/MagneticField is in tesla; units {units!r} do not '
                    'apply (use T, or counts)')
    return unit
