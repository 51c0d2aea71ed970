"""``magcal session --scenario orbit``: the Ørsted calibration in flight, scalar then vector.

Starts the ``orbit`` node (helmholtz_sim) on a private ROS domain: a satellite on the
``--tle`` orbit (default a near-polar LEO like Ørsted's) for ``--days`` of sim time at 1 Hz,
with its fluxgate (``--sensor-config``, default ``config/sensor_orbit.yaml``), Overhauser,
star camera, magnetorquers and thermal cycle. The session's collector takes every message off
the wire (raw, as a recorder does; with ``--record BAG`` it writes them into the bag itself,
so the bag holds exactly the bytes the fit used), tells the node how far it got (the node's
flow control), and when the last reading is in, fits each ``--window`` (default the whole
session): the scalar fit against the Overhauser, then the vector fit of the
magnetometer-to-camera angles (:mod:`magcal_node.calibration.orbit_fit`), then the trends
and the drift check (:mod:`magcal_node.calibration.windows`). It prints the summary (or
``--json``), writes ``--out`` (YAML) and, with ``--report DIR``, the parameters over time.

``--bag BAG`` fits a recorded orbit session offline instead (no ROS): the same arrays, so
the same result to the last digit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import sys
import tempfile
import time
from typing import Optional

import numpy as np

from ..calibration.errors import MagcalError
from ..calibration.windows import compare_windows, parse_window, split_windows, trend

#: Sim seconds per wall second by default: a day in about 2.5 minutes.
ORBIT_SPEED = 600.0
#: Readings the node may publish ahead of what the collector took.
MAX_LEAD = 1000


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
    from helmholtz_sim.orbit_scenario import defaults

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
        from ..report import check_output_dir

        check_output_dir(args.report)


def node_parameters(args: argparse.Namespace) -> dict:
    """Return the orbit node's parameters for the session's options."""
    params = {'days': float(args.days), 'rng_seed': int(args.rng_seed),
              'speed': float(args.speed), 'flow_control': True, 'max_lead': MAX_LEAD,
              'sensor_config': str(args.sensor_config.resolve()) if args.sensor_config else '',
              'tle_file': str(args.tle.resolve()) if args.tle else ''}
    from helmholtz_sim.orbit_scenario import defaults

    table = defaults()
    for name, value in args.orbit_values.items():
        default = table[name]
        if isinstance(default, float):
            value = float(value)
        elif isinstance(default, list) and isinstance(value, list):
            value = [float(v) for v in value]
        params[name] = value
    return params


# -- the fit -----------------------------------------------------------------------------------

def fit_session(data, window_s) -> dict:
    """Return the session's result (plain types): every window's fit, trends, drifts."""
    # scipy.spatial (0.6 s of CPU to import) only when a session fits
    from ..calibration.orbit_fit import fit_orbit_window, orbit_parameter_units

    windows = []
    for start, stop in split_windows(data.time, window_s):
        windows.append(fit_orbit_window(data.take(slice(start, stop))))
    names = windows[0].names
    values = np.array([w.values for w in windows])
    std = np.array([w.std for w in windows])
    mids = np.array([w.mid for w in windows])
    units = orbit_parameter_units(names)
    trends = [trend(n, mids, values[:, j], std[:, j]) for j, n in enumerate(names)]
    # consecutive windows compared at their common boundary (b0, S0 referred there)
    pairs = [(windows[i].at_epoch(0.5 * (windows[i].stop + windows[i + 1].start)),
              windows[i + 1].at_epoch(0.5 * (windows[i].stop + windows[i + 1].start)))
             for i in range(len(windows) - 1)]
    if pairs:
        drifts = compare_windows(names, np.array([a[0] for a, _ in pairs]),
                                 np.array([a[1] for a, _ in pairs]),
                                 np.array([b[0] for _, b in pairs]),
                                 np.array([b[1] for _, b in pairs]))
    else:
        drifts = []
    unit_of = dict(zip(names, units))
    return {
        'success': all(w.scalar.converged for w in windows),
        'scenario': 'orbit', 'names': names, 'units': units,
        'window_s': window_s, 'windows': [w.to_dict() for w in windows],
        'trends': [{'name': t.name, 'slope_per_s': t.slope, 'slope_std': t.slope_std,
                    'intercept': t.intercept, 'intercept_std': t.intercept_std,
                    'chi2_per_dof': t.chi2_per_dof} for t in trends],
        'warnings': [d.text(unit_of[d.name]) for d in drifts],
        'warning_codes': ['parameter_drift'] * len(drifts),
        'drifts': [{'name': d.name, 'window': d.window, 'difference': d.difference,
                    'sigmas': d.sigmas} for d in drifts],
    }


#: Human units: SI unit -> (factor, unit shown).
HUMAN = {'T': (1e9, 'nT'), 'T/degC': (1e9, 'nT/degC'), 'T/s': (86400e9, 'nT/day'),
         '1': (1.0, ''), '1/degC': (1e6, 'ppm/degC'), '1/s': (86400e6, 'ppm/day'),
         'rad': (180 * 3600 / math.pi, 'arcsec'), 'T/unit': (1e6, 'nT/mA')}


def _human(value: float, std: float, unit: str) -> str:
    """Return ``value +- std`` in human units, to the precision its 1-sigma supports."""
    factor, shown = HUMAN[unit]
    v, s = value * factor, std * factor
    digits = max(0, 1 - int(math.floor(math.log10(s)))) if s > 0 and math.isfinite(s) else 3
    return f'{v:.{digits}f} +- {s:.{digits}f} {shown}'.rstrip()


def format_result(result: dict) -> str:
    """Return the human summary: the last window's parameters, residuals, trends, warnings."""
    last = result['windows'][-1]
    lines = [f'orbit calibration: {len(result["windows"])} window(s), '
             f'{sum(w["readings"] for w in result["windows"])} readings']
    for name, unit in zip(result['names'], result['units']):
        lines.append(f'  {name:12s} {_human(last["parameters"][name], last["std"][name], unit)}')
    vec = ', '.join(f'{v * 1e9:.2f}' for v in last['vector_residual_rms_T'])
    lines.append(f'  scalar residual {last["scalar_residual_rms_T"] * 1e9:.3f} nT rms; '
                 f'vector residual (x, y, z) {vec} nT rms')
    if len(result['windows']) > 1:
        lines.append('  trends (per day):')
        for t, unit in zip(result['trends'], result['units']):
            lines.append(f'    {t["name"]:12s} '
                         f'{_human(t["slope_per_s"] * 86400, t["slope_std"] * 86400, unit)}')
    lines += [f'warning: {w}' for w in result['warnings']]
    return '\n'.join(lines)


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
        from ..report.windows import write_windows_report

        write_windows_report(result, args.report)
    return 0 if result['success'] else 1


