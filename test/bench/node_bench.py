"""Section 5: the calibration node's ingestion, loss at 1 kHz, service latency, bags, session.

Every run here is its own set of processes on a ROS domain of the benchmark's own (the session
on another), locked and checked free as the tests' are (test/ros_domains.py), localhost
discovery only, stopped before the next starts. The publisher
(:mod:`.ros_peers.flood_publisher`) is a separate process with a reliable KEEP_ALL writer;
the receivers have a reliable KEEP_LAST reader of depth 1e5 (the node's ``reliable_input``).

* ingestion: 10^5 readings in 100 coil steps, published flat out, into (a) a bare rclpy
  subscriber that only counts (:mod:`.ros_peers.bare_subscriber`), run before and after (b)
  the calibration node; the node is compared with the mean of the two bare runs. Rate of
  the bare subscriber: messages between its first and last arrival over that time; of the
  node: readings it accounted for (``~/status`` ``samples`` +
  ``samples_rejected``, published every 0.5 s) between its first status with readings and the
  first with all of them, over the status stamps' interval.
* loss: 60 000 readings paced at 1 kHz (60 s, 60 steps), counted by the node's status.
* latency of ``~/get_calibration`` with the 10^5 readings accumulated (refit and cached),
  median and p99 of 50 calls through one client, idle.
* offline bag read + fit (``ingest.sources.load_bag`` + ``fit``) of a synthetic 10^5-reading bag.
* the wall time of the default ``./magcal session``.
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any, Optional

import ros_domains  # test/ is on the path (run_benchmarks.py)

from . import common

#: The reservations of this run's domains, by use ('node', 'session'): held until it exits.
_RESERVED: dict[str, ros_domains.Reservation] = {}


def _domain(use: str) -> int:
    """Return the ROS domain of ``use`` ('node' or 'session'), reserved on first use."""
    if use not in _RESERVED:
        _RESERVED[use] = ros_domains.reserve()
    return _RESERVED[use].domain


PEERS = pathlib.Path(__file__).resolve().parent / 'ros_peers'
NODE = 'calibration_node'
#: Timed ``~/get_calibration`` calls of each kind (refit, cached), after one warm-up call.
LATENCY_CALLS = 50


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def _publisher(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(PEERS / 'flood_publisher.py'), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(_domain('node')), start_new_session=True)


def _finish(proc: subprocess.Popen, timeout: float) -> dict[str, Any]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _kill(proc)
        out, err = proc.communicate()
    lines = [line for line in (out or '').splitlines() if line.startswith('{')]
    if not lines:
        return {'error': f'no report (exit {proc.returncode}): {(err or "")[-500:]}'}
    return json.loads(lines[-1])


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, 2)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, 9)
            proc.wait()


#: A receiver's rate is a measurement of the receiver only when its publisher ran at least
#: this many times faster (else the run measured the publisher, or DDS flow control).
PUBLISHER_MARGIN = 1.5


def publisher_limited(pub_report: dict[str, Any], rate: float) -> bool:
    """Return whether a receiver's ``rate`` [msg/s] may be its publisher's, not its own."""
    return not pub_report.get('publish_rate', 0.0) >= PUBLISHER_MARGIN * rate


#: How long [s] a bare subscriber may take over its readings: at the 308 msg/s of the run of
#: 16 Dec 2026, 10^5 readings take 325 s, and its old 300 s cut two runs short.
BARE_TIMEOUT_S = 900.0


def bare_subscriber(count: int, executor: str = 'single') -> dict[str, Any]:
    """Measure the bare subscriber's ingestion of ``count`` readings published flat out."""
    sub = subprocess.Popen([sys.executable, str(PEERS / 'bare_subscriber.py'),
                            '--count', str(count + 1), '--executor', executor,
                            '--timeout', str(BARE_TIMEOUT_S)],
                           stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env=_env(_domain('node')),
                           start_new_session=True)
    pub = _publisher(['--count', str(count), '--steps', '100'])
    try:
        pub_report = _finish(pub, 600)
        sub_report = _finish(sub, BARE_TIMEOUT_S + 30.0)
    finally:
        _kill(pub)
        _kill(sub)
    out: dict[str, Any] = {'publisher': pub_report, 'subscriber': sub_report,
                           'executor': executor}
    if 'received' in sub_report and sub_report['received'] > 1:
        span = sub_report['last_wall'] - sub_report['first_wall']
        out['received'] = sub_report['received']
        out['rate'] = (sub_report['received'] - 1) / span
        out['publisher_limited'] = publisher_limited(pub_report, out['rate'])
        if 'start_wall' in pub_report:
            out['end_to_end_rate'] = sub_report['received'] / (
                sub_report['last_wall'] - pub_report['start_wall'])
    return out


