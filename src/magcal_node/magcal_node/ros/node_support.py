"""The Jazzy ``main()`` of a single-executor node and parameter descriptors, shared by the nodes.

``rclpy.init()``; build the node with SIGINT and SIGTERM held (:class:`HeldSignals`; a
configuration error is one fatal log line and exit 1); ``rclpy.spin`` until Ctrl-C or an
external shutdown; ``finally`` destroy the node and ``rclpy.try_shutdown()``. (``with
rclpy.init()`` is Rolling-only, so it is not used.)
"""

from __future__ import annotations

import signal
import threading
from typing import Any, Callable, NamedTuple, Optional, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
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


class ParameterRow(NamedTuple):
    """One parameter of a node's table (see :func:`declare_table`).

    ``range``: a ``(low, high)`` pair of floats (or of ints, for an integer parameter), a
    string (the allowed values in words, the descriptor's ``additional_constraints``) or
    None; ``read_only`` None takes the table's. A list ``default`` declares an array
    parameter, a ``Parameter.Type`` one of that type with no value.
    """

    name: str
    default: Any
    description: str
    range: Any = None
    read_only: Optional[bool] = None


def declare_table(node: Node, table: Sequence[ParameterRow], read_only: bool = True
                  ) -> Callable[[str], Any]:
    """Declare the parameters of ``table`` on ``node``; return ``get(name) -> value``.

    In the shape of rclpy's ``declare_parameters``, with a descriptor for every parameter;
    ``read_only`` is the table's, which a row's ``read_only`` overrides. ``get`` reads any
    parameter of the node: it is the one accessor the nodes use.
    """
    for row in table:
        bounds = row.range
        row_read_only = read_only if row.read_only is None else row.read_only
        constraints = bounds if isinstance(bounds, str) else ''
        if constraints:
            bounds = None
        integer = bounds is not None and all(isinstance(v, int) for v in bounds)
        node.declare_parameter(row.name, row.default, descriptor(
            row.description, read_only=row_read_only,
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
             args: Optional[Sequence[str]] = None,
             services: Optional[Callable[[Node], Node]] = None) -> int:
    """Run the node ``make_node()`` builds until shutdown; return a process exit code.

    A configuration error while it is built (:data:`STARTUP_ERRORS`) is one fatal log line
    and exit code 1. ``services(node)``: a second node that serves the node's services on a
    multi-threaded executor of its own, on a second thread (the calibration node's: rclpy's
    multi-threaded executor ingests several times fewer messages per second than the
    single-threaded one the node spins on, and a service that waits for a fit must never
    stall the ingestion).
    """
    held = init_holding_signals(args)
    try:
        node = make_node()
    except STARTUP_ERRORS as exc:
        rclpy.logging.get_logger(name).fatal(f'cannot start: {exc}')
        rclpy.try_shutdown()
        return 1
    server = services(node) if services is not None else None
    executor = thread = None
    if server is not None:
        executor = MultiThreadedExecutor(num_threads=3)
        executor.add_node(server)
        thread = threading.Thread(target=executor.spin, name='services', daemon=True)
    try:
        # Stopped while it was built: nothing spins, and the node exits at once.
        if not held.release():
            if thread is not None:
                thread.start()
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # A signal that shuts the context down in the middle of a callback makes its
        # publish or take fail (seen: pybind11's "Unable to convert call argument" after a
        # fit, at a session's stop); that is a shutdown, not an error. Anything else is.
        if rclpy.ok():
            raise
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
            # Its thread out of rclpy's wait before the nodes and the context go: a process
            # that exits with it still inside was aborted now and then ("terminate called
            # without an active exception").
            if thread.ident is not None:
                thread.join(timeout=2.0)
            server.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
