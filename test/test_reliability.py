"""Nothing lost, no one let in: the calibration node under kill -9, a crash while saving, a flood.

The tests publish a synthetic coil session themselves (:class:`SyntheticSession`: coil
announcements and readings of a sensor with known errors, stamped on a grid of their own, so
the outcome does not depend on the machine's speed) to a real calibration node process.

Run as a script, this module is that publisher (``python test/test_reliability.py --help``),
used by test_load.py.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import yaml

REPO = pathlib.Path(__file__).resolve().parents[1]

MATRIX = np.array([[1.0021, 0.0015, -0.0009], [0.0, 0.9978, 0.0012], [0.0, 0.0, 1.0009]])
OFFSET_A = np.array([212e-9, -148e-9, 75e-9])
OFFSET_B = np.array([-3.1e-6, 2.2e-6, 1.4e-6])
FIELD_T = 50e-6


def directions(steps: int, seed: int = 0) -> np.ndarray:
    """Return ``steps`` unit vectors spread over the sphere, in random order."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(steps, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def status_readings(status) -> int:
    """Return the readings a ~/status message counts (all of them, whatever became of them)."""
    return int(re.search(r'readings (\d+):', status.message).group(1))


class SyntheticSession:
    """Publish a coil session: per step, an announcement, its settled one, then readings.

    Readings are stamped ``dt`` apart starting at the announcement; the first ``settle``
    readings of a step come before the settled announcement (the node counts them as settling).
    Publishers are reliable with deep histories (transient local for the commands, as the
    coil), so nothing is lost in the publisher while the node keeps up.
    """

    def __init__(self, node, namespace: str = '', steps: int = 24, per_step: int = 20,
                 offset=OFFSET_A, sequence_id: int = 1, seed: int = 0, t0: float = 1000.0,
                 dt: float = 0.001, settle: int = 4, frame_id: str = 'mag',
                 lazy: bool = False) -> None:
        """Create the publishers on ``node`` under ``namespace``.

        ``lazy``: make the messages as they are published (long sessions), instead of all up
        front (which the tests may change, and rewind).
        """
        from rclpy.event_handler import PublisherEventCallbacks
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import MagneticField

        from magcal_msgs.msg import FieldCommand

        self.node = node
        self.steps, self.per_step, self.settle = steps, per_step, settle
        self.offset = np.asarray(offset, dtype=float)
        self.sequence_id, self.t0, self.dt, self.frame_id = sequence_id, t0, dt, frame_id
        self.refs = FIELD_T * directions(steps, seed)
        self.rng = np.random.default_rng(seed + 1)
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


@pytest.fixture
def client():
    """Yield an rclpy client node for one test (none is left on the domain after it)."""
    from magcal_node.cli.ros_graph import client_node

    with client_node('reliability_test') as node:
        yield node


class Nodes:
    """Calibration node processes of one test."""

    def __init__(self, group) -> None:
        self.group = group

    def calibration_node(self, namespace: str = '', tag: str = '', **params):
        return self.group.start('calibration_node', 'magcal_node', 'calibration_node',
                                namespace, {'reliable_input': True, 'method': 'vector',
                                            **params}, tag=tag)


@pytest.fixture
def nodes(node_group):
    return Nodes(node_group)


def wait_for(node, predicate, timeout, what, proc=None):
    """Spin until ``predicate()``; fail early, with its log, if ``proc`` has ended."""
    from magcal_node.cli.ros_graph import spin_until

    spin_until(node, predicate, timeout, what, None if proc is None else proc.check_running)


