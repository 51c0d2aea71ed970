"""The rclpy side of ``magcal replay``: play a session bag into a calibration node over DDS.

The player publishes the bag's serialized messages as they are (``Publisher.publish(bytes)``)
on the topics the calibration node subscribes to, in header-stamp order (the order
:func:`magcal_node.ingest.bags.feed_accumulator` uses offline). Alongside it keeps a *shadow*
:class:`~magcal_node.ingest.accumulator.StepAccumulator` fed with the same messages, which says
what the node's ``~/status`` counts (settled steps, samples used, samples rejected) must be
after each coil command.

``rate > 0``: the bag's receive timing, scaled by ``1 / rate``. ``rate == 0``: as fast as the
node takes messages without losing one. The node's readings input is a bounded queue (a reliable
history of 100 000 readings), so the player must not run more than that ahead of it: at each
settled coil command it waits until the node's ``~/status`` shows at least the counts the shadow
had at the last settled command at least :data:`MAX_LAG` readings back (the node publishes its
status on every settled command, and every 0.5 s). The node is then never more than
``MAX_LAG`` plus one coil step of readings behind, far below its queue depth, whatever the
speed of either side. (The coil commands and temperatures are small topics the node's executor
takes in turn with the readings, so they never queue up.) Acknowledgements are no use for
this: a DDS acknowledgement says a sample reached the reader's history, not that the node took
it, and FastDDS acknowledges only at its heartbeat period (about 1 s here).

At any rate, the node's final counts are compared with the shadow's: equal counts (steps,
samples used, samples rejected, which includes late readings) are the evidence that no message
was lost and every reading went into the step it belongs to.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from typing import Callable, Optional

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .bag_recorder import message_class
from ..calibration.errors import MagcalError
from ..ingest.accumulator import StepAccumulator
from ..ingest.bags import (FIELD_COMMAND, MAGNETIC_FIELD, SCALAR_FIELD, TEMPERATURE, Recording,
                           RecordingFeeder)

#: Readings the player may be ahead of the node at rate 0 (the node's reliable history of
#: readings holds 100 000; a DDS shared-memory segment a few thousand).
MAX_LAG = 2000
#: Depth of the player's publishers: every reading in flight stays available for repair.
DEPTH = 5 * MAX_LAG
#: Longest wait for the node's status to reach the expected counts, without progress [s].
STALL_S = 15.0


class ReplayError(MagcalError):
    """The replay could not deliver the bag to the node, or the node lost messages."""


@dataclasses.dataclass(frozen=True)
class Counts:
    """The counts a CalibrationStatus reports (and the shadow accumulator predicts)."""

    steps_seen: int
    samples: int
    samples_rejected: int
    #: Side-channel messages taken (temperatures, scalar reference readings).
    temperatures: int = 0
    scalars: int = 0

    @classmethod
    def of_accumulator(cls, acc: StepAccumulator) -> 'Counts':
        """Return the counts the node would publish with this accumulator."""
        c = acc.counts
        return cls(acc.steps_seen, c.used, c.rejected, c.temperature, c.scalar)

    @classmethod
    def of_status(cls, status) -> 'Counts':
        """Return the counts of a magcal_msgs/CalibrationStatus."""
        return cls(int(status.steps_seen), int(status.samples), int(status.samples_rejected),
                   int(status.temperature_readings), int(status.scalar_readings))

    def __str__(self) -> str:
        """Return the counts in words."""
        side = (f', {self.temperatures} temperatures' if self.temperatures else '') + (
            f', {self.scalars} scalar readings' if self.scalars else '')
        return (f'{self.steps_seen} steps, {self.samples} samples used, '
                f'{self.samples_rejected} rejected{side}')


@dataclasses.dataclass
class ReplayReport:
    """What a replay did: messages published, wall time [s], the node's and the bag's counts."""

    published: int
    wall_s: float
    node: Optional[Counts]
    expected: Counts

    @property
    def lossless(self) -> bool:
        """Whether the node's counts equal the shadow's (no message lost or reordered)."""
        return self.node == self.expected


@dataclasses.dataclass
class TargetTopics:
    """The calibration node's input topics and its fully qualified name."""

    node: str
    magnetic_field: str
    field_command: str
    temperatures: dict[str, str]
    #: The ScalarField topic of the absolute scalar reference ('' if the node has none).
    scalar_field: str = ''

    @property
    def status(self) -> str:
        """Return the node's status topic."""
        return f'{self.node}/status'

    @property
    def get_calibration(self) -> str:
        """Return the node's get_calibration service."""
        return f'{self.node}/get_calibration'


