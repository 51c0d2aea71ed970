"""``magcal session --scenario orbit``: the Ørsted calibration in flight, scalar then vector.

Starts the ``orbit`` node (helmholtz_sim) on a private ROS domain: a satellite on the
``--tle`` orbit (default a near-polar LEO like Ørsted's) for ``--days`` of sim time at 1 Hz,
with its fluxgate (``--sensor-config``, default ``config/sensor_orbit.yaml``), Overhauser,
star camera, magnetorquers and thermal cycle. The session's collector takes every message off
the wire (raw, as a recorder does; with ``--record BAG`` it writes them into the bag itself,
so the bag holds exactly the bytes the fit used), tells the node how far it got (the node's
flow control), and when the last reading is in, fits each ``--window`` (default the whole
session): the scalar fit against the Overhauser, then the vector fit of the
magnetometer-to-camera angles (:mod:`magcal_node.calibration.operation.orbit`), then the trends
and the drift check (:mod:`magcal_node.calibration.operation.windows`). It prints the summary (or
``--json``), writes ``--out`` (YAML) and, with ``--report DIR``, the parameters over time.

``--bag BAG`` fits a recorded orbit session offline instead (no ROS): the same arrays, so
the same result to the last digit. The fit, its summary and the collector are magcal_node's
(:mod:`magcal_node.cli.orbit_bag`), which fits a recorded session's bag the same way.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time
from typing import Optional

from magcal_node.calibration.errors import MagcalError
from magcal_node.calibration.operation.windows import parse_window
from magcal_node.cli.orbit_bag import (Collector, fit_session, format_result, MAX_LEAD,
                                       replay_bag)

#: Sim seconds per wall second by default: a day in about 2.5 minutes.
ORBIT_SPEED = 600.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the orbit scenario's options."""
    parser.add_argument('--days', type=float, default=None,
                        help='orbit: days of sim time at 1 Hz (default 1)')
    parser.add_argument('--tle', type=pathlib.Path, metavar='FILE',
                        help='orbit: a two-line element set (default a near-polar LEO like '
                             "Orsted's, 670-850 km)")
    parser.add_argument('--window', metavar='LEN',
                        help='orbit: fit per window of this length (e.g. 1d, 12h; default '
                             'the whole session)')
    parser.add_argument('--orbit-param', action='append', default=[], metavar='NAME=VALUE',
                        help='orbit: set an orbit node parameter (YAML value, e.g. '
                             'drift_start_s=86400.0); repeatable')
    parser.add_argument('--bag', type=pathlib.Path,
                        help='orbit: fit this recorded orbit session offline instead')
    parser.add_argument('--replay', action='store_true',
                        help='orbit, with --bag: play the bag over DDS into the collector '
                             'first (as a live session takes it), then fit')


def validate(args: argparse.Namespace) -> None:
    """Check the orbit options (MagcalError naming the bad one)."""
    import yaml

    if args.days is None:
        args.days = 1.0
    if not 0.01 <= args.days <= 30.0:
        raise MagcalError(f'--days must be 0.01..30, got {args.days:g}')
    if args.speed is None:
        args.speed = ORBIT_SPEED
    if not args.speed > 0:
        raise MagcalError(f'--speed must be positive, got {args.speed}')
    needed = args.days * 86400.0 / args.speed
    if args.bag is None and needed > 0.9 * args.timeout:
        raise MagcalError(f'--days {args.days:g} at --speed {args.speed:g} takes at least '
                          f'{needed:.0f} s of wall time: give a --timeout above '
                          f'{needed / 0.9:.0f} s (now {args.timeout:g})')
    try:
        args.window_s = parse_window(args.window) if args.window else None
    except ValueError as err:
        raise MagcalError(f'--window: {err}') from None
    if args.tle is not None and not args.tle.is_file():
        raise MagcalError(f'--tle {args.tle}: no such file')
    if args.sensor_config is not None and not args.sensor_config.is_file():
        raise MagcalError(f'--sensor-config {args.sensor_config}: no such file')
    if args.bag is not None and not args.bag.exists():
        raise MagcalError(f'--bag {args.bag}: no such bag')
    if args.replay and args.bag is None:
        raise MagcalError('--replay plays a --bag: give the bag')
    params = {}
    for item in args.orbit_param:
        name, sep, text = item.partition('=')
        if not sep or not name.strip():
            raise MagcalError(f'--orbit-param {item!r}: expected NAME=VALUE')
        try:
            params[name.strip()] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise MagcalError(f'--orbit-param {item!r}: the value is not YAML') from None
    from ..orbit_scenario import defaults

    try:
        defaults(**params)
    except ValueError as err:
        raise MagcalError(f'--orbit-param: {err}') from None
    args.orbit_values = params
    for name in ('coil_config', 'reference_certificate'):
        if getattr(args, name, None):
            raise MagcalError(f'--{name.replace("_", "-")} does not belong to --scenario orbit')
    out_dir = args.out.resolve().parent
    if not out_dir.is_dir():
        raise MagcalError(f'--out {args.out}: directory {out_dir} does not exist')
    if args.record is not None and args.record.exists():
        raise MagcalError(f'--record {args.record}: exists already (a bag is never '
                          'overwritten)')
    if args.report is not None:
        from magcal_node.report import check_output_dir

        check_output_dir(args.report)


