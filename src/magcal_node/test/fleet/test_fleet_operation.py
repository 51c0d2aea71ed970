"""A fleet of PX4 ULogs fitted in operation: ``--attitude`` and ``--current`` are forwarded.

Each task (:func:`magcal_node.fleet.tasks.fit_log`, what a Dask worker runs) must give the
object ``magcal fit LOG --attitude ... --current ... --json`` prints, with the options parsed
by ``magcal fleet``'s own parser; a directory search finds the ``.ulg`` and ``.bin`` logs.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from magcal_node.cli import build_parser, main  # noqa: E402
from magcal_node.cli.fit import fit_file  # noqa: E402
from magcal_node.fleet.discover import discover_logs, VehicleRule  # noqa: E402
from magcal_node.fleet.table import table_rows  # noqa: E402
from magcal_node.fleet.tasks import fit_log  # noqa: E402
import vehicle_log_synth as synth  # noqa: E402


@pytest.fixture(scope='module')
def logs(tmp_path_factory):
    """Write two drones' flights as ULogs (and one as DataFlash, another format)."""
    root = tmp_path_factory.mktemp('ulog_fleet')
    paths = []
    for k, name in enumerate(('d1', 'd2')):
        (root / name).mkdir()
        paths.append(synth.write_ulog(root / name / 'flight.ulg',
                                      synth.flight(duration_s=60.0, rng_seed=20 + k)))
    synth.write_dataflash(root / 'd2' / 'flight.bin', synth.flight(duration_s=60.0,
                                                                   rng_seed=30))
    return root, paths


def test_ulog_tasks_are_magcal_fit_in_operation(logs):
    """The task's fit object equals magcal fit --attitude --current --json, to every digit."""
    root, paths = logs
    found = discover_logs([str(root)], VehicleRule('{vehicle}/*'))
    assert [(os.path.basename(log.path), log.vehicle) for log in found] == [
        ('flight.ulg', 'd1'), ('flight.bin', 'd2'), ('flight.ulg', 'd2')]
    # meta:NAME: a ULog's information message (the template's hardware), none for DataFlash.
    found = discover_logs([str(root)], VehicleRule('meta:ver_hw'))
    assert [log.vehicle for log in found] == ['PX4_SITL', '', 'PX4_SITL']
    options = ['--attitude', 'vehicle_attitude', '--current', 'battery_status',
               '--date', synth.DATE.isoformat()]
    args = build_parser().parse_args(['fleet', str(root), *options])
    fit_options = {dest: getattr(args, dest) for dest in args._fit_options}
    for path in paths:
        out = io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
            status = main(['fit', str(path), *options, '--json'])
        expected = json.loads(out.getvalue())
        assert status == 0 and expected['method'] == 'attitude'
        with contextlib.redirect_stderr(io.StringIO()):
            record = fit_log(str(path), fit_options, fit_file)
        assert record['error'] is None and record['success']
        assert record['fit'] == expected
        assert record['fit']['interference'], 'the current term is fitted'
        assert record['time_s'] == pytest.approx(synth.flight().t0, abs=1.0)  # first stamp
        (row,), _ = table_rows([dict(record, vehicle='d', hash='h')])
        heading = expected['operation']['heading_error_after_deg']
        assert heading is not None and row['heading_error_deg'] == heading
        coupling = [name for name in expected['parameters'] if name.startswith('c_')]
        assert len(coupling) == 3  # the current's coefficient, a column each with its sigma
        for name in coupling:
            assert (row[name], row[f'{name}_std']) == (expected['parameters'][name],
                                                       expected['std'][name])
