"""Messages the simulated lab's nodes publish, built from their pure state machines' events.

And the answer of their ``std_srvs/Trigger`` services (:func:`answer_trigger`).
"""

from __future__ import annotations

from typing import Any, Callable

from builtin_interfaces.msg import Time as TimeMsg

from magcal_msgs.msg import FieldCommand


def time_msg(stamp_ns: int) -> TimeMsg:
    """Return a ``builtin_interfaces/Time`` for ``stamp_ns`` [ns of sim time]."""
    return TimeMsg(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def field_command_msg(event, frame_id: str) -> FieldCommand:
    """Return the FieldCommand of a step announcement (coil step or platform attitude).

    ``event`` has ``stamp_ns``, ``step_index``, ``step_count``, ``field_T`` [T],
    ``settled`` and ``sequence_id``.
    """
    msg = FieldCommand()
    msg.header.stamp = time_msg(event.stamp_ns)
    msg.header.frame_id = frame_id
    msg.step_index = event.step_index
    msg.step_count = event.step_count
    msg.field.x, msg.field.y, msg.field.z = event.field_T
    msg.settled = event.settled
    msg.sequence_id = event.sequence_id
    return msg


def answer_trigger(name: str, action: Callable[[], tuple[bool, str]], response: Any) -> Any:
    """Fill a ``std_srvs/Trigger`` response with ``action()``'s (success, message); return it.

    Never raises: a raising service callback would take the node down, so an exception of
    ``action`` is the answer ``(False, '<name> failed: <exception>')``.
    """
    try:
        response.success, response.message = action()
    except Exception as exc:  # a raising callback would take the node down
        response.success, response.message = False, f'{name} failed: {exc}'
    return response
