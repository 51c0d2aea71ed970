"""``magcal fleet`` end to end on a simulated fleet: local cluster, lost worker, scheduler, rerun.

The fleet (:mod:`magcal_node.fleet.simulate`, seeded) is 5 vehicles x 8 bags whose compasses
drift by a fraction of a sigma per log, vehicle v01 with a 400 nT step in ``b_y`` from its
log 4 on, and 4 corrupted logs. Every good row must be the very object ``magcal fit --json``
prints for that log, every corrupted log a row with the error ``magcal fit`` gives. The Dask
processes listen on 127.0.0.1 only; every wait is bounded.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import time

import pyarrow.parquet as pq
import pytest

from magcal_node.cli import main
from magcal_node.cli.fit import fit_file
from magcal_node.fleet.discover import discover_logs, VehicleRule
from magcal_node.fleet.engine import run_fleet
from magcal_node.fleet.simulate import write_fleet

FIT_OPTIONS = ['--field', '50uT']
VEHICLE = '{vehicle}/*'
#: Bound of a fleet command or of a Dask start-up [s] (a run takes a few seconds).
TIMEOUT_S = 180


@pytest.fixture(scope='module')
def fleet(tmp_path_factory):
    """Write the simulated fleet of 44 logs once for the module."""
    root = tmp_path_factory.mktemp('fleet')
    return root, write_fleet(root / 'logs', vehicles=5, logs=8, corrupted=4, rng_seed=31)


def magcal(*argv: str) -> tuple[int, str, str]:
    """Run ``magcal ARGV`` in this process; return (status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(list(argv))
    return status, out.getvalue(), err.getvalue()


@pytest.fixture(scope='module')
def reference(fleet):
    """Return, for each log, what ``magcal fit LOG --field 50uT --json`` gives."""
    _, sim = fleet
    expected = {}
    for path in [log.path for log in sim.logs] + sim.corrupted:
        status, out, err = magcal('fit', path, *FIT_OPTIONS, '--json')
        if status == 0:
            expected[path] = ('ok', json.loads(out))
            assert json.dumps(expected[path][1], allow_nan=False) + '\n' == out
        else:
            assert out == '' and err.startswith('magcal fit: error: '), err
            expected[path] = ('error', err[len('magcal fit: error: '):].strip())
    return expected


def run_command(*argv: str, timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess:
    """Run ``python -m magcal_node.cli ARGV`` as a process of its own (bounded)."""
    return subprocess.run([sys.executable, '-m', 'magcal_node.cli', *argv],
                          capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, OPENBLAS_NUM_THREADS='1'))


def records_of(out: pathlib.Path) -> dict[str, dict]:
    """Return the stored records of a run's folder by source."""
    records = [json.loads(p.read_text()) for p in sorted((out / 'logs').glob('*.json'))]
    return {r['source']: r for r in records}


def check_rows(out: pathlib.Path, sim, reference) -> None:
    """Assert every log is one row: the fit's object, or the error magcal fit gives."""
    records = records_of(out)
    table = pq.read_table(out / 'fleet.parquet').to_pylist()
    assert sorted(r['source'] for r in table) == sorted(reference)
    assert sorted(records) == sorted(reference)
    for row in table:
        kind, expected = reference[row['source']]
        record = records[row['source']]
        assert row['hash'] == record['hash']
        if kind == 'ok':
            assert record['fit'] == expected  # the magcal fit --json object, every digit
            # and so the very bytes magcal fit --json prints (the reference checks its text)
            assert json.dumps(record['fit'], allow_nan=False) == json.dumps(expected,
                                                                            allow_nan=False)
            assert row['success'] and row['error'] == ''
            for name, value in expected['parameters'].items():
                assert row[name] == value and row[f'{name}_std'] == expected['std'][name]
            assert row['residual_rms_T'] == expected['residual_rms_T']
        else:
            assert record['fit'] is None and not row['success']
            assert row['error'] == expected  # the one line magcal fit says


@pytest.fixture(scope='module')
def local_run(fleet):
    """Run ``magcal fleet`` on two local workers once; return (out folder, process)."""
    root, _ = fleet
    out = root / 'out_local'
    done = run_command('fleet', str(root / 'logs'), '--vehicle', VEHICLE, *FIT_OPTIONS,
                       '--workers', '2', '--out', str(out), '--json')
    return out, done


def test_local_cluster_fits_every_log_as_magcal_fit(fleet, reference, local_run):
    """Two local workers: every good row is magcal fit --json, bad logs rows with the error."""
    root, sim = fleet
    assert len(sim.logs) + len(sim.corrupted) >= 44
    assert sum(1 for kind, _ in reference.values() if kind == 'error') == 4
    # The in-process reference is what the command prints as a process of its own.
    one = sim.logs[5].path
    alone = run_command('fit', one, *FIT_OPTIONS, '--json')
    assert alone.returncode == 0 and json.loads(alone.stdout) == reference[one][1]

    out, done = local_run
    assert done.returncode == 1, done.stderr  # 4 logs not calibrated
    summary = json.loads(done.stdout)
    assert (summary['logs'], summary['fitted'], summary['reused'], summary['failed']) == (
        44, 44, 0, 4)
    check_rows(out, sim, reference)
    # The step: v01's b_y, flagged at the log where it happens, and nothing else.
    flagged = {(c['vehicle'], c['parameter'], c['source']) for c in summary['changes']}
    step_log = next(log.path for log in sim.logs
                    if log.vehicle == sim.step_vehicle and log.index == sim.step_at)
    assert flagged == {(sim.step_vehicle, sim.step_parameter, step_log)}
    change = summary['changes'][0]
    assert change['delta'] == pytest.approx(400e-9, abs=6 * change['combined_std'])
    table = {r['source']: r for r in pq.read_table(out / 'fleet.parquet').to_pylist()}
    assert table[step_log]['changed'].startswith('b_y:')
    assert {r['vehicle'] for r in table.values()} == {f'v0{i}' for i in range(5)}
    page = (out / 'index.html').read_text()
    assert page.index('Flagged changes') < page.index('<h2>Vehicles</h2>')
    assert page.index('<h3>v01') < page.index('<h3>v00')  # the flagged vehicle first
    assert sorted(p.name for p in (out / 'plots').iterdir()) == [
        f'vehicle_v0{i}.png' for i in range(5)]


def test_rerun_with_the_same_out_fits_nothing_again(fleet, reference, local_run):
    """A rerun reuses every record; a run stopped halfway is completed by fitting the rest."""
    root, sim = fleet
    out, _ = local_run
    before = {p.name: p.stat().st_mtime_ns for p in (out / 'logs').iterdir()}
    again = run_command('fleet', str(root / 'logs'), '--vehicle', VEHICLE, *FIT_OPTIONS,
                        '--workers', '2', '--out', str(out), '--json')
    summary = json.loads(again.stdout)
    assert (summary['fitted'], summary['reused']) == (0, 44)
    assert {p.name: p.stat().st_mtime_ns for p in (out / 'logs').iterdir()} == before
    # Stopped halfway: three records missing; the rerun fits exactly those three.
    half = root / 'out_half'
    shutil.copytree(out, half)
    for path in sorted((half / 'logs').iterdir())[:3]:
        path.unlink()
    logs = discover_logs([str(root / 'logs')], VehicleRule(VEHICLE))
    options = fit_options()
    records, stats = run_fleet(logs, options, fit_file, half, timeout_s=TIMEOUT_S,
                               client_factory=lambda: local_client(1))
    assert (stats.fitted, stats.reused) == (3, 41)
    assert {r['source']: r['fit'] for r in records} == {
        s: r['fit'] for s, r in records_of(out).items()}
    assert {s: r['fit'] for s, r in records_of(half).items()} == {
        s: r['fit'] for s, r in records_of(out).items()}


def fit_options() -> dict:
    """Return ``magcal fit``'s options as argparse gives them for ``--field 50uT``."""
    from magcal_node.cli.fleet import fit_actions
    import argparse

    parser = argparse.ArgumentParser()
    actions = fit_actions()
    for action in actions:
        parser._add_action(action)
    args = parser.parse_args(FIT_OPTIONS)
    return {a.dest: getattr(args, a.dest) for a in actions}


@contextlib.contextmanager
def local_client(workers: int):
    """Yield a client of a LocalCluster of ``workers`` processes on 127.0.0.1."""
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      host='127.0.0.1', dashboard_address=None) as cluster:
        with Client(cluster, timeout=TIMEOUT_S) as client:
            client.wait_for_workers(workers, timeout=TIMEOUT_S)
            yield client