class _Client:
    """The benchmark's rclpy node: watches the node's status and calls its service."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from magcal_msgs.msg import CalibrationStatus

        os.environ.update(_env(_domain('node')))
        self.rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node('bench_client')
        self.status: list[tuple[float, int, int]] = []
        self.messages: list[tuple[float, str]] = []
        self._service_client = None
        self.node.create_subscription(
            CalibrationStatus, f'/{NODE}/status', self._on_status,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def _on_status(self, msg) -> None:
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.status.append((stamp, int(msg.samples), int(msg.samples_rejected)))
        self.messages.append((stamp, msg.message))

    def accounted(self) -> int:
        """Return the readings the node accounted for (used + rejected) in its last status."""
        return self.status[-1][1] + self.status[-1][2] if self.status else 0

    def spin(self, seconds: float) -> None:
        """Process callbacks for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.05)

    def wait_service(self, timeout: float = 30.0) -> None:
        """Wait for the node's get_calibration service."""
        from magcal_msgs.srv import GetCalibration
        client = self.node.create_client(GetCalibration, f'/{NODE}/get_calibration')
        end = time.monotonic() + timeout
        while not client.wait_for_service(timeout_sec=0.2):
            if time.monotonic() > end:
                raise RuntimeError('calibration node did not come up')
        self.node.destroy_client(client)

    def get_calibration(self, refit: bool) -> tuple[float, bool, str]:
        """Call ``~/get_calibration``; return (seconds, success, message).

        One client serves every call, as a user who polls keeps one: a client made for each
        call would time DDS discovery, not the node (rmw_fastrtps holds the answer up to
        100 ms until the new client's response reader is matched, and an answer that comes
        back at once, as a cached one does, is the one that waits).
        """
        from magcal_msgs.srv import GetCalibration
        if self._service_client is None:
            self._service_client = self.node.create_client(
                GetCalibration, f'/{NODE}/get_calibration')
        client = self._service_client
        client.wait_for_service(timeout_sec=10.0)
        t0 = time.perf_counter()
        future = client.call_async(GetCalibration.Request(refit=refit))
        while not future.done():
            self.rclpy.spin_once(self.node, timeout_sec=0.001)
        elapsed = time.perf_counter() - t0
        response = future.result()
        return elapsed, bool(response.success), response.message

    def forget_service(self) -> None:
        """Drop the service client (the node it talks to is stopping)."""
        if self._service_client is not None:
            self.node.destroy_client(self._service_client)
            self._service_client = None

    def close(self) -> None:
        """Shut the client down."""
        self.node.destroy_node()
        self.rclpy.try_shutdown()


@contextlib.contextmanager
def _node_process(log_dir: pathlib.Path):
    from magcal_node.cli.ros_graph import NodeProcess, ros_args

    proc = NodeProcess(NODE, 'magcal_node', 'calibration_node',
                       ros_args(NODE, params={'reliable_input': True, 'autofit': False,
                                              'output_dir': str(log_dir)}),
                       log_dir, env=_env(_domain('node')))
    try:
        yield proc
    finally:
        proc.stop()


def _drive(client: _Client, pub: subprocess.Popen, count: int,
           timeout: float) -> tuple[dict[str, Any], Optional[float]]:
    """Spin until the node accounted for ``count`` readings (or stalls); return the report."""
    end = time.monotonic() + timeout
    last_change, last_value = time.monotonic(), -1
    while time.monotonic() < end:
        client.spin(0.2)
        value = client.accounted()
        if value != last_value:
            last_change, last_value = time.monotonic(), value
        if value >= count:
            break
        if pub.poll() is not None and time.monotonic() - last_change > 30.0:
            break
    report = _finish(pub, 60)
    client.spin(1.0)
    return report, None


def _p99(times: list[float]) -> float:
    """Return the 99th percentile of ``times`` (nearest rank)."""
    ordered = sorted(times)
    return ordered[min(len(ordered) - 1, round(0.99 * (len(ordered) - 1)))]