def fit_orbit_bag(path: pathlib.Path, window: Optional[str] = None) -> dict:
    """Return the result of an orbit session's bag, as ``--scenario orbit --bag`` fits it."""
    from ..ingest.errors import BagError
    from ..ingest.orbit_streams import read_orbit_bag

    try:
        window_s = parse_window(window) if window else None
    except ValueError as err:
        raise MagcalError(f'--window: {err}') from None
    try:
        data, counts = read_orbit_bag(path)
    except BagError as err:
        raise MagcalError(str(err)) from None
    result = fit_session(data, window_s)
    result['counts'] = counts
    return result


def replay_orbit_bag(path: pathlib.Path, domain: int, timeout_s: float) -> dict:
    """Play an orbit session's bag over DDS into a collector on ``domain``; fit it whole.

    The replay may take ``timeout_s`` plus 10 ms per message of the bag (a day's 297 000
    messages took 145 s here).
    """
    from ..ingest.errors import BagError

    try:
        data, counts = _replay(argparse.Namespace(bag=path, timeout=timeout_s,
                                                  per_message_s=0.01), domain)
    except BagError as err:
        raise MagcalError(str(err)) from None
    result = fit_session(data, None)
    result['counts'] = counts
    return result


# -- the live session ---------------------------------------------------------------------------