def watch(node, name: str = '/calibration_node') -> dict:
    """Subscribe to a node's ~/status and ~/calibration (latched); return where they land."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from magcal_msgs.msg import Calibration, CalibrationStatus

    got: dict = {'status': [], 'calibration': []}
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    got['subs'] = [
        node.create_subscription(CalibrationStatus, f'{name}/status', got['status'].append, 10),
        node.create_subscription(Calibration, f'{name}/calibration', got['calibration'].append,
                                 latched)]
    return got


def unwatch(node, got: dict) -> None:
    for sub in got['subs']:
        node.destroy_subscription(sub)


def run_session(node, session: SyntheticSession, got: dict, batch: int = 20,
                proc=None) -> None:
    """Publish the whole session (~1 kHz, spinning in between) until the node is done."""
    from magcal_node.cli.ros_graph import spin_for

    while not session.done:
        session.publish(batch)
        spin_for(node, 0.02)
        if proc is not None and proc.exited() is not None:
            raise AssertionError(f'{proc.name} exited: {proc.log_tail(10)}')


def get_calibration(node, name: str = '/calibration_node', refit: bool = False):
    from magcal_msgs.srv import GetCalibration

    from magcal_node.cli.ros_graph import call_service

    return call_service(node, GetCalibration, f'{name}/get_calibration',
                        GetCalibration.Request(refit=refit), timeout=120.0)


def save(node, filename: str, name: str = '/calibration_node'):
    from magcal_msgs.srv import SaveCalibration

    from magcal_node.cli.ros_graph import call_service

    return call_service(node, SaveCalibration, f'{name}/save_calibration',
                        SaveCalibration.Request(filename=filename), timeout=60.0)


def start_and_match(client, nodes, session_kwargs=None, namespace='', **params):
    """Start a calibration node and a synthetic session matched with it."""
    proc = nodes.calibration_node(namespace, **params)
    session = SyntheticSession(client, namespace, **(session_kwargs or {}))
    got = watch(client, f'{namespace}/calibration_node')
    wait_for(client, lambda: session.matched() and got['status'], 60, 'the node', proc)
    return proc, session, got


# -- nothing lost ----------------------------------------------------------------------------


@pytest.mark.ros
def test_node_killed_with_sigkill_mid_sequence_resumes_every_acknowledged_reading(
        client, nodes, tmp_path):
    from magcal_node.cli.ros_graph import spin_for

    journal = tmp_path / 'calibration_node.journal'
    steps, per_step = 60, 40
    proc, session, got = start_and_match(client, nodes, {'steps': steps, 'per_step': per_step},
                                         journal=str(journal))
    # Publish until the node's status acknowledges 30 steps, then kill it in the middle of a
    # step while readings are still flowing.
    position = 0
    while True:
        session.publish(10)
        position += 10
        spin_for(client, 0.01)
        last = got['status'][-1]
        if last.steps_seen >= 30 and position % (per_step + 2) > per_step // 2:
            break
        assert not session.done, 'the node never acknowledged 30 steps'
    acknowledged_readings, acknowledged_steps = status_readings(last), last.steps_seen
    os.kill(proc.process.pid, signal.SIGKILL)
    proc.process.wait(timeout=30)
    published_before = session.readings_published
    unwatch(client, got)

    restarted = nodes.calibration_node(tag='_restarted', journal=str(journal))
    got = watch(client)
    wait_for(client, lambda: got['status'] and session.matched(more_than=1), 60,
             'the restarted node', restarted)
    first = got['status'][0]
    assert 'resumed from the journal' in first.message, first.message
    resumed = status_readings(first)
    # Whatever the dead node's last status counted is back (and nothing never published).
    assert acknowledged_readings <= resumed <= published_before
    assert first.steps_seen >= acknowledged_steps
    # The journal holds a prefix of the stream (reliable, in order): the readings after it were
    # in flight when the node died, unacknowledged. Send them again, as a sensor with a buffer
    # of unconfirmed readings would, then the rest of the sequence.
    session.rewind_to_reading(resumed)

    run_session(client, session, got, proc=restarted)
    wait_for(client, lambda: got['calibration'], 120, 'the automatic fit', restarted)
    answer = get_calibration(client)
    assert answer.success, answer.message
    # Every step is in the fit, and every reading is counted exactly once.
    assert answer.calibration.samples_used + answer.calibration.samples_rejected == steps
    wait_for(client, lambda: status_readings(got['status'][-1]) >= session.total_readings, 60,
             'every reading counted', restarted)
    spin_for(client, 1.0)
    assert status_readings(got['status'][-1]) == session.total_readings
    assert 'duplicate 0' in got['status'][-1].message
    assert np.allclose(answer.calibration.offset, OFFSET_A, atol=5e-10)
    assert 'resumed from journal' in restarted.log_tail(50)
    session.close()


SAVE_KILLED = textwrap.dedent("""
    import os, sys
    import numpy as np
    from magcal_node.calibration import CalibrationData, fit, save_calibration
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(40, 3)) * 50e-6
    raw = ref + [float(sys.argv[2]), 0.0, 0.0] + rng.normal(scale=1e-9, size=ref.shape)
    data = CalibrationData(raw=raw, reference_vector=ref)
    result = fit(data)
    def die(src, dst):
        print('killed in os.replace', flush=True)
        os._exit(9)
    os.replace = die
    save_calibration(sys.argv[1], result)