def test_a_worker_killed_mid_run_loses_no_log(fleet, reference, tmp_path):
    """SIGKILL one of two workers while it fits: every log still gets its record, once."""
    root, sim = fleet
    logs = discover_logs([str(root / 'logs')], VehicleRule(VEHICLE))
    killed, arrived = {}, []
    with local_client(2) as client:
        pids = client.run(os.getpid)

        def kill_one(record, stats):
            arrived.append(record['hash'])
            if killed or stats.fitted < 3:
                return
            processing = client.processing()
            busy = [w for w, keys in processing.items() if keys and w in pids]
            if not busy:  # between two tasks: try at the next record
                return
            killed.update(worker=busy[0], keys=list(processing[busy[0]]),
                          after=stats.fitted)
            os.kill(pids[busy[0]], signal.SIGKILL)

        records, stats = run_fleet(logs, fit_options(), fit_file, tmp_path / 'out',
                                   client_factory=lambda: contextlib.nullcontext(client),
                                   on_record=kill_one, timeout_s=TIMEOUT_S)
    assert killed and killed['keys'], 'the worker was not killed while fitting'
    assert killed['after'] < len(logs) - 10  # killed with most of the run still to go
    assert stats.fitted == len(logs) == 44 and stats.reused == 0
    assert sorted(arrived) == sorted(log.hash for log in logs)  # each log's record once
    assert sorted(r['source'] for r in records) == sorted(reference)
    stored = records_of(tmp_path / 'out')
    assert len(list((tmp_path / 'out' / 'logs').glob('*.json'))) == len(logs)
    for source, (kind, expected) in reference.items():
        if kind == 'ok':
            assert stored[source]['fit'] == expected
        else:
            assert stored[source]['error'] == expected