class Collector:
    """Raw subscriptions to the orbit topics, the flow-control count, an optional bag."""

    def __init__(self, node, writer=None) -> None:
        """Subscribe (reliable, deep) and create the ``orbit/received`` publisher."""
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import UInt64

        from ..nodes.bag_recorder import message_class
        from ..ingest.orbit_streams import ORBIT_TOPICS

        self.node = node
        self.writer = writer
        qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        self.raws: dict[str, list[bytes]] = {t: [] for t in ORBIT_TOPICS}
        self.subs = {t: node.create_subscription(message_class(ty), t, lambda _m: None, qos,
                                                 raw=True)
                     for t, ty in ORBIT_TOPICS.items()}
        self._ack = node.create_publisher(UInt64, 'orbit/received', 10)
        self._msg = UInt64()
        self._types = ORBIT_TOPICS

    def matched(self) -> bool:
        """Return True once every topic has a publisher and the node reads the count."""
        return (all(self.node.count_publishers(t) > 0 for t in self.raws)
                and self.node.count_subscribers('/orbit/received') > 0)

    def add_bag_topics(self) -> None:
        """Declare the topics in the bag with their publishers' offered QoS."""
        from ..nodes.bag_recorder import _rosbags_qos

        for topic, msgtype in self._types.items():
            offered = [i.qos_profile for i in self.node.get_publishers_info_by_topic(topic)]
            self.writer.add_topic(topic, msgtype, [_rosbags_qos(p) for p in offered])

    def drain(self) -> int:
        """Take every waiting message (a few us each); return how many."""
        taken = 0
        busy = True
        while busy:
            busy = False
            for topic, sub in self.subs.items():
                with sub.handle:
                    result = sub.handle.take_message(sub.msg_type, True)
                if result is not None:
                    self.raws[topic].append(result[0])
                    if self.writer is not None:
                        self.writer.write(topic, time.time_ns(), result[0])
                    taken += 1
                    busy = True
        return taken

    @property
    def readings(self) -> int:
        """Return the fluxgate readings taken so far."""
        return len(self.raws['/magnetic_field'])

    def acknowledge(self) -> None:
        """Publish the readings taken (the node's flow control)."""
        self._msg.data = self.readings
        self._ack.publish(self._msg)


def run(args: argparse.Namespace, domain: Optional[int]) -> int:
    """Run the orbit session on ``domain`` (``--bag``: None); 0 when every fit converged."""
    from ..ingest.errors import BagError

    try:
        if args.bag is not None and args.replay:
            data, counts = _replay(args, domain)
            return _finish(args, data, counts)
        if args.bag is not None:
            from ..ingest.orbit_streams import read_orbit_bag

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

    from ..ingest.bags import BagWriter
    from ..ingest.orbit_streams import orbit_data
    from .ros_graph import (call_service, client_node, deferred_interrupts, GraphError,
                            NodeProcess, ros_args, stop_all)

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


def _replay(args: argparse.Namespace, domain: int):
    """Play ``--bag`` over DDS into a collector (flow-controlled); return data and counts.

    One process: publishers of the recorded bytes on the bag's topics, in recorded order,
    at most :data:`MAX_LEAD` readings ahead of what the collector took.
    """
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from ..nodes.bag_recorder import message_class
    from ..ingest.orbit_streams import MAG, ORBIT_TOPICS, orbit_data, read_orbit_messages
    from .ros_graph import client_node, deferred_interrupts

    messages, typestore = read_orbit_messages(args.bag)
    print(f'magcal session: ROS_DOMAIN_ID={domain}, replaying {args.bag} '
          f'({len(messages)} messages)', file=sys.stderr)
    deadline = time.monotonic() + args.timeout + getattr(args, 'per_message_s', 0.0) * len(
        messages)
    with deferred_interrupts(), client_node('magcal_orbit_replay') as node:
        collector = Collector(node)
        qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {t: node.create_publisher(message_class(ty), t, qos)
                for t, ty in ORBIT_TOPICS.items()}
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not all(node.count_subscribers(t) > 0 for t in pubs):
            if time.monotonic() > deadline:
                raise MagcalError('the replay collector did not match its publishers')
            executor.spin_once(timeout_sec=0.02)
        sent = 0
        for topic, data in messages:
            if topic == MAG:
                while sent - collector.readings >= MAX_LEAD:
                    executor.spin_once(timeout_sec=0.001)
                    collector.drain()
                    if time.monotonic() > deadline:
                        raise MagcalError(f'replay: {collector.readings} of {sent} readings '
                                          'taken before --timeout')
                sent += 1
            pubs[topic].publish(data)
            collector.drain()
        quiet = time.monotonic()
        total = len(messages)
        while sum(map(len, collector.raws.values())) < total and \
                time.monotonic() - quiet < 5.0:
            executor.spin_once(timeout_sec=0.01)
            if collector.drain():
                quiet = time.monotonic()
    taken = sum(map(len, collector.raws.values()))
    if taken != total:
        raise MagcalError(f'replay: {taken} of {total} messages arrived')
    return orbit_data(collector.raws, typestore)