""")


def test_a_crash_while_saving_leaves_the_old_file_intact(tmp_path):
    from magcal_node.calibration import load_calibration

    path = tmp_path / 'calibration.yaml'
    first = subprocess.run([sys.executable, '-c', SAVE_KILLED.replace('os.replace = die', ''),
                            str(path), '1e-6'], capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr
    before = path.read_bytes()
    killed = subprocess.run([sys.executable, '-c', SAVE_KILLED, str(path), '9e-6'],
                            capture_output=True, text=True, timeout=120)
    assert killed.returncode == 9 and 'killed in os.replace' in killed.stdout, killed.stderr
    assert path.read_bytes() == before
    assert np.isclose(load_calibration(path).offset[0], 1e-6, rtol=1e-6)
    # The half-finished file is only a hidden temporary, never under the calibration's name.
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != 'calibration.yaml']
    assert all(name.startswith('.calibration.yaml.') for name in leftovers), leftovers


def _children(pid: int) -> dict:
    """Return {pid: command line} of the live child processes of ``pid``."""
    found = {}
    for entry in pathlib.Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / 'stat').read_text().rsplit(')', 1)[1].split()[1])
            cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid:
            found[int(entry.name)] = cmdline
    return found


def _settled_steps(journal: pathlib.Path) -> int:
    from magcal_node.ingest.journal import JournalError, read_journal

    try:
        records = read_journal(journal).records
    except JournalError:
        return 0
    return sum(1 for r in records if r[0] == 'c' and r[7] and r[2] < r[3])


@pytest.mark.ros
def test_session_with_a_child_killed_names_it_stops_the_rest_and_keeps_the_journal(tmp_path):
    logs = tmp_path / 'logs'
    journal = logs / 'calibration_node.journal'
    proc = subprocess.Popen(
        [str(REPO / 'magcal'), 'session', '--steps', '400', '--speed', '5', '--out',
         str(tmp_path / 'cal.yaml'), '--domain-id', os.environ['ROS_DOMAIN_ID'],
         '--log-dir', str(logs)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        cwd=tmp_path)
    try:
        end = time.monotonic() + 300
        while _settled_steps(journal) < 150:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < end, 'the session did not get to step 150'
            time.sleep(0.5)
        children = _children(proc.pid)
        victim = [pid for pid, cmd in children.items() if '__node:=calibration_node' in cmd]
        assert len(victim) == 1 and len(children) == 3, children
        os.kill(victim[0], signal.SIGKILL)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1, err
    assert 'Traceback' not in err
    assert 'node calibration_node was killed by SIGKILL' in err, err
    assert f'kept in {journal}' in err and f'magcal fit {journal}' in err, err
    deadline = time.monotonic() + 30
    while any(pathlib.Path(f'/proc/{pid}').exists() for pid in children):
        assert time.monotonic() < deadline, 'the other nodes were not stopped'
        time.sleep(0.2)
    assert not (tmp_path / 'cal.yaml').exists()
    fitted = subprocess.run([str(REPO / 'magcal'), 'fit', str(journal), '--json'],
                            capture_output=True, text=True, timeout=300)
    assert fitted.returncode == 0, fitted.stderr
    result = json.loads(fitted.stdout)
    # Every step the journal holds, less the last one or two cut short by the kill and the few
    # the robust fit rejects.
    assert result['success'] and result['n_samples'] + result['n_rejected'] >= 140, result


# -- no one let in ---------------------------------------------------------------------------


def corrected_outputs(node, name: str = '') -> list:
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import MagneticField

    out: list = []
    node.create_subscription(MagneticField, f'{name}/magnetic_field/calibrated', out.append,
                             qos_profile_sensor_data)
    return out


def probe(client, session, outputs, raw) -> np.ndarray:
    """Publish one reading ``raw`` and return the node's corrected value of it."""
    from magcal_node.cli.ros_graph import spin_for

    t = 5000.0 + len(outputs)
    for _ in range(60):
        session.reading_pub.publish(session.reading_msg(t, raw))
        spin_for(client, 0.25)
        for msg in outputs:
            if abs(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 - t) < 1e-6:
                return np.array([msg.magnetic_field.x, msg.magnetic_field.y,
                                 msg.magnetic_field.z])
    raise AssertionError('no corrected reading came back')