def _status_rate(status: list[tuple[float, int, int]], count: int) -> dict[str, Any]:
    points = [(t, u + r) for t, u, r in status]
    started = [p for p in points if p[1] > 0]
    done = [p for p in points if p[1] >= count]
    if not started or not done or done[0][0] <= started[0][0]:
        return {}
    (t_a, n_a), (t_b, n_b) = started[0], done[0]
    return {'rate': (n_b - n_a) / (t_b - t_a), 'done_wall': t_b}


def node_ingestion(client: _Client, count: int, log_dir: pathlib.Path) -> dict[str, Any]:
    """Node ingestion of ``count`` readings, then the service latency with them accumulated."""
    out: dict[str, Any] = {}
    with _node_process(log_dir / 'throughput') as proc:
        client.wait_service()
        client.status.clear()
        pub = _publisher(['--count', str(count), '--steps', '100', '--commands'])
        try:
            report, _ = _drive(client, pub, count, 600)
        finally:
            _kill(pub)
        rate = _status_rate(client.status, count)
        out['ingestion'] = {'publisher': report, 'accounted': client.accounted(),
                            'expected': count, **rate}
        if 'rate' in rate:
            out['ingestion']['publisher_limited'] = publisher_limited(report, rate['rate'])
        if 'done_wall' in rate and 'start_wall' in report:
            out['ingestion']['end_to_end_rate'] = count / (rate['done_wall']
                                                           - report['start_wall'])
        latencies = {}
        for refit in (True, False):
            client.get_calibration(refit)                      # warm-up
            times, ok, message = [], True, ''
            for _ in range(LATENCY_CALLS):
                elapsed, success, message = client.get_calibration(refit)
                times.append(elapsed)
                ok = ok and success
            latencies['refit' if refit else 'cached'] = {
                'median_s': statistics.median(times), 'p99_s': _p99(times), 'times_s': times,
                'calls': len(times), 'success': ok, 'message': message}
        client.forget_service()
        out['latency'] = {'accumulated_readings': client.accounted(), **latencies}
        if proc.exited() is not None:
            out['node_exit'] = proc.log_tail()
    return out