def free_port() -> int:
    """Return a TCP port free on 127.0.0.1 now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


@contextlib.contextmanager
def dask_processes(log_dir: pathlib.Path, workers: int = 2):
    """Start ``dask scheduler`` and ``workers`` x ``dask worker`` on 127.0.0.1; yield the address.

    Each is a process of its own, stopped (by its pid) at the end.
    """
    from dask.distributed import Client

    dask = str(pathlib.Path(sys.executable).with_name('dask'))
    port = free_port()
    address = f'tcp://127.0.0.1:{port}'
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1')
    commands = [[dask, 'scheduler', '--host', '127.0.0.1', '--port', str(port),
                 '--no-dashboard']]
    commands += [[dask, 'worker', address, '--host', '127.0.0.1', '--nthreads', '1',
                  '--nworkers', '1', '--no-dashboard', '--name', f'w{i}']
                 for i in range(workers)]
    processes = []
    try:
        for i, command in enumerate(commands):
            log = open(log_dir / f'dask_{i}.log', 'w')
            processes.append(subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                              env=env))
            log.close()
            if i == 0:
                deadline = time.monotonic() + TIMEOUT_S
                while True:  # the workers need the scheduler listening
                    with contextlib.suppress(OSError), socket.create_connection(
                            ('127.0.0.1', port), timeout=1.0):
                        break
                    assert time.monotonic() < deadline, 'dask scheduler did not listen'
                    assert processes[0].poll() is None, 'dask scheduler exited'
                    time.sleep(0.2)
        with Client(address, timeout=TIMEOUT_S) as client:
            client.wait_for_workers(workers, timeout=TIMEOUT_S)
        yield address
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                process.terminate()
        for process in reversed(processes):
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=30)


def test_a_scheduler_and_two_workers_give_the_same_table(fleet, reference, local_run,
                                                         tmp_path):
    """Against ``dask scheduler`` and two ``dask worker`` processes: the same table."""
    root, sim = fleet
    local, _ = local_run
    out = tmp_path / 'out'
    with dask_processes(tmp_path) as address:
        done = run_command('fleet', str(root / 'logs'), '--vehicle', VEHICLE, *FIT_OPTIONS,
                           '--scheduler', address, '--out', str(out), '--json')
    summary = json.loads(done.stdout)
    assert (summary['fitted'], summary['failed']) == (44, 4), done.stderr
    check_rows(out, sim, reference)
    assert pq.read_table(out / 'fleet.parquet').equals(pq.read_table(local / 'fleet.parquet'))
    assert (out / 'fleet.csv').read_bytes() == (local / 'fleet.csv').read_bytes()
    assert (out / 'changes.csv').read_bytes() == (local / 'changes.csv').read_bytes()


def test_a_log_that_kills_every_worker_is_a_row_and_is_tried_again(fleet, tmp_path):
    """A log whose worker dies at every try: a row 'task failed: KilledWorker', not stored."""
    import dask
    from fleet_poison import fit_or_die

    root, sim = fleet
    poison = tmp_path / 'v09' / 'poison_000'
    shutil.copytree(sim.logs[0].path, poison)
    (tmp_path / 'v09' / 'poison_000' / 'metadata.yaml').write_text(
        (poison / 'metadata.yaml').read_text() + '\n# another hash\n')
    sources = [log.path for log in sim.logs[:4]] + [str(poison)]
    logs = discover_logs(sources)
    with dask.config.set({'distributed.scheduler.allowed-failures': 1}):
        records, stats = run_fleet(logs, fit_options(), fit_or_die, tmp_path / 'out',
                                   client_factory=lambda: local_client(2),
                                   timeout_s=TIMEOUT_S)
    by_source = {r['source']: r for r in records}
    assert stats.fitted == 5 and stats.failed == 1
    error = by_source[str(poison)]['error']
    assert error.startswith('task failed: KilledWorker: ') and 'magcal-fit-' in error, error
    assert '\n' not in error
    assert all(by_source[log.path]['success'] for log in sim.logs[:4])
    stored = records_of(tmp_path / 'out')
    assert sorted(stored) == sorted(log.path for log in sim.logs[:4])  # the poison is not
    # A rerun reuses the four and tries the poisoned log again (here with the real fit).
    records, stats = run_fleet(logs, fit_options(), fit_file, tmp_path / 'out',
                               client_factory=lambda: local_client(1), timeout_s=TIMEOUT_S)
    assert (stats.fitted, stats.reused, stats.failed) == (1, 4, 0)


def test_a_run_past_its_timeout_is_one_error_and_keeps_what_arrived(fleet, tmp_path):
    """timeout_s bounds the wait: a FleetError naming the logs missing; a rerun fits them."""
    from magcal_node.fleet.discover import FleetError

    root, sim = fleet
    logs = discover_logs([log.path for log in sim.logs[:6]])
    with pytest.raises(FleetError, match=r'logs not fitted within 0.001 s'):
        run_fleet(logs, fit_options(), fit_file, tmp_path / 'out', timeout_s=0.001,
                  client_factory=lambda: local_client(1))
    kept = len(records_of(tmp_path / 'out'))
    _, stats = run_fleet(logs, fit_options(), fit_file, tmp_path / 'out',
                         timeout_s=TIMEOUT_S, client_factory=lambda: local_client(1))
    assert (stats.reused, stats.fitted) == (kept, 6 - kept)
