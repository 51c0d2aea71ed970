"""An orbit session's fit and its bag: what fit, replay, report and the session share.

An orbit session (``magcal session --scenario orbit``, the simulated lab of helmholtz_sim)
is fitted per window: the scalar fit against the Overhauser, then the vector fit of the
magnetometer-to-camera angles (:mod:`magcal_node.calibration.operation.orbit`), then the trends and
the drift check (:mod:`magcal_node.calibration.operation.windows`). Its recorded bag is production
input: ``magcal fit`` and ``magcal report`` fit it offline (:func:`fit_orbit_bag`), ``magcal
replay`` plays it over DDS into a :class:`Collector` first (:func:`replay_orbit_bag`); the
live session's collector is the same class. The result is a dict of plain types; the fields
are in SI units (T, s, rad), :func:`format_result` shows them in human ones.
"""

from __future__ import annotations

import math
import pathlib
import sys
import time
from typing import Optional

import numpy as np

from ..calibration.errors import MagcalError
from ..calibration.operation.windows import compare_windows, parse_window, split_windows, trend

#: Readings the node (or a replay) may publish ahead of what the collector took.
MAX_LEAD = 1000


def fit_session(data, window_s) -> dict:
    """Return the session's result (plain types): every window's fit, trends, drifts."""
    # scipy.spatial (0.6 s of CPU to import) only when a session fits
    from ..calibration.operation.orbit import fit_orbit_window, orbit_parameter_units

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
        data, counts = replay_bag(path, domain, timeout_s, per_message_s=0.01)
    except BagError as err:
        raise MagcalError(str(err)) from None
    result = fit_session(data, None)
    result['counts'] = counts
    return result


# -- the collector of the orbit topics ---------------------------------------------------------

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


def replay_bag(bag: pathlib.Path, domain: int, timeout_s: float, per_message_s: float = 0.0):
    """Play ``bag`` over DDS into a collector (flow-controlled); return data and counts.

    One process: publishers of the recorded bytes on the bag's topics, in recorded order,
    at most :data:`MAX_LEAD` readings ahead of what the collector took. The replay may take
    ``timeout_s`` plus ``per_message_s`` per message of the bag [s of wall time].
    """
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from ..nodes.bag_recorder import message_class
    from ..ingest.orbit_streams import MAG, ORBIT_TOPICS, orbit_data, read_orbit_messages
    from .ros_graph import client_node, deferred_interrupts

    messages, typestore = read_orbit_messages(bag)
    print(f'magcal session: ROS_DOMAIN_ID={domain}, replaying {bag} '
          f'({len(messages)} messages)', file=sys.stderr)
    deadline = time.monotonic() + timeout_s + per_message_s * len(messages)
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
