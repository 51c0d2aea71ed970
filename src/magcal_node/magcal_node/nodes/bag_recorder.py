"""The rclpy side of ``magcal record``: raw subscriptions written into a rosbag2 bag.

:class:`BagRecorder` is a node that finds its topics on the graph (by type, or by name when
given), subscribes to each with ``raw=True`` so the serialized CDR bytes go into the bag as
they came off the wire (nothing is re-encoded), and writes them through
:class:`magcal_node.ingest.bags.BagWriter`. QoS follows rosbag2's rule: reliable when every
publisher offers reliable (else best effort, which matches any publisher), transient local when
every publisher offers it (so a late recorder still gets the coil's latched steps). The receive
timestamp of each message is the system clock [ns], as ``ros2 bag record`` without sim time.
"""

from __future__ import annotations

import importlib
import time
from typing import Callable, Optional, Sequence

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..ingest.bags import CALIBRATED_SUFFIX, RECORDED_TYPES, BagWriter
from ..ingest.errors import BagError

#: History depth of the recorder's subscriptions: room for bursts while the bag is written.
DEPTH = 1000


def message_class(msgtype: str):
    """Return the rclpy message class of ``pkg/msg/Name`` (BagError if not installed)."""
    package, _, name = msgtype.partition('/msg/')
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ImportError, AttributeError) as err:
        raise BagError(f'message type {msgtype} is not installed') from err


def _rosbags_qos(profile):
    """Return an rclpy QoSProfile as a rosbags ``Qos`` (for the bag's offered_qos_profiles)."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    def duration(value) -> QosTime:
        nanoseconds = value.nanoseconds
        return QosTime(sec=nanoseconds // 1_000_000_000, nsec=nanoseconds % 1_000_000_000)

    return Qos(history=QosHistory(int(profile.history)), depth=int(profile.depth),
               reliability=QosReliability(int(profile.reliability)),
               durability=QosDurability(int(profile.durability)),
               deadline=duration(profile.deadline), lifespan=duration(profile.lifespan),
               liveliness=QosLiveliness(int(profile.liveliness)),
               liveliness_lease_duration=duration(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def subscription_qos(offered: Sequence) -> QoSProfile:
    """Return the QoS that receives from every publisher of ``offered`` profiles."""
    reliable = bool(offered) and all(
        p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                    else DurabilityPolicy.VOLATILE))


class BagRecorder(Node):
    """Subscribe to the session's topics as they appear and write what arrives into a bag."""

    def __init__(self, writer: BagWriter, topics: Optional[Sequence[str]] = None,
                 types: Sequence[str] = RECORDED_TYPES,
                 on_subscribed: Optional[Callable[[str, str], None]] = None) -> None:
        """Record ``topics`` (names; default: every topic of ``types``) into ``writer``."""
        super().__init__('magcal_recorder')
        self.writer = writer
        self._wanted_names = ([self.resolve_topic_name(t) for t in topics]
                              if topics else None)
        self._types = set(types)
        self._recorded: dict[str, object] = {}
        self._on_subscribed = on_subscribed
        self.received = 0
        self.discover()
        self.create_timer(0.1, self.discover)

    @property
    def recording(self) -> list[str]:
        """Return the topics subscribed so far."""
        return list(self._recorded)

    def missing(self) -> list[str]:
        """Return the topics asked for by name that are not subscribed yet."""
        return [t for t in (self._wanted_names or []) if t not in self._recorded]

    def _wants(self, name: str, msgtype: str) -> bool:
        if self._wanted_names is not None:
            return name in self._wanted_names
        return msgtype in self._types and not name.endswith(CALIBRATED_SUFFIX)

    def discover(self) -> None:
        """Subscribe to every wanted topic that has a publisher and no subscription yet."""
        for name, type_names in self.get_topic_names_and_types():
            if name in self._recorded or len(type_names) != 1:
                continue
            msgtype = type_names[0]
            if not self._wants(name, msgtype):
                continue
            offered = [info.qos_profile for info in self.get_publishers_info_by_topic(name)]
            if not offered:
                continue
            try:
                cls = message_class(msgtype)
            except BagError as err:
                self.get_logger().warning(f'{name}: {err}: not recorded')
                self._recorded[name] = None
                continue
            self.writer.add_topic(name, msgtype, [_rosbags_qos(p) for p in offered])
            self._recorded[name] = self.create_subscription(
                cls, name, lambda data, name=name: self._write(name, data),
                subscription_qos(offered), raw=True)
            self.get_logger().info(f'recording {name} ({msgtype})')
            if self._on_subscribed is not None:
                self._on_subscribed(name, msgtype)

    def _write(self, topic: str, data: bytes) -> None:
        self.writer.write(topic, time.time_ns(), data)
        self.received += 1

    def drain(self) -> int:
        """Take every message waiting in the subscriptions' queues; return how many.

        Taking in a loop costs a few microseconds a message where the executor costs a hundred
        or more: the recorder keeps up with a session's bursts (a lagging reader lets a
        publisher's bounded history drop messages before they are acknowledged).
        """
        taken = 0
        busy = True
        while busy:
            busy = False
            for topic, subscription in self._recorded.items():
                if subscription is None:
                    continue
                with subscription.handle:
                    result = subscription.handle.take_message(subscription.msg_type, True)
                if result is not None:
                    self._write(topic, result[0])
                    taken += 1
                    busy = True
        return taken