def node_parameters(args: argparse.Namespace) -> dict:
    """Return the orbit node's parameters for the session's options."""
    params = {'days': float(args.days), 'rng_seed': int(args.rng_seed),
              'speed': float(args.speed), 'flow_control': True, 'max_lead': MAX_LEAD,
              'sensor_config': str(args.sensor_config.resolve()) if args.sensor_config else '',
              'tle_file': str(args.tle.resolve()) if args.tle else ''}
    from ..orbit_scenario import defaults

    table = defaults()
    for name, value in args.orbit_values.items():
        default = table[name]
        if isinstance(default, float):
            value = float(value)
        elif isinstance(default, list) and isinstance(value, list):
            value = [float(v) for v in value]
        params[name] = value
    return params


def _finish(args: argparse.Namespace, data, counts: dict) -> int:
    """Fit, print, write --out and --report; return the exit status."""
    import yaml

    result = fit_session(data, args.window_s)
    result['counts'] = counts
    if args.json:
        print(json.dumps(result))
    else:
        print(format_result(result))
    out = args.out.resolve()
    out.write_text(yaml.safe_dump(result, sort_keys=False))
    if not args.json:
        print(f'saved {out}')
    if args.report is not None:
        from magcal_node.report.windows import write_windows_report

        write_windows_report(result, args.report)
    return 0 if result['success'] else 1


def run(args: argparse.Namespace, domain: Optional[int]) -> int:
    """Run the orbit session on ``domain`` (``--bag``: None); 0 when every fit converged."""
    from magcal_node.ingest.errors import BagError

    try:
        if args.bag is not None and args.replay:
            data, counts = replay_bag(args.bag, domain, args.timeout)
            return _finish(args, data, counts)
        if args.bag is not None:
            from magcal_node.ingest.orbit_streams import read_orbit_bag

            data, counts = read_orbit_bag(args.bag)
            return _finish(args, data, counts)
        data, counts = _live(args, domain)
        return _finish(args, data, counts)
    except BagError as err:
        raise MagcalError(str(err)) from None


def _live(args: argparse.Namespace, domain: int):
    """Run the node, collect every message; return the data set and the counts."""
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger

    from magcal_node.ingest.bags import BagWriter
    from magcal_node.ingest.orbit_streams import orbit_data
    from magcal_node.cli.ros_graph import (call_service, client_node, deferred_interrupts,
                                           GraphError, NodeProcess, ros_args, stop_all)

    log_dir = args.log_dir or pathlib.Path(tempfile.mkdtemp(prefix='magcal-session-'))
    print(f'magcal session: ROS_DOMAIN_ID={domain}, logs in {log_dir}', file=sys.stderr)
    expected = int(round(args.days * 86400.0))
    deadline = time.monotonic() + args.timeout
    writer = BagWriter(args.record) if args.record is not None else None
    node_proc = None
    closed = False
    try:
        with deferred_interrupts(), client_node('magcal_orbit_session') as node:
            collector = Collector(node, writer)
            node_proc = NodeProcess('orbit', 'helmholtz_sim', 'orbit',
                                    ros_args('orbit', params=node_parameters(args)), log_dir,
                                    env=dict(os.environ))
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            while not collector.matched():
                node_proc.check_running()
                if time.monotonic() > deadline:
                    raise GraphError('the orbit node did not come up before --timeout')
                executor.spin_once(timeout_sec=0.05)
            if writer is not None:
                collector.add_bag_topics()
            response = call_service(node, Trigger, '/orbit/start', Trigger.Request(),
                                    timeout=30.0)
            if not response.success:
                raise GraphError(f'the orbit node refused to start: {response.message}')
            started = time.monotonic()
            last_ack = last_show = 0.0
            while collector.readings < expected:
                executor.spin_once(timeout_sec=0.002)
                collector.drain()
                now = time.monotonic()
                if now - last_ack > 0.02:
                    collector.acknowledge()
                    last_ack = now
                if now - last_show > 5.0:
                    last_show = now
                    print(f'orbit: {collector.readings}/{expected} readings '
                          f'({now - started:.0f} s)', file=sys.stderr, flush=True)
                    node_proc.check_running()
                if now > deadline:
                    raise GraphError(f'{collector.readings} of {expected} readings after '
                                     '--timeout')
            quiet = time.monotonic()
            while time.monotonic() - quiet < 0.5:      # the last slow messages
                executor.spin_once(timeout_sec=0.01)
                if collector.drain():
                    quiet = time.monotonic()
            print(f'orbit: {collector.readings} readings in {time.monotonic() - started:.1f} s '
                  'of wall time', file=sys.stderr, flush=True)
        stop_all([node_proc])
        node_proc = None
        if writer is not None:
            writer.close()
            closed = True
        return orbit_data(collector.raws)
    except GraphError as err:
        raise MagcalError(str(err)) from None
    finally:
        if node_proc is not None:
            stop_all([node_proc])
        if writer is not None and not closed:
            writer.abort()
