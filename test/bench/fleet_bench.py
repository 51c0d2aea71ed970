"""Section fleet: ``magcal fleet`` throughput with 1 and 2 workers, and the scheduler's overhead.

The fleet is the simulated one (:mod:`magcal_node.fleet.simulate`, seeded): free-motion bags
of 3000 readings (a minute at 50 Hz), fitted as ``magcal fit BAG --field 50uT``. A
LocalCluster (processes of one thread, 127.0.0.1) of 1, then one of 2 workers is started
(its start-up timed apart) and warmed up on a few logs; then, in turns, a plain loop over
the logs in this process and the fleet run on the cluster into a fresh output folder
(records written as they arrive, as ``magcal fleet`` does). Logs per second is the logs
over a run's wall time, the median of the repeats. The scheduler's overhead per log is
``the cluster's time per log - the loop's`` (with 1 worker: the price of the engine); the
time per task of tasks that do nothing (``abs``) through the same cluster is beside it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

FIT_OPTIONS = ['--field', '50uT']
SAMPLES_PER_LOG = 3000


def _fit_options() -> dict[str, Any]:
    from magcal_node.cli.fleet import fit_actions

    parser = argparse.ArgumentParser()
    actions = fit_actions()
    for action in actions:
        parser._add_action(action)
    args = parser.parse_args(FIT_OPTIONS)
    return {a.dest: getattr(args, a.dest) for a in actions}


def _serial_pass(logs, options) -> float:
    """Return the logs per second of a plain loop over ``fit_log`` in this process."""
    from magcal_node.cli.fit import fit_file
    from magcal_node.fleet.tasks import fit_log

    start = time.perf_counter()
    for log in logs:
        fit_log(log.path, options, fit_file)
    return len(logs) / (time.perf_counter() - start)


def _cluster_pass(client, logs, options, out: Path) -> float:
    """Return the logs per second of one fleet run on ``client`` into a fresh ``out``."""
    from magcal_node.cli.fit import fit_file
    from magcal_node.fleet.engine import run_fleet

    _, stats = run_fleet(logs, options, fit_file, out,
                         client_factory=lambda: contextlib.nullcontext(client), timeout_s=600)
    assert stats.fitted == len(logs) and not stats.failed
    shutil.rmtree(out)
    return stats.logs_per_s


def _noop_task_s(client, tasks: int) -> float:
    """Return the wall time per task of ``tasks`` tasks that do nothing (``abs``)."""
    start = time.perf_counter()
    client.gather([client.submit(abs, -i, pure=False) for i in range(tasks)])
    return (time.perf_counter() - start) / tasks


def measure(logs, options, work: Path, workers: int, repeats: int,
            noop_tasks: int) -> dict[str, Any]:
    """Time the loop and the fleet on ``workers`` in turns (each the median of ``repeats``).

    One cluster at a time: two clients in one process share its event loop thread, and a
    second LocalCluster beside the first broke tornado's write buffer here.
    """
    from magcal_node.cli.fit import fit_file
    from magcal_node.fleet.engine import fleet_client
    from magcal_node.fleet.tasks import fit_log

    serial, rates = [], []
    start = time.perf_counter()
    with fleet_client(workers=workers) as client:
        client.wait_for_workers(workers, timeout=60)
        startup = time.perf_counter() - start
        # Warm-up: each worker imports the fit on a first log; the loop here too.
        client.gather([client.submit(fit_log, log.path, options, fit_file, pure=False)
                       for log in logs[:2 * workers]])
        fit_log(logs[0].path, options, fit_file)
        for k in range(repeats):  # in turns: both see the same mix of the machine's load
            serial.append(_serial_pass(logs, options))
            rates.append(_cluster_pass(client, logs, options, work / f'out_{workers}_{k}'))
        noop = _noop_task_s(client, noop_tasks)
    return {'workers': workers, 'startup_s': startup, 'logs_per_s': statistics.median(rates),
            'repeats': rates, 'serial_logs_per_s': statistics.median(serial),
            'serial_repeats': serial, 'noop_task_s': noop,
            'overhead_per_log_s': 1.0 / statistics.median(rates)
            - 1.0 / statistics.median(serial)}


def run(quick: bool = False) -> dict[str, Any]:
    """Measure the fleet section; return its figures."""
    from magcal_node.fleet.discover import discover_logs, VehicleRule
    from magcal_node.fleet.simulate import write_fleet

    vehicles, per_vehicle = (4, 10) if quick else (8, 20)
    repeats = 2 if quick else 5
    work = Path(tempfile.mkdtemp(prefix='magcal-fleet-bench-'))
    try:
        write_fleet(work / 'logs', vehicles=vehicles, logs=per_vehicle, corrupted=0,
                    samples=SAMPLES_PER_LOG, rng_seed=7)
        logs = discover_logs([str(work / 'logs')], VehicleRule('{vehicle}/*'))
        options = _fit_options()
        clusters = [measure(logs, options, work, workers, repeats, 200 if quick else 1000)
                    for workers in (1, 2)]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {'logs': len(logs), 'samples_per_log': SAMPLES_PER_LOG, 'cores': os.cpu_count(),
            'clusters': clusters,
            'speedup_2_workers': clusters[1]['logs_per_s'] / clusters[0]['logs_per_s']}


if __name__ == '__main__':
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import json

    print(json.dumps(run(quick='--quick' in sys.argv), indent=1, default=float))