@pytest.mark.ros
def test_topic_messages_never_change_the_coefficients_in_use(client, nodes, tmp_path):
    from magcal_node.correction import Correction
    from magcal_node.ros_conversions import calibration_from_msg

    out_dir = tmp_path / 'out'
    out_dir.mkdir()
    ns = '/flooded'
    proc, session, got = start_and_match(client, nodes, namespace=ns, output_dir=str(out_dir))
    outputs = corrected_outputs(client, ns)
    run_session(client, session, got, proc=proc)
    wait_for(client, lambda: got['calibration'], 120, 'the first automatic fit', proc)
    committed = get_calibration(client, f'{ns}/calibration_node')
    assert committed.success and np.allclose(committed.calibration.offset, OFFSET_A, atol=5e-10)
    assert save(client, 'a.yaml', f'{ns}/calibration_node').success
    in_use = calibration_from_msg(committed.calibration)
    raw = session.raw(np.array([20e-6, -30e-6, 35e-6]))
    # The stream is corrected as the corrector does by default: b and K, the sensor's frame.
    assert np.allclose(probe(client, session, outputs, raw),
                       Correction(in_use).correct(raw).field[0], atol=1e-15)

    # A flood of topic messages: a whole new coil sequence of a sensor with other errors. Its
    # automatic fit is published as the candidate; the coefficients in use stay.
    flood = SyntheticSession(client, ns, steps=30, offset=OFFSET_B, sequence_id=2, t0=3000.0,
                             seed=5)
    run_session(client, flood, got, batch=50, proc=proc)
    wait_for(client, lambda: np.allclose(got['calibration'][-1].offset, OFFSET_B, atol=5e-10),
             120, 'the candidate fit of the flood', proc)
    assert np.allclose(probe(client, session, outputs, raw),
                       Correction(in_use).correct(raw).field[0], atol=1e-15)
    assert save(client, 'after_flood.yaml', f'{ns}/calibration_node').success
    saved = yaml.safe_load((out_dir / 'after_flood.yaml').read_text())
    assert np.allclose(saved['offset'], OFFSET_A, atol=5e-10)

    # The explicit call puts the candidate in use.
    candidate = get_calibration(client, f'{ns}/calibration_node')
    assert candidate.success and np.allclose(candidate.calibration.offset, OFFSET_B, atol=5e-10)
    new = calibration_from_msg(candidate.calibration)
    assert np.allclose(probe(client, session, outputs, raw),
                       Correction(new).correct(raw).field[0], atol=1e-15)

    # Save requests cannot name files outside the output directory.
    outside = tmp_path / 'outside.yaml'
    outside.write_text('precious\n')
    (out_dir / 'link.yaml').symlink_to(outside)
    (out_dir / 'dangling.yaml').symlink_to(tmp_path / 'created_outside.yaml')
    (out_dir / 'dirlink').symlink_to('/etc')
    for name in ('../x.yaml', '/etc/x.yaml', '/tmp/x.yaml', 'sub/x.yaml', '..', '.',
                 'link.yaml', 'dangling.yaml', 'dirlink', f'{tmp_path}/outside.yaml'):
        answer = save(client, name, f'{ns}/calibration_node')
        assert not answer.success, (name, answer.message)
        assert 'output_dir' in answer.message, (name, answer.message)
    assert outside.read_text() == 'precious\n'
    assert not (tmp_path / 'created_outside.yaml').exists()
    assert not (tmp_path / 'x.yaml').exists() and not pathlib.Path('/etc/x.yaml').exists()
    assert (out_dir / 'link.yaml').is_symlink()
    assert sorted(p.name for p in out_dir.iterdir()) == [
        'a.yaml', 'after_flood.yaml', 'dangling.yaml', 'dirlink', 'link.yaml']
    session.close()
    flood.close()