def node_loss(client: _Client, loss_seconds: float, log_dir: pathlib.Path) -> dict[str, Any]:
    """Count the readings a fresh node loses at 1 kHz for ``loss_seconds``."""
    per_step = 1000
    n_loss = int(loss_seconds * 1000)
    with _node_process(log_dir / 'loss'):
        client.wait_service()
        client.status.clear()
        pub = _publisher(['--count', str(n_loss), '--steps', str(n_loss // per_step),
                          '--rate', '1000', '--commands'])
        try:
            report, _ = _drive(client, pub, n_loss, loss_seconds + 300)
        finally:
            _kill(pub)
        accounted = client.accounted()
    return {'published': n_loss, 'accounted': accounted, 'lost': n_loss - accounted,
            'publisher': report, 'rate_hz': 1000, 'seconds': loss_seconds}


def _free_readings(client: _Client) -> int:
    """Return the readings a free-mode node counted in its last status ('readings N,')."""
    import re
    for _, message in reversed(client.messages):
        found = re.search(r'free mode: readings (\d+),', message)
        if found:
            return int(found.group(1))
    return 0


def free_loss(client: _Client, seconds: float, log_dir: pathlib.Path) -> dict[str, Any]:
    """Count the readings a free-mode node loses at 1 kHz for ``seconds`` (a turning sensor)."""
    from magcal_node.cli.ros_graph import NodeProcess, ros_args

    count = int(seconds * 1000)
    proc = NodeProcess(NODE, 'magcal_node', 'calibration_node',
                       ros_args(NODE, params={'reliable_input': True, 'steps': 'free',
                                              'field_T': 50e-6, 'output_dir': str(log_dir)}),
                       log_dir / 'free', env=_env(_domain('node')))
    try:
        client.wait_service()
        client.messages.clear()
        pub = _publisher(['--count', str(count), '--steps', '1', '--rate', '1000',
                          '--turning'])
        try:
            report = _finish(pub, seconds + 300)
            end = time.monotonic() + 60.0
            while _free_readings(client) < count + 1 and time.monotonic() < end:
                client.spin(0.5)
        finally:
            _kill(pub)
        counted = _free_readings(client)
        elapsed, success, message = client.get_calibration(True)
        client.forget_service()
    finally:
        proc.stop()
    return {'published': count + 1, 'counted': counted, 'lost': count + 1 - counted,
            'publisher': report, 'rate_hz': 1000, 'seconds': seconds,
            'fit_s': elapsed, 'fit_success': success, 'fit_message': message}


def free_fit_times(quick: bool = False) -> list[dict[str, Any]]:
    """Fit time of the free-mode sample set against the samples kept (``bands``, in process).

    Each set is filled by a sensor turned through every direction at 1 kHz (with offsets and
    20 nT noise), then fitted as the node does (``scalar`` against the 50 uT modulus).
    """
    import numpy as np

    from magcal_node.calibration import fit
    from magcal_node.calibration.inputs.sample_set import SampleSet

    rng = np.random.default_rng(5)
    n = 120_000
    t = np.arange(n) * 1e-3
    phase, tilt = 2 * np.pi * t / 30.0, np.pi * (0.5 + 0.48 * np.sin(2 * np.pi * t / 7.3))
    field = 50e-6 * np.column_stack([np.sin(tilt) * np.cos(phase),
                                     np.sin(tilt) * np.sin(phase), np.cos(tilt)])
    raw = field + np.array([2e-6, -1e-6, 0.5e-6]) + 20e-9 * rng.standard_normal(field.shape)
    rows = []
    for bands in ((5, 20) if quick else (5, 10, 20, 40)):
        samples = SampleSet(bands=bands)
        samples.add_batch(raw, t)
        data = samples.to_calibration_data()
        median, _, result = common.median_time(
            lambda: fit(data, method='scalar', field=50e-6), repeats=5)
        rows.append({'bands': bands, 'capacity': samples.capacity, 'kept': len(samples),
                     'fit_median_s': median, 'success': bool(result.success)})
    return rows


def bag_rate(workdir: pathlib.Path, quick: bool) -> dict[str, Any]:
    """Offline read + fit of a synthetic 10^5-reading bag (ingest.sources.load_bag + fit)."""
    try:
        from magcal_node.calibration import fit
        from magcal_node.ingest import sources
    except ImportError as err:
        return {'available': False, 'reason': f'ingest.sources not importable: {err}'}
    make_bags = common._load('bench_make_bags', common.REPO_ROOT / 'bags' / 'make_bags.py')
    path = workdir / 'bench_session'
    steps = 20 if quick else 100
    info = make_bags.write_synthetic_session(path, steps=steps, rate=1000.0, settle=0.2,
                                             dwell=0.8)
    readings = sum(info['counts'].values())

    def read_and_fit():
        return fit(sources.load_bag(path))
    median, times, result = common.median_time(read_and_fit, repeats=3)
    read_median, _, _ = common.median_time(lambda: sources.load_bag(path), repeats=3)
    return {'available': True, 'readings': readings, 'messages': info['messages'],
            'median_s': median, 'read_median_s': read_median,
            'readings_per_s': readings / median, 'messages_per_s': info['messages'] / median,
            'success': result.success}


def session_time(workdir: pathlib.Path, options: tuple[str, ...] = ()) -> dict[str, Any]:
    """Wall time of the default ``./magcal session`` (one run: it takes about a minute).

    ``options`` are added to the command (``('--scenario', 'drone')``: the drone's).
    """
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    domain = _domain('session')
    name = '-'.join(o.lstrip('-') for o in options) or 'default'
    proc = subprocess.run([str(common.REPO_ROOT / 'magcal'), 'session', *options,
                           '--domain-id', str(domain),
                           '--out', str(workdir / f'calibration-{name}.yaml'),
                           '--log-dir', str(workdir / f'session-logs-{name}'), '--json'],
                          capture_output=True, text=True, env=_env(domain),
                          timeout=900, cwd=workdir)
    elapsed = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # CPU of the CLI and every node it started and waited for (user + system)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    out: dict[str, Any] = {'wall_s': elapsed, 'cpu_s': cpu, 'exit': proc.returncode}
    try:
        result = json.loads(proc.stdout)
        out['success'] = result.get('success')
        out['residual_rms_T'] = result.get('residual_rms_T')
        out['noise_floor_T'] = result.get('noise_floor_T')
    except json.JSONDecodeError:
        out['stderr_tail'] = proc.stderr[-500:]
    return out


def run(quick: bool = False) -> dict[str, Any]:
    """Run all of section 5."""
    count = 20_000 if quick else 100_000
    loss_seconds = 10.0 if quick else 60.0
    with tempfile.TemporaryDirectory(prefix='magcal-bench-') as tmp:
        work = pathlib.Path(tmp)
        client = _Client()
        try:
            # bare, node, bare: the node's rate is compared with the mean of the bare runs
            # measured before and after it (the machine's load drifts)
            print('  node: bare subscriber (before)', flush=True)
            bare = bare_subscriber(count)
            print(f"    bare rate {bare.get('rate', 0):.0f}/s", flush=True)
            print('  node: calibration node ingestion and latency', flush=True)
            node = node_ingestion(client, count, work)
            ing = node.get('ingestion', {})
            print(f"    node rate {ing.get('rate', 0):.0f}/s", flush=True)
            print('  node: bare subscriber (after)', flush=True)
            bare_after = bare_subscriber(count)
            print(f"    bare rate {bare_after.get('rate', 0):.0f}/s", flush=True)
            print('  node: bare subscriber on the events executor (diagnostic)', flush=True)
            bare_events = bare_subscriber(count, executor='events')
            print(f"    bare (events) rate {bare_events.get('rate', 0):.0f}/s", flush=True)
            print('  node: loss at 1 kHz', flush=True)
            loss = node_loss(client, loss_seconds, work)
            print(f"    lost {loss['lost']} of {loss['published']}", flush=True)
            print('  node: free mode at 1 kHz', flush=True)
            free = free_loss(client, loss_seconds, work)
            print(f"    free mode lost {free['lost']} of {free['published']}", flush=True)
        finally:
            client.close()
        out = {'bare': bare, 'bare_after': bare_after, 'bare_events': bare_events, **node,
               'loss': loss, 'free_loss': free}
        out['free_fit'] = free_fit_times(quick)
        out['publisher_limited'] = any(
            entry.get('publisher_limited', True) for entry in (bare, bare_after, ing))
        rates = [b['rate'] for b in (bare, bare_after) if 'rate' in b]
        if rates and 'rate' in ing:
            out['bare_mean_rate'] = statistics.mean(rates)
            out['ingestion_ratio'] = ing['rate'] / out['bare_mean_rate']
        print('  node: bag read + fit', flush=True)
        out['bag'] = bag_rate(work, quick)
        print('  node: ./magcal session', flush=True)
        out['session'] = session_time(work)
    return out


def run_sessions(quick: bool = False) -> dict[str, Any]:
    """Wall time of the drone and the orbit scenarios' sessions (one run each)."""
    del quick  # one run of each either way: a session is its own length
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix='magcal-bench-sessions-') as tmp:
        work = pathlib.Path(tmp)
        print('  sessions: ./magcal session --scenario drone', flush=True)
        out['drone_session'] = session_time(work, ('--scenario', 'drone'))
        print('  sessions: ./magcal session --scenario orbit (a day at 1 Hz)', flush=True)
        out['orbit_session'] = session_time(work, ('--scenario', 'orbit'))
    return out


