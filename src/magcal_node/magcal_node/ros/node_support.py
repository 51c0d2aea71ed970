"""The Jazzy ``main()`` of a single-executor node and parameter descriptors, shared by the nodes.

``rclpy.init()``; build the node with SIGINT and SIGTERM held (:class:`HeldSignals`; a
configuration error is one fatal log line and exit 1); ``rclpy.spin`` until Ctrl-C or an
external shutdown; ``finally`` destroy the node and ``rclpy.try_shutdown()``. (``with
rclpy.init()`` is Rolling-only, so it is not used.)
"""

from __future__ import annotations

import signal
from typing import Any, Callable, Optional, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import install_signal_handlers, SignalHandlerOptions
from rclpy.subscription import Subscription

from ..calibration.errors import MagcalError

#: Most messages one callback of a :func:`batch_subscription` takes after the one it was given.
BATCH_MAX = 100

#: The signals that stop a node: held while it is built, acted on once it spins.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: Errors a node's constructor raises for a bad configuration (parameters, config files).
STARTUP_ERRORS = (ValueError, MagcalError, ParameterException)


def descriptor(description: str, *, read_only: bool = False,
               float_range: Optional[tuple[float, float]] = None,
               int_range: Optional[tuple[int, int]] = None,
               constraints: str = '') -> ParameterDescriptor:
    """Return a parameter descriptor with a description and an optional range.

    ``constraints`` is the descriptor's ``additional_constraints``: the allowed values in words.
    """
    out = ParameterDescriptor(description=description, read_only=read_only,
                              additional_constraints=constraints)
    if float_range is not None:
        out.floating_point_range = [
            FloatingPointRange(from_value=float_range[0], to_value=float_range[1])]
    if int_range is not None:
        out.integer_range = [
            IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    return out


def declare_table(node: Node, table: Sequence[tuple], read_only: bool = True
                  ) -> Callable[[str], Any]:
    """Declare the parameters of ``table`` on ``node``; return ``get(name) -> value``.

    Each row is ``(name, default, description)``, ``(name, default, description, range)``
    or ``(name, default, description, range, read_only)``, with ``range`` a ``(low, high)``
    pair of floats (or of ints, for an integer parameter), a string (the allowed values in
    words, the descriptor's ``additional_constraints``) or None, and ``read_only``
    overriding the table's for that row; in the shape of rclpy's ``declare_parameters``,
    with a descriptor for every parameter. A list default declares an array parameter.
    """
    for row in table:
        name, default, description = row[:3]
        bounds = row[3] if len(row) > 3 else None
        row_read_only = row[4] if len(row) > 4 else read_only
        constraints = bounds if isinstance(bounds, str) else ''
        if constraints:
            bounds = None
        integer = bounds is not None and all(isinstance(v, int) for v in bounds)
        node.declare_parameter(name, default, descriptor(
            description, read_only=row_read_only,
            float_range=None if bounds is None or integer else bounds,
            int_range=bounds if integer else None, constraints=constraints))

    def get(name: str) -> Any:
        return node.get_parameter(name).value
    return get


def batch_subscription(node: Node, msg_type: Any, topic: str,
                       callback: Callable[[list], None], qos: QoSProfile,
                       batch_max: int = BATCH_MAX) -> Subscription:
    """Subscribe ``callback`` to ``topic`` so that one executor wake-up takes up to a batch.

    rclpy's executor rebuilds its wait set for every message it takes, which here costs more
    than the message (on two cores a node fell behind a 1 kHz stream at about 700 messages/s).
    So the callback the executor runs takes, after the message it was given, every message
    already waiting in the reader, up to ``batch_max`` of them, with the same ``take_message``
    the executor uses, and hands them to ``callback`` as one list in arrival order: the work
    done per call (a lock, a correction, a status check) is then shared by the batch.
    Messages of other topics may be taken up to a batch later than they would be; the
    callbacks must not depend on the interleaving of topics (the step accumulator orders by
    stamp).
    """
    subscription: Optional[Subscription] = None

    def on_message(msg: Any) -> None:
        batch = [msg]
        for _ in range(batch_max):
            with subscription.handle:
                taken = subscription.handle.take_message(subscription.msg_type,
                                                         subscription.raw)
            if taken is None:
                break
            batch.append(taken[0])
        callback(batch)

    subscription = node.create_subscription(msg_type, topic, on_message, qos)
    return subscription


class HeldSignals:
    """SIGINT and SIGTERM recorded, not acted on, while a node is built.

    rclpy's own handlers, run in the middle of a node's construction, shut the context down
    under it: its next publisher or service then failed with a traceback, or the signal was
    lost and the node never stopped (sent 2 s after a calibration node's start: 3 of 8
    tracebacks with SIGTERM, with SIGINT one node of 8 hung, 17 Dec 2026). So a node is built
    under handlers that only record a signal; :meth:`release` then gives the signals to rclpy.
    (Blocking them is not enough: a thread started before, such as OpenBLAS's, takes them.)
    """

    def __init__(self) -> None:
        """Replace the handlers of :data:`STOP_SIGNALS` by one that records the signal."""
        self.signals: list[int] = []
        self._previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
        for sig in STOP_SIGNALS:
            signal.signal(sig, lambda signum, _frame: self.signals.append(signum))

    def release(self) -> bool:
        """Install rclpy's signal handlers; return whether a stop signal came while held."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        install_signal_handlers(SignalHandlerOptions.ALL)
        return bool(self.signals)


def init_holding_signals(args: Optional[Sequence[str]] = None) -> HeldSignals:
    """``rclpy.init`` with the stop signals held (:class:`HeldSignals`) until released."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    return HeldSignals()


def run_node(make_node: Callable[[], Node], name: str,
             args: Optional[Sequence[str]] = None) -> int:
    """Run the node ``make_node()`` builds until shutdown; return a process exit code."""
    held = init_holding_signals(args)
    try:
        node = make_node()
    except STARTUP_ERRORS as exc:
        rclpy.logging.get_logger(name).fatal(f'cannot start: {exc}')
        rclpy.try_shutdown()
        return 1
    try:
        if not held.release():
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # A signal that shuts the context down in the middle of a callback makes its
        # publish or take fail; that is a shutdown, not an error. Anything else is.
        if rclpy.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
