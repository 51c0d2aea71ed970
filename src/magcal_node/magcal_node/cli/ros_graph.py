"""What the command line needs of a ROS graph: child node processes, a client node, services.

Node processes are started the way ``ros2 run`` starts them (the executable found through the
ament index under ``<prefix>/lib/<package>/``), each with its log in a file, and stopped with
SIGINT, then SIGTERM, then SIGKILL. The client is an ordinary rclpy node on the same domain.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import pathlib
import signal
import subprocess
import time
from typing import Callable, Iterator, Optional, Sequence

from ..calibration.errors import MagcalError


class GraphError(MagcalError):
    """A ROS graph the command line needs did not come up or answer in time."""


class GraphTimeoutError(GraphError):
    """What :func:`spin_until` waited for did not happen in time."""


def executable_path(package: str, executable: str) -> pathlib.Path:
    """Return ``<prefix>/lib/<package>/<executable>`` as ``ros2 run`` resolves it."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = pathlib.Path(get_package_prefix(package))
    except PackageNotFoundError as err:
        raise GraphError(f'package {package} is not installed (run make build)') from err
    path = prefix / 'lib' / package / executable
    if not os.access(path, os.X_OK):
        raise GraphError(f'{path} is not an executable')
    return path


def ros_args(node_name: str, namespace: str = '', params: Optional[dict] = None,
             remaps: Optional[dict] = None) -> list[str]:
    """Return ``--ros-args`` for a node name, namespace, parameters and remappings."""
    args = ['--ros-args', '-r', f'__node:={node_name}']
    if namespace:
        args += ['-r', f'__ns:={namespace}']
    for key, value in (params or {}).items():
        if isinstance(value, bool):
            text = 'true' if value else 'false'
        elif isinstance(value, float):
            text = repr(value)
        elif isinstance(value, str):
            # A YAML string, so '' or 'true' or '12' stay strings.
            text = json.dumps(value)
        else:
            text = str(value)
        args += ['-p', f'{key}:={text}']
    for key, value in (remaps or {}).items():
        args += ['-r', f'{key}:={value}']
    return args


def _die_with_parent() -> None:
    """Ask Linux to send SIGTERM to this child when its parent dies (even by SIGKILL)."""
    libc = ctypes.CDLL(None, use_errno=True)
    pr_set_pdeathsig = 1
    libc.prctl(pr_set_pdeathsig, signal.SIGTERM)


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into KeyboardInterrupt meanwhile, so cleanup code runs on `kill`.

    For a process that makes no rclpy calls; one that does uses :func:`deferred_interrupts`.
    """
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


#: The signal a :func:`deferred_interrupts` handler caught and no safe point has raised yet.
_pending_signal: list = []


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Meanwhile, Ctrl-C and SIGTERM raise KeyboardInterrupt at the next safe point.

    A KeyboardInterrupt raised by the signal itself can land inside an rclpy call, whose
    bindings then fail with a RuntimeError instead (seen: an internal error, exit 70, about
    one Ctrl-C in six). So the handlers only note the signal, and the waiting loops of this
    module (:func:`spin_for`, :func:`call_service`, :func:`wait_for_service`) raise it
    between two rclpy calls; so does leaving this context, so that no signal is lost.
    """
    def note(signum, frame):
        _pending_signal.append(signum)

    previous = {sig: signal.signal(sig, note) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
        raise_pending_interrupt()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        _pending_signal.clear()


def raise_pending_interrupt() -> None:
    """Raise KeyboardInterrupt if a :func:`deferred_interrupts` handler caught a signal."""
    if _pending_signal:
        _pending_signal.clear()
        raise KeyboardInterrupt


class NodeProcess:
    """One node running as a child process, its output in a log file."""

    def __init__(self, name: str, package: str, executable: str, args: Sequence[str],
                 log_dir: pathlib.Path, env: Optional[dict] = None) -> None:
        """Start ``executable`` of ``package`` with ``args``; log to ``log_dir/<name>.log``."""
        self.name = name
        self.log_path = log_dir / f'{name}.log'
        log_dir.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, 'wb')
        self.process = subprocess.Popen(
            [str(executable_path(package, executable)), *args], stdout=self._log,
            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
            start_new_session=True, preexec_fn=_die_with_parent)

    def exited(self) -> Optional[int]:
        """Return the exit status if the process has ended, else None."""
        return self.process.poll()

    def check_running(self) -> None:
        """Raise GraphError naming the process, how it ended and its log, if it has ended."""
        code = self.exited()
        if code is not None:
            tail = self.log_tail(3).replace('\n', ' | ')
            how = (f'was killed by {signal.Signals(-code).name}' if code < 0
                   else f'exited with status {code}')
            raise GraphError(f'node {self.name} {how} (log {self.log_path}: {tail})')

    def log_tail(self, lines: int = 5) -> str:
        """Return the last lines of the process's log."""
        try:
            text = self.log_path.read_text(errors='replace').strip().splitlines()
        except OSError:
            return ''
        return '\n'.join(text[-lines:])

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the process: SIGINT, then SIGTERM, then SIGKILL."""
        stop_all([self], timeout)

    def close_log(self) -> None:
        """Close this side's handle of the process's log file."""
        self._log.close()


def stop_all(processes: Sequence[NodeProcess], timeout: float = 5.0) -> None:
    """Stop ``processes`` together: SIGINT to each, then SIGTERM, then SIGKILL to those left.

    Each escalation waits for all of them at once (SIGINT ``timeout`` [s], the others 2 s),
    so stopping a graph takes as long as its slowest node, not the sum of them.
    """
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
        running = [proc for proc in processes if proc.process.poll() is None]
        if not running:
            break
        for proc in running:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.process.pid, sig)
        end = time.monotonic() + wait
        for proc in running:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.process.wait(timeout=max(0.0, end - time.monotonic()))
    for proc in processes:
        proc.close_log()


@contextlib.contextmanager
def client_node(name: str) -> Iterator:
    """Yield an rclpy node on the environment's domain; shut it down afterwards."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    # No rclpy signal handler: Ctrl-C raises KeyboardInterrupt, so the caller can stop the
    # processes it started before it exits.
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(name)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