# -- bad input through the node, as a user sees it in ~/status and ~/get_calibration ---------


def _readings(session):
    return [msg for kind, msg in session._events if kind == 'r']


def _nan(session):
    for i, msg in enumerate(_readings(session)):
        if i % 7 == 3:
            msg.magnetic_field.y = float('nan') if i % 2 else float('inf')


def _duplicated_and_out_of_order(session):
    events = []
    for kind, msg in session._events:
        events.append((kind, msg))
        if kind == 'r':
            events.append((kind, msg))  # every reading twice
    # Swap neighbouring readings (stamps 1 ms apart): out of order within a step.
    for i in range(0, len(events) - 3, 4):
        if all(k == 'r' for k, _ in events[i:i + 4]):
            events[i:i + 4] = [events[i + 2], events[i + 3], events[i], events[i + 1]]
    session._events = events


def _time_jump(session):
    reading = _readings(session)[200]
    bad = session.reading_msg(reading.header.stamp.sec + 3600.0, (1e-6, 1e-6, 1e-6))
    index = session._events.index(('r', reading))
    session._events.insert(index, ('r', bad))


def _frame_change(session):
    # Readings 200-299 (steps 10-14) come from another frame: those steps get no sample.
    for msg in _readings(session)[200:300]:
        msg.header.frame_id = 'another_sensor'


def _microtesla(session):
    for msg in _readings(session):
        msg.magnetic_field.x *= 1e6
        msg.magnetic_field.y *= 1e6
        msg.magnetic_field.z *= 1e6


def _wrong_modulus(session):
    for kind, msg in session._events:
        if kind == 'c' and msg.step_index == 5:
            msg.field.x, msg.field.y, msg.field.z = (
                0.1 * msg.field.x, 0.1 * msg.field.y, 0.1 * msg.field.z)


def _stuck(session):
    for msg in _readings(session):
        msg.magnetic_field.z = 12.5e-6


BAD_STREAMS = {
    # case: (mutation, fit succeeds, words in the answer or its warnings, words in ~/status)
    'non-finite components': (_nan, True, '', 'non-finite 69'),
    'duplicate and out-of-order stamps': (_duplicated_and_out_of_order, True, '',
                                          'duplicate 481'),
    'a time jump': (_time_jump, True, 'the sensor clock jumped', 'time jump 1'),
    'a frame id that changes mid-run': (_frame_change, True, 'another sensor frame',
                                        'other frame 100'),
    'microtesla published as tesla': (_microtesla, False,
                                      'sensor_msgs/MagneticField carries tesla', ''),
    'a command of the wrong modulus': (_wrong_modulus, True,
                                       'reference modulus contradicts the measured', ''),
    'a stuck axis': (_stuck, False, 'axis z of the raw readings is stuck', ''),
}