def default_topics(node_fqn: str) -> TargetTopics:
    """Return the input topics of a calibration node ``node_fqn`` started without remaps."""
    namespace = node_fqn.rsplit('/', 1)[0]
    return TargetTopics(node=node_fqn, magnetic_field=f'{namespace}/magnetic_field',
                        field_command=f'{namespace}/field_command',
                        temperatures={w: f'{namespace}/temperature/{w}'
                                      for w in ('sensor', 'electronics')},
                        scalar_field=f'{namespace}/scalar_field')


def discover_topics(node, node_fqn: str, timeout: float = 10.0) -> TargetTopics:
    """Return the input topics a running calibration node subscribes to (found by type).

    Waits up to ``timeout`` [s] for the node and its two input subscriptions to be discovered.
    """
    import rclpy

    namespace, _, name = node_fqn.rpartition('/')
    end = time.monotonic() + timeout
    while True:
        try:
            subscribed = node.get_subscriber_names_and_types_by_node(name, namespace or '/')
        except Exception:  # noqa: BLE001 - rclpy raises NodeNameNonExistentError
            subscribed = None
        by_type: dict[str, list[str]] = {}
        for topic, types in subscribed or []:
            for msgtype in types:
                by_type.setdefault(msgtype, []).append(topic)
        magnetic = by_type.get(MAGNETIC_FIELD, [])
        commands = by_type.get(FIELD_COMMAND, [])
        if len(magnetic) == 1 and len(commands) == 1:
            break
        if time.monotonic() > end:
            if subscribed is None:
                raise ReplayError(f'no node {node_fqn} on the graph')
            raise ReplayError(f'{node_fqn} does not subscribe to one {MAGNETIC_FIELD} and one '
                              f'{FIELD_COMMAND} topic (it has {magnetic or "none"} and '
                              f'{commands or "none"}): is it a calibration node?')
        rclpy.spin_once(node, timeout_sec=0.05)
    temperatures = {}
    for topic in by_type.get(TEMPERATURE, []):
        role = topic.rstrip('/').rsplit('/', 1)[-1]
        if role in ('sensor', 'electronics'):
            temperatures[role] = topic
    scalars = by_type.get(SCALAR_FIELD, [])
    return TargetTopics(node_fqn, magnetic[0], commands[0], temperatures,
                        scalars[0] if len(scalars) == 1 else '')


