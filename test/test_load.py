"""Load: the calibration node at 1 kHz (a minute; ten in the soak run), three sensors at once.

The synthetic publisher (synthetic_session.py run as a script) is a separate process, so the
test's own client measures the service as any other client would. What is asserted is
behaviour: every message accounted for in the node's counts, memory that does not grow with
the readings, service answers within the issue's 100 ms. (Speed lives in the benchmark.)
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest

from synthetic_session import status_readings

#: Every test here runs nodes on the graph.
pytestmark = pytest.mark.ros

HERE = pathlib.Path(__file__).resolve().parent

#: 1 kHz, 50 readings per step. `make test` runs one minute (1 200 steps); the soak run
#: (marker slow, `make soak`, CI) ten minutes (12 000 steps). MAGCAL_LOAD_SECONDS sets the
#: soak run's length for a look on a workstation.
RATE_HZ, PER_STEP = 1000.0, 50
SHORT_S = 60.0
SOAK_S = float(os.environ.get('MAGCAL_LOAD_SECONDS', '600'))
#: RSS the node may gain from minute 1 to the end [MB]. What it keeps per step (one sample and
#: two announcements, ~1 kB) is 12 MB for 12 000 steps; a leak per reading (600 000 of them)
#: of even 50 bytes would be 30 MB more.
RSS_GROWTH_BOUND_MB = 24.0
#: ~/get_calibration (refit=false) must answer within this [s], every call (the issue's bound).
LATENCY_BOUND_S = 0.1
#: ... allowing this fraction of calls above it, for a scheduler hiccup on a loaded CI machine.
LATENCY_SLACK_FRACTION = 0.01


def rss_mb(pid: int) -> float:
    """Return the resident set size of process ``pid`` [MB]."""
    for line in pathlib.Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    raise AssertionError(f'no VmRSS for {pid}')


#: The node's parameters per mode: coil steps, or free mode (every reading into the bounded
#: sample set, a constant modulus as the reference; the field turns smoothly over the sphere).
MODES = {'coil': {'method': 'vector'}, 'free': {'steps': 'free', 'field_T': 50e-6}}


def start_node(tmp_path, namespace='', mode='coil'):
    from magcal_node.cli.ros_graph import NodeProcess, ros_args

    return NodeProcess(f'{namespace.strip("/")}_calibration_node', 'magcal_node',
                       'calibration_node',
                       ros_args('calibration_node', namespace, {
                           'reliable_input': True, **MODES[mode],
                           'journal': str(tmp_path / f'{namespace.strip("/")}node.journal')}),
                       tmp_path / 'logs', env=dict(os.environ))


def start_publisher(namespaces, rate, steps, turning=False):
    args = [sys.executable, str(HERE / 'synthetic_session.py'), '--rate', str(rate), '--steps',
            str(steps), '--per-step', str(PER_STEP)] + (['--turning'] if turning else [])
    for ns in namespaces:
        args += ['--namespace', ns]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def watch_status(node, names):
    from magcal_msgs.msg import CalibrationStatus

    latest = {}
    for name in names:
        node.create_subscription(CalibrationStatus, f'{name}/status',
                                 lambda msg, name=name: latest.__setitem__(name, msg), 10)
    return latest


def spin_until(node, predicate, timeout, what, procs=()):
    from magcal_node.cli.ros_graph import spin_for

    end = time.monotonic() + timeout
    while not predicate():
        for proc in procs:
            code = proc.poll() if hasattr(proc, 'poll') else proc.exited()
            assert code is None, f'{what}: a process exited with {code}'
        assert time.monotonic() < end, f'timed out waiting for {what}'
        spin_for(node, 0.1)


def finish(publisher):
    out, err = publisher.communicate(timeout=120)
    assert publisher.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


#: Held to a latency bound: run alone (marker serial).
@pytest.mark.serial
@pytest.mark.parametrize('mode, duration_s', [
    pytest.param('coil', SHORT_S, id='one_minute'),
    pytest.param('coil', SOAK_S, id='soak', marks=pytest.mark.slow),
    pytest.param('free', SOAK_S, id='free_soak', marks=pytest.mark.slow)])
def test_one_kilohertz_memory_flat_nothing_lost_service_prompt(tmp_path, mode, duration_s):
    import rclpy

    from magcal_msgs.srv import GetCalibration

    from magcal_node.cli.ros_graph import client_node

    steps = int(RATE_HZ * duration_s / PER_STEP)
    node_proc = start_node(tmp_path, mode=mode)
    publisher = start_publisher([''], RATE_HZ, steps, turning=mode == 'free')
    try:
        with client_node('load_test') as node:
            latest = watch_status(node, ['/calibration_node'])
            client = node.create_client(GetCalibration, '/calibration_node/get_calibration')
            spin_until(node, lambda: client.service_is_ready() and latest, 60, 'the node',
                       [node_proc])

            def call(refit):
                start = time.monotonic()
                future = client.call_async(GetCalibration.Request(refit=refit))
                while not future.done():
                    rclpy.spin_once(node, timeout_sec=0.01)
                    assert time.monotonic() - start < 120, 'no answer'
                return time.monotonic() - start, future.result()

            # The turning field of the free mode needs about 15 s to show every coefficient.
            first_steps = 100 if mode == 'coil' else 300
            spin_until(node, lambda: status_readings(latest['/calibration_node']) >= (
                first_steps * PER_STEP), 120, 'the first steps', [node_proc, publisher])
            _, first = call(True)
            assert first.success, first.message
            rss, latencies = {}, []
            start = time.monotonic()
            next_call = start
            while publisher.poll() is None:
                assert node_proc.exited() is None, node_proc.log_tail(20)
                elapsed = time.monotonic() - start
                for mark, at in (('start', min(60.0, 0.1 * duration_s)),
                                 ('middle', duration_s / 2),
                                 ('end', duration_s - min(30.0, 0.1 * duration_s))):
                    if mark not in rss and elapsed >= at:
                        rss[mark] = rss_mb(node_proc.process.pid)
                if time.monotonic() >= next_call:
                    latency, answer = call(False)
                    assert answer.success, answer.message
                    latencies.append(latency)
                    next_call += 1.0
                rclpy.spin_once(node, timeout_sec=0.05)
                assert elapsed < 3 * duration_s, 'the publisher never finished'
            done = finish(publisher)
            published = done['readings'][0]
            try:
                spin_until(node, lambda: status_readings(latest['/calibration_node']) >= (
                    published), 300, 'every reading counted', [node_proc])
            finally:
                final = latest['/calibration_node']
                print('load: last status:', final.message, flush=True)
    finally:
        if publisher.poll() is None:
            publisher.kill()
            publisher.communicate()
        node_proc.stop()
    latencies = np.array(latencies)
    report = {'published': published, 'counted': status_readings(final),
              'publisher_elapsed_s': round(done['elapsed_s'], 1),
              'rss_mb': {k: round(v, 1) for k, v in rss.items()},
              'calls': len(latencies),
              'latency_ms': {'median': round(1e3 * float(np.median(latencies)), 2),
                             'p99': round(1e3 * float(np.percentile(latencies, 99)), 2),
                             'max': round(1e3 * float(latencies.max()), 2)}}
    print('load:', json.dumps(report))
    (tmp_path / 'load.json').write_text(json.dumps(report))
    # Nothing lost: every reading published is counted once (the session is one sequence).
    assert status_readings(final) == published == steps * PER_STEP + 1, report
    if mode == 'coil':
        assert final.steps_seen == steps, report
    else:
        # the bounded set: what it keeps does not grow with the readings
        assert 0 < final.samples <= 800 and final.coverage > 0.5, report
    # Memory flat.
    assert set(rss) == {'start', 'middle', 'end'}, report
    assert rss['end'] - rss['start'] < RSS_GROWTH_BOUND_MB, report
    # Service prompt throughout.
    assert len(latencies) >= duration_s / 2, report
    slow = int(np.count_nonzero(latencies > LATENCY_BOUND_S))
    assert slow <= LATENCY_SLACK_FRACTION * len(latencies), report
    assert latencies.max() < 1.0, report


#: Not serial: nothing here is timed. Every reading is reliable, in histories deeper than a
#: node's share (1e5 against 18 000), so a busy machine only makes the run longer, and every
#: reading must still be counted.
@pytest.mark.parametrize('sensors, rate, seconds', [(3, 300.0, 60.0)])
def test_three_sensors_at_once_on_one_domain(tmp_path, sensors, rate, seconds):
    from magcal_node.cli.ros_graph import call_service, client_node

    from magcal_msgs.srv import GetCalibration

    namespaces = [f'/sensor_{i}' for i in range(sensors)]
    names = [f'{ns}/calibration_node' for ns in namespaces]
    procs = [start_node(tmp_path, ns) for ns in namespaces]
    steps = int(rate * seconds / PER_STEP)
    publisher = start_publisher(namespaces, rate, steps)
    try:
        with client_node('load_test_3') as node:
            latest = watch_status(node, names)
            done = None
            spin_until(node, lambda: publisher.poll() is not None, 10 * seconds + 120,
                       'the publisher', procs)
            done = finish(publisher)
            spin_until(node, lambda: all(
                name in latest and status_readings(latest[name]) >= count
                for name, count in zip(names, done['readings'])), 300, 'every reading', procs)
            answers = [call_service(node, GetCalibration, f'{name}/get_calibration',
                                    GetCalibration.Request(refit=False), timeout=120)
                       for name in names]
    finally:
        if publisher.poll() is None:
            publisher.kill()
            publisher.communicate()
        for proc in procs:
            proc.stop()
    for name, count, offset, answer in zip(names, done['readings'], done['offsets'], answers):
        assert status_readings(latest[name]) == count == steps * PER_STEP + 1, name
        assert answer.success, (name, answer.message)
        cal = answer.calibration
        assert cal.samples_used + cal.samples_rejected == steps, name
        # Each node calibrated its own sensor: the offsets differ by sensor.
        assert np.allclose(cal.offset, offset, atol=5e-10), (name, list(cal.offset), offset)