def run_small(quick: bool = False) -> dict[str, Any]:
    """Diagnose the ingestion ratio: 2e4 readings, 200 and 1000 per step, against bare.

    Tells a backlog that grows with the number of messages in flight apart from a cost that
    grows with the readings held per coil step.
    """
    count = 20_000
    out: dict[str, Any] = {'count': count}
    with tempfile.TemporaryDirectory(prefix='magcal-bench-') as tmp:
        work = pathlib.Path(tmp)
        client = _Client()
        try:
            out['bare'] = bare_subscriber(count)
            for steps in (100, 20):
                with _node_process(work / f'small-{steps}'):
                    client.wait_service()
                    client.status.clear()
                    pub = _publisher(['--count', str(count), '--steps', str(steps),
                                      '--commands'])
                    try:
                        report, _ = _drive(client, pub, count, 300)
                    finally:
                        _kill(pub)
                    rate = _status_rate(client.status, count)
                    out[f'node_{steps}_steps'] = {'publisher': report, 'per_step': count // steps,
                                                  'accounted': client.accounted(), **rate}
            out['bare_after'] = bare_subscriber(count)
        finally:
            client.close()
    rates = [b['rate'] for b in (out['bare'], out['bare_after']) if 'rate' in b]
    if rates:
        out['bare_mean_rate'] = statistics.mean(rates)
    for steps in (100, 20):
        entry = out[f'node_{steps}_steps']
        if rates and 'rate' in entry:
            entry['ratio'] = entry['rate'] / out['bare_mean_rate']
        print(f"  node small: {count // steps} per step: {entry.get('rate', 0):.0f}/s, ratio "
              f"{entry.get('ratio', float('nan')):.2f}", flush=True)
    return out