class BagPlayer:
    """Publish a recording into a calibration node (see the module docstring)."""

    def __init__(self, node, recording: Recording, topics: TargetTopics,
                 shadow: Optional[StepAccumulator] = None,
                 check: Optional[Callable[[], None]] = None) -> None:
        """Create the publishers on ``node`` and the status subscription.

        ``shadow`` must be configured as the node's accumulator (default: node defaults);
        ``check`` is called while waiting (e.g. to notice that the node process died).
        """
        from magcal_msgs.msg import CalibrationStatus

        self.node = node
        self.recording = recording
        self.topics = topics
        self.shadow = shadow if shadow is not None else StepAccumulator()
        self._feed = RecordingFeeder(recording, self.shadow)
        self._check = check or (lambda: None)
        reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                              reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._mag = node.create_publisher(message_class(MAGNETIC_FIELD),
                                          topics.magnetic_field, reliable)
        self._cmd = node.create_publisher(message_class(FIELD_COMMAND), topics.field_command,
                                          latched)
        self._scalar = None
        if recording.scalars:
            if not topics.scalar_field:
                raise ReplayError(f'the bag holds a scalar reference, but {topics.node} '
                                  f'subscribes to no {SCALAR_FIELD} topic')
            # The node takes the scalar reference as it takes the coil commands.
            self._scalar = node.create_publisher(message_class(SCALAR_FIELD),
                                                 topics.scalar_field, latched)
        self._temp = {}
        for which, messages in recording.temperatures.items():
            if messages and which in topics.temperatures:
                self._temp[which] = node.create_publisher(
                    message_class(TEMPERATURE), topics.temperatures[which], reliable)
        self.status: Optional[Counts] = None
        self._status_changed = time.monotonic()
        node.create_subscription(CalibrationStatus, topics.status, self._on_status,
                                 QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))

    def _on_status(self, msg) -> None:
        counts = Counts.of_status(msg)
        if counts != self.status:
            self.status = counts
            self._status_changed = time.monotonic()

    def _spin(self, timeout: float = 0.0) -> None:
        import rclpy

        rclpy.spin_once(self.node, timeout_sec=timeout)

    def wait_matched(self, timeout: float) -> None:
        """Wait until the node's subscriptions match the player's publishers and status."""
        end = time.monotonic() + timeout
        publishers = [self._mag, self._cmd, *self._temp.values(),
                      *([self._scalar] if self._scalar is not None else [])]
        while True:
            self._check()
            unmatched = [p.topic_name for p in publishers if p.get_subscription_count() == 0]
            status_up = self.node.count_publishers(self.topics.status) > 0
            if not unmatched and status_up:
                return
            if time.monotonic() > end:
                missing = ', '.join(unmatched) or self.topics.status
                raise ReplayError(f'the calibration node {self.topics.node} does not listen on '
                                  f'{missing} after {timeout:.0f} s')
            self._spin(0.05)

    def _wait_counts(self, expected: Counts, what: str, exact: bool = True) -> None:
        """Spin until the node's status shows ``expected`` (or at least it, ``exact=False``).

        Raises ReplayError when the status stops changing for :data:`STALL_S` first.
        """
        def reached() -> bool:
            have = self.status
            if have is None:
                return False
            if exact:
                return have == expected
            return (have.steps_seen >= expected.steps_seen and have.samples >= expected.samples)

        self._status_changed = time.monotonic()
        while not reached():
            self._check()
            self._spin(0.01)
            if time.monotonic() - self._status_changed > STALL_S:
                raise ReplayError(
                    f'{what}: the node reports {self.status or "no status"} where the bag gives '
                    f'{expected}: messages were lost')

    def play(self, rate: float) -> ReplayReport:
        """Publish the whole recording (``rate`` 0: flow-controlled); return the report."""
        if rate < 0:
            raise ReplayError(f'--rate must be >= 0, got {rate}')
        readings = self.recording.readings.raw
        log_ns = self.recording.readings.log_ns
        first_log = min([*log_ns[:1].tolist(), *(c.log_ns for c in self.recording.commands[:1]),
                         *(t.log_ns for ts in self.recording.temperatures.values()
                           for t in ts[:1])])
        start = time.monotonic()
        published = 0
        # (readings published, shadow counts) at each settled command, oldest first.
        barriers: collections.deque = collections.deque()
        floor = Counts(0, 0, 0)
        n_readings = 0
        for kind, item in self.recording.ordered():
            if rate > 0:
                log = int(log_ns[item]) if kind == 'reading' else item.log_ns
                due = start + (log - first_log) * 1e-9 / rate
                while time.monotonic() < due:
                    self._spin(min(0.01, max(0.0, due - time.monotonic())))
            if kind == 'reading':
                self._mag.publish(readings[item])
                n_readings += 1
            elif kind == 'command':
                self._cmd.publish(item.data)
            elif kind == 'scalar':
                self._scalar.publish(item.data)
            elif kind in self._temp:
                self._temp[kind].publish(item.data)
            self._feed(kind, item)
            published += 1
            if kind == 'command' and (item.msg.settled
                                      or item.msg.step_index >= item.msg.step_count):
                if rate == 0:
                    barriers.append((n_readings, Counts.of_accumulator(self.shadow)))
                    while barriers and barriers[0][0] <= n_readings - MAX_LAG:
                        floor = barriers.popleft()[1]
                    self._wait_counts(floor, f'after coil step {item.msg.step_index}',
                                      exact=False)
                else:
                    self._spin()
        expected = Counts.of_accumulator(self.shadow)
        try:
            self._wait_counts(expected, 'at the end of the bag')
        except ReplayError:
            pass
        return ReplayReport(published, time.monotonic() - start, self.status, expected)