#: How long [s] a domain is watched for other participants before a session takes it.
DOMAIN_CHECK_S = 1.5


def nodes_on_domain(domain: int) -> list[str]:
    """Return the names of the nodes already on ROS domain ``domain`` (watched briefly).

    The check ``magcal session`` makes before it takes a domain (and the tests' harness makes
    before it reserves one): a probe node watches the domain for :data:`DOMAIN_CHECK_S`
    seconds. It leaves ``ROS_DOMAIN_ID`` set to ``domain``.
    """
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    with client_node('magcal_session_probe') as node:
        spin_for(node, DOMAIN_CHECK_S)
        names = node.get_node_names_and_namespaces()
    return sorted(f'{ns.rstrip("/")}/{name}' for name, ns in names
                  if name != 'magcal_session_probe')


def spin_for(node, seconds: float) -> None:
    """Process the node's callbacks for ``seconds`` [s] of wall time."""
    import rclpy

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=min(0.05, max(0.0, end - time.monotonic())))
        raise_pending_interrupt()


def spin_until(node, predicate: Callable[[], bool], timeout: float, what: str,
               check: Optional[Callable[[], None]] = None) -> None:
    """Spin ``node`` until ``predicate()`` holds; raise GraphError after ``timeout`` [s].

    ``what`` names what is awaited in the error; ``check`` (if given) is called while waiting,
    e.g. to raise when a child process died.
    """
    end = time.monotonic() + timeout
    while not predicate():
        if check is not None:
            check()
        if time.monotonic() > end:
            raise GraphTimeoutError(f'timed out after {timeout:.0f} s waiting for {what}')
        spin_for(node, 0.05)


def service_available(node, name: str) -> bool:
    """Whether a service of this fully qualified ``name`` is on the graph."""
    return any(found == name for found, _ in node.get_service_names_and_types())


#: A topic link: (topic, fully qualified publishing node, fully qualified subscribing node).
Link = tuple[str, str, str]


def _node_names(infos) -> set[str]:
    """Return the fully qualified node names of a list of TopicEndpointInfo."""
    return {f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in infos}


