"""Nothing lost, no one let in: the calibration node under kill -9, a crash while saving, a flood.

The tests publish a synthetic coil session themselves (:class:`SyntheticSession`: coil
announcements and readings of a sensor with known errors, stamped on a grid of their own, so
the outcome does not depend on the machine's speed) to a real calibration node process.

The publisher lives in synthetic_session.py (test_load.py runs it as a script).
"""

from __future__ import annotations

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

from synthetic_session import OFFSET_A, OFFSET_B, status_readings, SyntheticSession
import yaml

REPO = pathlib.Path(__file__).resolve().parents[1]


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


@pytest.mark.ros
def test_free_mode_node_killed_with_sigkill_resumes_its_sample_set(client, nodes, tmp_path):
    from magcal_node.cli.ros_graph import spin_for

    journal = tmp_path / 'calibration_node.journal'
    params = {'steps': 'free', 'field_T': 50e-6, 'journal': str(journal)}
    proc, session, got = start_and_match(
        client, nodes, {'steps': 400, 'per_step': 50, 'turning': True}, **params)
    while not got['status'] or got['status'][-1].samples < 40:
        session.publish(50)
        spin_for(client, 0.02)
        assert not session.done, 'the free-mode node never kept 40 samples'
    # Killed once its status counts every reading published (a loaded machine may take a
    # while): then the journal holds them all.
    wait_for(client, lambda: status_readings(got['status'][-1]) == session.readings_published,
             60, 'every reading published counted', proc)
    before = got['status'][-1]
    os.kill(proc.process.pid, signal.SIGKILL)
    proc.process.wait(timeout=30)
    unwatch(client, got)

    restarted = nodes.calibration_node(tag='_restarted', **params)
    got = watch(client)
    wait_for(client, lambda: got['status'], 60, 'the restarted node', restarted)
    first = got['status'][0]
    assert 'resumed from the journal' in first.message, first.message
    # The journal held every reading the dead node counted, so the same set comes back.
    assert first.samples == before.samples and first.coverage == before.coverage, (
        first.message, before.message)
    assert f'readings {session.readings_published}' in first.message, first.message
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
    # A step counts once the node has journaled a reading past its announcement: commands
    # (reliable, few) arrive ahead of the readings, which a busy node takes later.
    latest = max((r[1] for r in records if r[0] == 'r'), default=float('-inf'))
    return sum(1 for r in records if r[0] == 'c' and r[7] and r[2] < r[3] and r[1] < latest)


@pytest.mark.ros
def test_session_with_a_child_killed_names_it_stops_the_rest_and_keeps_the_journal(tmp_path):
    logs = tmp_path / 'logs'
    journal = logs / 'calibration_node.journal'
    proc = subprocess.Popen(
        [str(REPO / 'magcal'), 'session', '--steps', '400', '--out',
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
    from magcal_node.deploy.correction import Correction
    from magcal_node.ros.conversions import calibration_from_msg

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
                             rng_seed=5)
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
@pytest.mark.serial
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