@pytest.mark.ros
def test_a_scalar_reference_silent_for_a_stretch_leaves_those_steps_out(client, nodes):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from magcal_msgs.msg import ScalarField

    ns = '/scalar_gap'
    steps = 40
    proc, session, got = start_and_match(client, nodes, {'steps': steps}, namespace=ns,
                                         reference='scalar', method='scalar')
    scalar_pub = client.create_publisher(
        ScalarField, f'{ns}/scalar_field',
        QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    wait_for(client, lambda: scalar_pub.get_subscription_count() > 0, 60, 'the node', proc)
    # The scalar magnetometer sends one reading per reading of the sensor, except during
    # steps 10-17.
    events = []
    step = -1
    for kind, msg in session._events:
        events.append((kind, msg))
        if kind == 'c':
            step = msg.step_index
        elif not 10 <= step < 18 and step < steps:
            scalar = ScalarField()
            scalar.header = msg.header
            scalar.field = float(np.linalg.norm(session.refs[step]))
            events.append(('s', scalar))
    publish = session.reading_pub.publish
    for kind, msg in events:
        if kind == 'c':
            session.command_pub.publish(msg)
        elif kind == 'r':
            publish(msg)
        else:
            scalar_pub.publish(msg)
    wait_for(client, lambda: got['calibration'] or (
        got['status'] and got['status'][-1].state == 'error'), 120, 'the automatic fit', proc)
    answer = get_calibration(client, f'{ns}/calibration_node')
    text = ' | '.join([answer.message, *answer.calibration.warnings])
    assert answer.success, text
    assert 'the scalar reference sent nothing during 8 steps (first: step 10)' in text, text
    cal = answer.calibration
    assert cal.samples_used + cal.samples_rejected == steps - 8, text
    client.destroy_publisher(scalar_pub)
    session.close()


@pytest.mark.ros
@pytest.mark.parametrize('case', list(BAD_STREAMS))
def test_bad_streams_give_a_clear_answer(client, nodes, case):
    mutate, succeeds, words, status_words = BAD_STREAMS[case]
    ns = '/bad_' + re.sub(r'\W+', '_', case)
    proc, session, got = start_and_match(client, nodes, namespace=ns)
    mutate(session)
    run_session(client, session, got, proc=proc)
    wait_for(client, lambda: got['calibration'] or got['status'][-1].state == 'error', 120,
             'the automatic fit', proc)
    answer = get_calibration(client, f'{ns}/calibration_node')
    text = ' | '.join([answer.message, *answer.calibration.warnings])
    assert answer.success is succeeds, text
    assert words in text, text
    if succeeds:
        # Never silently wrong: the steps are all there and the offset is the sensor's.
        cal = answer.calibration
        expected = {'a command of the wrong modulus': 23,
                    'a frame id that changes mid-run': 19}.get(case, session.steps)
        assert cal.samples_used + cal.samples_rejected == expected, text
        assert np.allclose(cal.offset, OFFSET_A, atol=5e-10), (text, list(cal.offset))
    else:
        assert not answer.calibration.parameter_names or not answer.calibration.success
        assert 'Traceback' not in proc.log_tail(50)
    wait_for(client, lambda: status_words in got['status'][-1].message, 30,
             f'{status_words!r} in ~/status', proc)
    session.close()


# -- the publisher as a script (test_load.py) ------------------------------------------------


def _main(argv=None) -> int:
    """Publish synthetic sessions into one or more namespaces at a steady rate; print JSON."""
    parser = argparse.ArgumentParser(description=_main.__doc__)
    parser.add_argument('--namespace', action='append', default=[])
    parser.add_argument('--rate', type=float, default=1000.0, help='readings per second')
    parser.add_argument('--steps', type=int, default=100)
    parser.add_argument('--per-step', type=int, default=50)
    parser.add_argument('--wait', type=float, default=60.0, help='wait for the nodes [s]')
    args = parser.parse_args(argv)
    from magcal_node.cli.ros_graph import client_node, spin_for

    namespaces = args.namespace or ['']
    with client_node('synthetic_publisher') as node:
        sessions = [SyntheticSession(node, ns, steps=args.steps, per_step=args.per_step,
                                     offset=OFFSET_A * (1 + i), seed=i, lazy=True)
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
        spin_for(node, 1.0)
        print(json.dumps({'done': True, 'elapsed_s': time.monotonic() - start,
                          'readings': [s.readings_published for s in sessions],
                          'offsets': [list(s.offset) for s in sessions]}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(_main())