def missing_links(node, links: Sequence[Link]) -> list[Link]:
    """Return the links of ``links`` that the graph does not show yet, as seen by ``node``."""
    missing = []
    for topic, publisher, subscriber in links:
        if (publisher not in _node_names(node.get_publishers_info_by_topic(topic))
                or subscriber not in _node_names(node.get_subscriptions_info_by_topic(topic))):
            missing.append((topic, publisher, subscriber))
    return missing


def wait_for_links(node, links: Sequence[Link], timeout: float, settle_s: float = 1.0,
                   check: Optional[Callable[[], None]] = None) -> None:
    """Wait until every link is on the graph, then ``settle_s`` [s] more; else GraphError.

    A node started moments ago is up before its endpoints are matched with its peers', and a
    coil started then would command steps that nobody hears. The graph seen by ``node``
    follows the same discovery traffic as the peers' matching, and the settle time covers
    the gap between the two. ``check`` (if given) is called while waiting, e.g. to raise when
    a child process died.
    """
    missing: list[Link] = list(links)

    def connected() -> bool:
        missing[:] = missing_links(node, links)
        return not missing

    try:
        spin_until(node, connected, timeout, 'the graph', check)
    except GraphTimeoutError:
        topic, publisher, subscriber = missing[0]
        raise GraphError(f'{subscriber} does not receive {topic} from {publisher} after '
                         f'{timeout:.0f} s (is each node running, on this ROS_DOMAIN_ID?)'
                         ) from None
    spin_for(node, settle_s)


def wait_for_readings(node, calibration_nodes: Sequence[str], timeout: float,
                      side_channels: Sequence[str] = (),
                      check: Optional[Callable[[], None]] = None) -> None:
    """Wait until each calibration node's ``~/status`` counts readings; else GraphError.

    Links on the graph do not prove that the data path is matched end to end: on a loaded
    machine a coil started one second after its links showed lost the readings of its first
    six steps (the driver's had not yet reached the calibration node), and the fit used 18 of
    24 steps. A simulated source publishes its field from launch, so readings reach the
    calibration nodes before the sequence starts. ``side_channels`` names the other counts
    of the status that must be non-zero too: ``'temperature'`` and ``'scalar'``.
    ``calibration_nodes`` are fully qualified names; ``check`` is as for :func:`spin_until`.
    """
    from magcal_msgs.msg import CalibrationStatus

    latest: dict = {}
    subscriptions = [
        node.create_subscription(CalibrationStatus, f'{name}/status',
                                 lambda msg, name=name: latest.__setitem__(name, msg), 10)
        for name in calibration_nodes]

    def lacking(name: str) -> Optional[str]:
        status = latest.get(name)
        if status is None:
            return 'no status'
        if status.state == 'waiting':
            return 'no magnetometer readings'
        for channel in side_channels:
            if not getattr(status, f'{channel}_readings'):
                return f'no {channel} readings'
        return None

    try:
        spin_until(node, lambda: not any(lacking(n) for n in calibration_nodes), timeout,
                   'readings', check)
    except GraphTimeoutError:
        name = next(n for n in calibration_nodes if lacking(n))
        raise GraphError(f'{name} has {lacking(name)} after {timeout:.0f} s (is the driver '
                         'running and publishing?)') from None
    finally:
        for subscription in subscriptions:
            node.destroy_subscription(subscription)


def wait_for_service(node, client, name: str, timeout: float) -> None:
    """Wait until the service behind ``client`` is available, or raise GraphError."""
    end = time.monotonic() + timeout
    while not client.wait_for_service(timeout_sec=0.1):
        raise_pending_interrupt()
        if time.monotonic() > end:
            raise GraphError(f'service {name} is not available after {timeout:.0f} s '
                             '(is the node running, on this ROS_DOMAIN_ID?)')


def call_service(node, srv_type, name: str, request, timeout: float = 10.0):
    """Call service ``name`` and return its response, or raise GraphError on time-out."""
    import rclpy

    client = node.create_client(srv_type, name)
    try:
        wait_for_service(node, client, name, timeout)
        future = client.call_async(request)
        end = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > end:
                raise GraphError(f'service {name} did not answer within {timeout:.0f} s')
            rclpy.spin_once(node, timeout_sec=0.05)
            raise_pending_interrupt()
        return future.result()
    finally:
        node.destroy_client(client)
