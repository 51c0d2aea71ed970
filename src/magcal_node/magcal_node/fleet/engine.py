"""Run a fleet's tasks on ``dask.distributed`` and keep each log's record as it arrives.

Without a scheduler address a :class:`~dask.distributed.LocalCluster` of processes (one
thread each, one per core or ``workers``) runs on 127.0.0.1 for the run and is shut down
after it; with one, the run is a client of that scheduler. Each log is one task
(``client.submit`` keyed by the log's content hash and the fit options, ``retries``); the
scheduler moves the tasks of a worker that is lost to the others, so no log is lost. Results
come back ``as_completed`` and each is written to ``OUT/logs/<hash>.json`` at once, so a run
stopped halfway keeps what it fitted and a rerun with the same ``OUT`` fits only the rest (a
log whose task itself failed, e.g. on workers that kept dying, is a row but is not stored:
the rerun tries it again). A task that Dask gives up on because its workers died
(``KilledWorker``) is submitted once more on a key of its own first: it may only have shared
those workers with a log that kills its worker.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Optional, Sequence

from ..calibration.files.atomic_file import write_text_atomic
from .discover import FleetError, Log
from .tasks import fit_log, FitFunction, one_line, options_key, RECORD_VERSION

#: Seconds to wait for a scheduler to answer, and for a LocalCluster's workers to start.
CONNECT_TIMEOUT_S = 30.0
#: How many times a task that raised is run again (a lost worker's task is moved anyway).
DEFAULT_RETRIES = 2


@dataclasses.dataclass
class RunStats:
    """Counts and times of a fleet run: logs, fitted now, reused from OUT, failed."""

    logs: int = 0
    fitted: int = 0
    reused: int = 0
    failed: int = 0
    elapsed_s: float = 0.0

    @property
    def done(self) -> int:
        """Return the logs with a record (fitted now or reused)."""
        return self.fitted + self.reused

    @property
    def logs_per_s(self) -> float:
        """Return the logs fitted per second of this run (0 when none were fitted)."""
        return self.fitted / self.elapsed_s if self.elapsed_s > 0 else 0.0


class ResultStore:
    """The records of a run in ``OUT/logs/<content hash>.json``, written atomically."""

    def __init__(self, out: str | os.PathLike) -> None:
        """Use (and create) ``out/logs``; raise :class:`FleetError` if that is impossible."""
        self.directory = Path(out) / 'logs'
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise FleetError(f'{out}: cannot create the output folder: {err.strerror}') from err

    def path(self, log_hash: str) -> Path:
        """Return the file of the record of the log with ``log_hash``."""
        return self.directory / f'{log_hash}.json'

    def load(self, log_hash: str, key: str) -> Optional[dict[str, Any]]:
        """Return the stored record of ``log_hash`` fitted with options ``key``, else None."""
        try:
            with open(self.path(log_hash), encoding='utf-8') as handle:
                record = json.load(handle)
        except (OSError, ValueError):
            return None
        if (not isinstance(record, dict) or record.get('version') != RECORD_VERSION
                or record.get('options_key') != key):
            return None
        return record

    def save(self, record: dict[str, Any]) -> None:
        """Write ``record`` (with its ``hash``) under a temporary name, then rename it."""
        write_text_atomic(self.path(record['hash']),
                          json.dumps(record, allow_nan=False, indent=1), error=FleetError)


@contextlib.contextmanager
def fleet_client(scheduler: Optional[str] = None, workers: Optional[int] = None,
                 connect_timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[Any]:
    """Yield a ``dask.distributed.Client``: of ``scheduler``, or of a LocalCluster for the run.

    ``connect_timeout_s`` [s] bounds the wait for the scheduler (or the local workers).
    The LocalCluster has ``workers`` processes (default: one per core) of one thread each,
    listens on 127.0.0.1 only, has no dashboard, and is closed on exit.
    """
    from dask.distributed import Client, LocalCluster  # dask loads only for a fleet run

    if scheduler:
        try:
            client = Client(scheduler, timeout=connect_timeout_s)
        except (OSError, TimeoutError, ValueError) as err:
            raise FleetError(f'--scheduler {scheduler}: cannot connect: '
                             f'{one_line(str(err)) or type(err).__name__}') from err
        try:
            try:
                client.wait_for_workers(1, timeout=connect_timeout_s)
            except (OSError, TimeoutError) as err:
                raise FleetError(f'--scheduler {scheduler}: no worker joined within '
                                 f'{connect_timeout_s:g} s') from err
            yield client
        finally:
            client.close()
        return
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise FleetError(f'--workers must be at least 1, got {n}')
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           host='127.0.0.1', dashboard_address=None,
                           silence_logs=logging.ERROR)
    try:
        client = Client(cluster, timeout=connect_timeout_s)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def task_key(log: Log, key: str) -> str:
    """Return the Dask key of the task of ``log`` with fit options ``key``."""
    return f'magcal-fit-{log.hash[:24]}-{key}'


def run_fleet(logs: Sequence[Log], options: Mapping[str, Any], fit: FitFunction,
              out: str | os.PathLike,
              client_factory: Callable[[], contextlib.AbstractContextManager] = fleet_client,
              on_record: Optional[Callable[[dict[str, Any], RunStats], None]] = None,
              retries: int = DEFAULT_RETRIES, timeout_s: Optional[float] = None
              ) -> tuple[list[dict[str, Any]], RunStats]:
    """Fit every log not yet in ``out``; return (one record per log, in order, and the stats).

    ``options`` are ``magcal fit``'s (argparse destinations and values), ``fit`` its
    function. ``client_factory()`` gives the Dask client (entered only when a log needs a
    fit). ``on_record(record, stats)`` is called as each record arrives (the progress line).
    ``timeout_s`` bounds the wait for the results (None: no bound). A log's record carries
    its ``hash`` and ``vehicle`` (from the path; ``''`` when it comes from the fit).
    """
    start = time.perf_counter()
    store = ResultStore(out)
    key = options_key(options)
    stats = RunStats(logs=len(logs))
    by_hash: dict[str, dict[str, Any]] = {}
    pending: dict[str, Log] = {}
    for log in logs:
        if log.hash in by_hash or log.hash in pending:
            continue
        record = store.load(log.hash, key)
        if record is None:
            pending[log.hash] = log
            continue
        by_hash[log.hash] = record
        stats.reused += 1
        stats.failed += 0 if record['success'] else 1
    if pending:
        with client_factory() as client:
            _fit_pending(client, pending, options, fit, key, store, by_hash, stats, start,
                         on_record, retries, timeout_s)
    stats.elapsed_s = time.perf_counter() - start
    records = []
    for log in logs:
        record = dict(by_hash[log.hash], source=log.path, vehicle=log.vehicle)
        records.append(record)
    return records, stats


def _killed(result) -> bool:
    """Return True for a task's error that is Dask's KilledWorker (its workers kept dying)."""
    error = result[1] if isinstance(result, tuple) and len(result) == 3 else result
    return type(error).__name__ == 'KilledWorker'


def _fit_pending(client, pending: dict[str, Log], options, fit, key: str, store: ResultStore,
                 by_hash: dict, stats: RunStats, start: float, on_record, retries: int,
                 timeout_s: Optional[float]) -> None:
    from dask.distributed import as_completed

    futures = {}
    for log_hash, log in pending.items():
        future = client.submit(fit_log, log.path, dict(options), fit, key=task_key(log, key),
                               pure=False, retries=retries)
        futures[future] = log_hash
    again: set[str] = set()
    try:
        # with_results: the results come in batches, not one round trip per log.
        completed = as_completed(list(futures), with_results=True, raise_errors=False,
                                 timeout=timeout_s)
        for future, result in completed:
            log_hash = futures[future]
            if future.status != 'finished' and log_hash not in again and _killed(result):
                # The workers this task was on died: it may only have shared them with a
                # log that kills its worker. Once more, on a key of its own.
                again.add(log_hash)
                log = pending[log_hash]
                retry = client.submit(fit_log, log.path, dict(options), fit,
                                      key=task_key(log, key) + '-again', pure=False,
                                      retries=retries)
                futures[retry] = log_hash
                completed.add(retry)
                continue
            if future.status == 'finished':
                record = result
            else:  # the task itself failed (e.g. its workers kept dying): still a row,
                # not stored, so that a rerun tries the log again. (raise_errors=False
                # gives the error as (type, exception, traceback).)
                error = result[1] if isinstance(result, tuple) and len(result) == 3 else result
                record = {'source': pending[log_hash].path, 'success': False,
                          'error': one_line(f'task failed: {type(error).__name__}: {error}'),
                          'time_s': None, 'fit': None, 'notes': '', 'fit_s': None}
            record.update(hash=log_hash, options_key=key, version=RECORD_VERSION)
            if future.status == 'finished':
                store.save(record)
            by_hash[log_hash] = record
            stats.fitted += 1
            stats.failed += 0 if record['success'] else 1
            stats.elapsed_s = time.perf_counter() - start
            if on_record is not None:
                on_record(record, stats)
    except TimeoutError as err:
        missing = len(pending) - sum(1 for h in pending if h in by_hash)
        raise FleetError(f'{missing} logs not fitted within {timeout_s:g} s (the records '
                         'that arrived are kept: a rerun fits the rest)') from err
    finally:
        client.cancel([f for f in futures if not f.done()])
