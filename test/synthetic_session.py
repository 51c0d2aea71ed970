"""A synthetic coil session published into a calibration node, and that publisher as a script.

:class:`SyntheticSession` publishes coil announcements and readings of a sensor with known
errors, stamped on a grid of its own, so the outcome does not depend on the machine's speed.
test_reliability.py drives it from its tests; test_load.py runs this module as a script
(``python test/synthetic_session.py --help``), a publisher in a process of its own.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time

import numpy as np

MATRIX = np.array([[1.0021, 0.0015, -0.0009], [0.0, 0.9978, 0.0012], [0.0, 0.0, 1.0009]])
OFFSET_A = np.array([212e-9, -148e-9, 75e-9])
OFFSET_B = np.array([-3.1e-6, 2.2e-6, 1.4e-6])
FIELD_T = 50e-6


def directions(steps: int, rng_seed: int = 0) -> np.ndarray:
    """Return ``steps`` unit vectors spread over the sphere, in random order."""
    rng = np.random.default_rng(rng_seed)
    v = rng.normal(size=(steps, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def status_readings(status) -> int:
    """Return the readings a ~/status message counts (all of them, whatever became of them).

    Coil steps say ``readings N: ...``, the free mode ``free mode: readings N, ...``.
    """
    return int(re.search(r'readings (\d+)[:,]', status.message).group(1))


#: Angular rates [rad/s] of the turning field's azimuth and elevation: below the free mode's
#: 2 rad/s limit (at most 1.3 together), and in 5 s the elevation swings pole to pole.
TURN_RATES_RAD_S = (0.9, 0.6)


def turned_direction(t: float) -> np.ndarray:
    """Return the unit direction of the turning field ``t`` [s] after its start."""
    azimuth, elevation = TURN_RATES_RAD_S[0] * t, np.sin(TURN_RATES_RAD_S[1] * t) * np.pi / 2
    return np.array([np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation),
                     np.sin(elevation)])


class SyntheticSession:
    """Publish a coil session: per step, an announcement, its settled one, then readings.

    Readings are stamped ``dt`` apart starting at the announcement; the first ``settle``
    readings of a step come before the settled announcement (the node counts them as settling).
    Publishers are reliable with deep histories (transient local for the commands, as the
    coil), so nothing is lost in the publisher while the node keeps up.
    """

    def __init__(self, node, namespace: str = '', steps: int = 24, per_step: int = 20,
                 offset=OFFSET_A, sequence_id: int = 1, rng_seed: int = 0, t0: float = 1000.0,
                 dt: float = 0.001, settle: int = 4, frame_id: str = 'mag',
                 lazy: bool = False, turning: bool = False) -> None:
        """Create the publishers on ``node`` under ``namespace``.

        ``lazy``: make the messages as they are published (long sessions), instead of all up
        front (which the tests may change, and rewind). ``turning``: the field turns smoothly
        over the sphere (:data:`TURN_RATES_RAD_S`), as a hand-turned sensor sees it, instead
        of standing still in each step (the free mode keeps readings taken while turning
        slowly); the announcements and the count of readings stay the same.
        """
        from rclpy.event_handler import PublisherEventCallbacks
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import MagneticField

        from magcal_msgs.msg import FieldCommand

        self.node = node
        self.steps, self.per_step, self.settle = steps, per_step, settle
        self.offset = np.asarray(offset, dtype=float)
        self.sequence_id, self.t0, self.dt, self.frame_id = sequence_id, t0, dt, frame_id
        self.refs = FIELD_T * directions(steps, rng_seed)
        self.turning = turning
        self.rng = np.random.default_rng(rng_seed + 1)
        commands = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # Matches counted by the writers themselves: the graph keeps a reader killed with
        # SIGKILL until its lease runs out, so get_subscription_count() cannot tell a new
        # reader from a dead one.
        self.matches = {'c': 0, 'r': 0}

        def on_match(which):
            return PublisherEventCallbacks(
                matched=lambda info: self.matches.__setitem__(which, info.total_count))

        self.command_pub = node.create_publisher(FieldCommand, f'{namespace}/field_command',
                                                 commands, event_callbacks=on_match('c'))
        self.reading_pub = node.create_publisher(
            MagneticField, f'{namespace}/magnetic_field',
            QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE),
            event_callbacks=on_match('r'))
        self._lazy = self._generate() if lazy else None
        self._events = [] if lazy else list(self._generate())
        self._position = 0
        self.readings_published = 0
        self.done = False

    def raw(self, ref) -> np.ndarray:
        """Return what the synthetic sensor reads in field ``ref`` [T] (without noise)."""
        return np.linalg.solve(MATRIX, ref) + self.offset

    def _stamp(self, t: float):
        from builtin_interfaces.msg import Time

        ns = int(round(t * 1e9))
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def _command(self, t, index, ref, settled):
        from magcal_msgs.msg import FieldCommand

        msg = FieldCommand()
        msg.header.stamp = self._stamp(t)
        msg.step_index, msg.step_count = index, self.steps
        msg.field.x, msg.field.y, msg.field.z = (float(v) for v in ref)
        msg.settled, msg.sequence_id = settled, self.sequence_id
        return 'c', msg

    def reading_msg(self, t: float, value, frame_id: str = None):
        """Return a sensor_msgs/MagneticField of ``value`` stamped ``t``."""
        from sensor_msgs.msg import MagneticField

        msg = MagneticField()
        msg.header.stamp = self._stamp(t)
        msg.header.frame_id = self.frame_id if frame_id is None else frame_id
        msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (
            float(v) for v in value)
        return msg

    def _generate(self):
        t = self.t0
        for i, ref in enumerate(self.refs):
            yield self._command(t, i, ref, False)
            raw = self.raw(ref)
            for k in range(self.per_step):
                if k == self.settle:
                    yield self._command(t + (k - 0.5) * self.dt, i, ref, True)
                if self.turning:
                    raw = self.raw(FIELD_T * turned_direction(t + k * self.dt - self.t0))
                noisy = raw + self.rng.normal(scale=0.5e-9, size=3)
                yield 'r', self.reading_msg(t + k * self.dt, noisy)
            t += self.per_step * self.dt
        yield self._command(t, self.steps, np.zeros(3), False)
        # A reading past the end closes the last step.
        yield 'r', self.reading_msg(t + self.dt, self.raw(self.refs[-1]))
        self.end_stamp = t

    def publish(self, n: int) -> int:
        """Publish the next ``n`` messages; return how many readings they held."""
        readings = 0
        for _ in range(n):
            if self._lazy is not None:
                event = next(self._lazy, None)
            else:
                event = (self._events[self._position] if self._position < len(self._events)
                         else None)
                self._position += 1
            if event is None:
                self.done = True
                break
            kind, msg = event
            if kind == 'c':
                self.command_pub.publish(msg)
            else:
                self.reading_pub.publish(msg)
                readings += 1
        self.readings_published += readings
        return readings

    def close(self) -> None:
        """Destroy the publishers (their transient-local history would reach later nodes)."""
        self.node.destroy_publisher(self.command_pub)
        self.node.destroy_publisher(self.reading_pub)

    def rewind_to_reading(self, count: int) -> None:
        """Publish again from the reading after the first ``count`` (a sensor's buffer)."""
        seen = 0
        for position, (kind, _) in enumerate(self._events):
            if kind == 'r':
                if seen == count:
                    break
                seen += 1
        self._position = position
        self.readings_published = count
        self.done = False

    @property
    def total_readings(self) -> int:
        """Readings the whole session holds."""
        return self.steps * self.per_step + 1

    def matched(self, more_than: int = 0) -> bool:
        """Whether both writers have matched more than ``more_than`` readers in all."""
        return min(self.matches.values()) > more_than


# -- fixtures --------------------------------------------------------------------------------


# -- the publisher as a script (test_load.py) ------------------------------------------------


def _main(argv=None) -> int:
    """Publish synthetic sessions into one or more namespaces at a steady rate; print JSON."""
    parser = argparse.ArgumentParser(description=_main.__doc__)
    parser.add_argument('--namespace', action='append', default=[])
    parser.add_argument('--rate', type=float, default=1000.0, help='readings per second')
    parser.add_argument('--steps', type=int, default=100)
    parser.add_argument('--per-step', type=int, default=50)
    parser.add_argument('--wait', type=float, default=60.0, help='wait for the nodes [s]')
    parser.add_argument('--turning', action='store_true',
                        help='the field turns smoothly instead of standing in steps')
    args = parser.parse_args(argv)
    from magcal_node.cli.ros_graph import client_node, spin_for

    namespaces = args.namespace or ['']
    with client_node('synthetic_publisher') as node:
        sessions = [SyntheticSession(node, ns, steps=args.steps, per_step=args.per_step,
                                     offset=OFFSET_A * (1 + i), rng_seed=i, lazy=True,
                                     turning=args.turning)
                    for i, ns in enumerate(namespaces)]
        end = time.monotonic() + args.wait
        while not all(s.matched() for s in sessions):
            if time.monotonic() > end:
                print(json.dumps({'error': 'no calibration node'}), flush=True)
                return 1
            spin_for(node, 0.1)
        spin_for(node, 1.0)
        print(json.dumps({'started': True}), flush=True)
        start = time.monotonic()
        period = 0.01
        per_tick = args.rate * period
        due = 0.0
        tick = 0
        while not all(s.done for s in sessions):
            due += per_tick
            n = int(due)
            due -= n
            for s in sessions:
                if not s.done:
                    # Readings plus the two announcements per step of this many readings.
                    s.publish(n + round(2 * n / args.per_step))
            tick += 1
            delay = start + tick * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        elapsed = time.monotonic() - start
        # A reliable writer's samples are only kept while it lives: wait until the node has
        # acknowledged every one before this process ends. The soak run counted 593 009 of
        # 600 001 readings when it left after a fixed second, the node a few seconds behind.
        from rclpy.duration import Duration

        for s in sessions:
            for publisher in (s.command_pub, s.reading_pub):
                publisher.wait_for_all_acked(Duration(seconds=120))
        spin_for(node, 1.0)
        print(json.dumps({'done': True, 'elapsed_s': elapsed,
                          'readings': [s.readings_published for s in sessions],
                          'offsets': [list(s.offset) for s in sessions]}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(_main())
