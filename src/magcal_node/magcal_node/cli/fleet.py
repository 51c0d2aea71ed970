"""``magcal fleet``: fit every log of every vehicle on a Dask cluster; each vehicle's history.

Each log is fitted exactly as ``magcal fit`` fits it (the same function, the same options:
every option of ``magcal fit`` but ``FILE``, ``--out`` and ``--json`` is an option here), one
Dask task per log; see :mod:`magcal_node.fleet`.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from typing import Any

from ..calibration.presentation.precision import format_value
from ..fleet.discover import discover_logs, FleetError, VehicleRule
from ..fleet.engine import CONNECT_TIMEOUT_S, fleet_client, RunStats, run_fleet
from ..fleet.history import DEFAULT_THRESHOLD_SIGMA, find_changes, vehicle_histories
from ..fleet.page import human, write_page
from ..fleet.table import write_tables
from . import fit

HELP = 'fit every log of a fleet (bags, CSV, ULog, DataFlash) on a Dask cluster: table, ' \
       'history and changes per vehicle'
#: ``magcal fit`` arguments that a fleet does not forward (it has its own --out and --json).
NOT_FORWARDED = ('help', 'file', 'out', 'json')


def fit_actions() -> list[argparse.Action]:
    """Return the argparse actions of ``magcal fit``'s options that a fleet forwards."""
    scratch = argparse.ArgumentParser(add_help=False)
    fit.add_arguments(scratch)
    return [a for a in scratch._actions if a.dest not in NOT_FORWARDED]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``magcal fleet`` (and ``magcal fit``'s options)."""
    parser.add_argument('sources', metavar='SOURCE', nargs='+',
                        help='logs (bags, .mcap, .db3, .csv, .ulg, .bin), directories searched '
                        'for them, or glob patterns (** spans directories)')
    parser.add_argument('--vehicle', metavar='PATTERN',
                        help="how a log's vehicle is known: a path pattern such as "
                        "'{vehicle}/*.mcap' matched against the end of the log's path; "
                        "field:NAME, a key of the log's magcal fit --json object; or "
                        "meta:NAME, a field of its metadata (a bag's custom_data, a ULog's "
                        "sys_uuid...); default: the name of the log's directory")
    where = parser.add_mutually_exclusive_group()
    where.add_argument('--scheduler', metavar='ADDRESS',
                       help='a running Dask scheduler (e.g. tcp://10.0.0.5:8786); default: a '
                       'local cluster of processes for the run')
    where.add_argument('--workers', type=int, metavar='N',
                       help='worker processes of the local cluster (default: one per core)')
    parser.add_argument('--connect-timeout', type=float, default=CONNECT_TIMEOUT_S,
                        metavar='S', help='seconds to wait for the scheduler to answer '
                        f'(default {CONNECT_TIMEOUT_S:g})')
    parser.add_argument('--out', metavar='DIR', default='fleet',
                        help='output folder (default fleet/): fleet.parquet, fleet.csv, '
                        'changes.csv, index.html, plots/, logs/<hash>.json; a rerun with the '
                        'same folder fits only the logs not in it')
    parser.add_argument('--flag-sigma', type=float, default=DEFAULT_THRESHOLD_SIGMA,
                        metavar='K', help="flag a parameter that differs from the vehicle's "
                        'previous calibration by more than K times their combined 1-sigma '
                        f'(default {DEFAULT_THRESHOLD_SIGMA:g})')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    group = parser.add_argument_group('the fit (as magcal fit)')
    actions = fit_actions()
    for action in actions:
        group._add_action(action)
    parser.set_defaults(_fit_options=tuple(a.dest for a in actions))


class ProgressLine:
    """``fleet: done/total logs, failed, logs/s`` redrawn on a terminal's stderr."""

    def __init__(self, total: int) -> None:
        """Draw nothing unless stderr is a terminal."""
        self.total = total
        self.enabled = sys.stderr.isatty()

    def __call__(self, record: dict[str, Any], stats: RunStats) -> None:
        """Redraw after ``record`` arrived."""
        if self.enabled:
            print(f'\rfleet: {stats.done}/{self.total} logs done, {stats.failed} failed, '
                  f'{stats.logs_per_s:.1f} logs/s ', end='', file=sys.stderr, flush=True)

    def close(self) -> None:
        """End the line."""
        if self.enabled:
            print(file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    """Fit the fleet, write the tables and the page; 0 when every log was calibrated."""
    if args.workers is not None and args.workers < 1:
        raise FleetError(f'--workers must be at least 1, got {args.workers}')
    if not args.connect_timeout > 0:
        raise FleetError(f'--connect-timeout must be positive, got {args.connect_timeout}')
    if not args.flag_sigma > 0:
        raise FleetError(f'--flag-sigma must be positive, got {args.flag_sigma}')
    rule = VehicleRule(args.vehicle)
    logs = discover_logs(args.sources, rule)
    options = {dest: getattr(args, dest) for dest in args._fit_options}
    progress = ProgressLine(len(logs))
    try:
        records, stats = run_fleet(
            logs, options, fit.fit_file, args.out,
            functools.partial(fleet_client, args.scheduler, args.workers,
                              args.connect_timeout), progress)
    finally:
        progress.close()
    for record in records:
        record['vehicle'] = rule.from_fit(record['vehicle'], record['fit'])
    histories = vehicle_histories(records)
    changes = find_changes(histories, args.flag_sigma)
    written = write_tables(args.out, records, changes)
    page = write_page(args.out, records, histories, changes, args.flag_sigma)
    if args.json:
        print(json.dumps({
            'logs': stats.logs, 'fitted': stats.fitted, 'reused': stats.reused,
            'failed': stats.failed, 'elapsed_s': stats.elapsed_s,
            'logs_per_s': stats.logs_per_s, 'vehicles': len(histories), 'out': args.out,
            'files': [str(p) for p in written + [page]],
            'changes': [c.to_dict() for c in changes],
            'rows': [{k: r.get(k) for k in ('vehicle', 'time_s', 'source', 'hash', 'success',
                                            'error')} for r in records]}, allow_nan=False))
    else:
        print(f'{stats.logs} logs of {len(histories)} vehicles: {stats.fitted} fitted in '
              f'{format_value(stats.elapsed_s, 3)} s ({format_value(stats.logs_per_s, 3)} '
              f'logs/s, start-up included), {stats.reused} already in {args.out}, '
              f'{stats.failed} not calibrated')
        for record in records:
            if not record['success']:
                where = '' if record['source'] in record['error'] else f'{record["source"]}: '
                print(f'  failed: {where}{record["error"]}')
        for c in changes:
            delta, sigma, unit = human(c.delta, c.combined_std, c.unit)
            print(f'  changed: {c.vehicle} {c.parameter} by {delta} {unit} '
                  f'({format_value(c.sigma, 3)} sigma of {sigma} {unit}) at {c.source}')
        print(f'wrote {", ".join(str(p) for p in written)}; open {page}')
    return 0 if stats.failed == 0 else 1
