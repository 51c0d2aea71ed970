"""The live view of ``magcal calibrate``, shared by its modes (turned by hand, in operation).

The topic check, the redrawn coverage map and progress line, Enter to fit now, the commit
of a fit through the node's ``~/get_calibration`` and ``~/save_calibration``, and the run of
the node from its start to that commit (:func:`run_calibration_node`).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import select
import sys
import time
from typing import Any, Callable, Optional

import numpy as np

from ..calibration.errors import MagcalError
from ..display.coverage_map import AZIMUTH_EDGES_DEG, coverage_map_text, Z_EDGES
from .ros_graph import (call_service, client_node, deferred_interrupts, GraphError, NodeProcess,
                        ros_args, service_available, spin_for, spin_until)

MAGNETIC_FIELD = 'sensor_msgs/msg/MagneticField'
#: Wall seconds the graph is watched for the topic before it is called missing. Discovery can
#: take one announcement period of the publisher's participant (Fast DDS: 3 s) when its first
#: announcements are missed, as on a loaded machine: 3 s once fell short here with four test
#: workers on two cores (17 Dec 2026); 10 s is three periods.
TOPIC_WAIT_S = 10.0
#: Name of the calibration node this command starts.
NODE = 'magcal_calibrate'


def check_topic(node, topic: str, wait_s: float = TOPIC_WAIT_S) -> None:
    """Raise MagcalError (one line) unless ``topic`` is on the graph as MagneticField."""
    end = time.monotonic() + wait_s
    types: dict[str, list[str]] = {}
    while True:
        types = dict(node.get_topic_names_and_types())
        if MAGNETIC_FIELD in types.get(topic, []) or time.monotonic() > end:
            break
        spin_for(node, 0.1)
    if MAGNETIC_FIELD in types.get(topic, []):
        return
    seen = sorted(t for t, kinds in types.items() if MAGNETIC_FIELD in kinds)
    listed = ', '.join(seen) if seen else 'none'
    domain = os.environ.get('ROS_DOMAIN_ID', '0')
    what = (f'is {", ".join(types[topic])}, not {MAGNETIC_FIELD}' if topic in types
            else f'is not on the graph (ROS_DOMAIN_ID={domain})')
    raise MagcalError(f'topic {topic} {what}; MagneticField topics seen: {listed}')


def cell_directions(cells) -> np.ndarray:
    """Return one direction per kept sample at the centre of its cell of the 48-cell grid."""
    z = 0.5 * (Z_EDGES[:-1] + Z_EDGES[1:])
    az = np.radians(0.5 * (AZIMUTH_EDGES_DEG[:-1] + AZIMUTH_EDGES_DEG[1:]))
    zz, aa = np.meshgrid(z, az, indexing='ij')
    r = np.sqrt(1.0 - zz * zz)
    centres = np.column_stack([(r * np.cos(aa)).ravel(), (r * np.sin(aa)).ravel(), zz.ravel()])
    counts = np.asarray(list(cells), dtype=np.intp)
    if counts.shape != (48,):
        return np.zeros((0, 3))
    return np.repeat(centres, counts, axis=0)


def next_turn(status) -> str:
    """Return what the status says to do next ('' : nothing), the text after ``next:``."""
    return status.message.split('next: ', 1)[1] if 'next: ' in status.message else ''


class Display:
    """The live coverage: a redrawn map and bar on a terminal, a line every 2 s otherwise."""

    def __init__(self, interactive: bool, target: float) -> None:
        """Redraw on a terminal (``interactive``); ``target``: the coverage to reach (0..1)."""
        self.interactive = interactive
        self.target = target
        self._lines = 0
        self._last = 0.0

    def show(self, status, force: bool = False) -> None:
        """Show a CalibrationStatus (at most every 0.2 s, 2 s off a terminal, unless forced)."""
        now = time.monotonic()
        if not force and now - self._last < (0.2 if self.interactive else 2.0):
            return
        self._last = now
        done = min(status.coverage / self.target, 1.0)
        bar = '#' * int(30 * done)
        line = (f'coverage {100 * status.coverage:3.0f} % of {100 * self.target:.0f} % '
                f'[{bar:<30}] samples {status.samples}  {status.state}')
        turn = next_turn(status)
        if not self.interactive:
            print(line + (f'; next: {turn}' if turn else ''), file=sys.stderr, flush=True)
            return
        text = (coverage_map_text(cell_directions(status.coverage_cells)) + '\n' + line
                + '\n' + (f'next: {turn}' if turn else 'every direction has samples')
                + '\n(Enter: fit now; Ctrl-C: fit with what there is)')
        up = f'\x1b[{self._lines}F' if self._lines else ''
        print(up + '\n'.join(row + '\x1b[K' for row in text.splitlines()),
              file=sys.stderr, flush=True)
        self._lines = text.count('\n') + 1


def enter_pressed() -> bool:
    """Whether a line was typed on a terminal's stdin (never blocks)."""
    if not sys.stdin.isatty():
        return False
    ready, _, _ = select.select([sys.stdin], [], [], 0.0)
    if ready:
        sys.stdin.readline()
        return True
    return False


def commit(node, proc: NodeProcess, ns: str, out: pathlib.Path):
    """Fit and commit through ~/get_calibration, save the YAML; return (result, saved)."""
    from magcal_msgs.srv import GetCalibration, SaveCalibration

    from ..ros.conversions import calibration_from_msg

    response = call_service(node, GetCalibration, f'{ns}/{NODE}/get_calibration',
                            GetCalibration.Request(refit=True), timeout=120.0)
    if not response.success or not response.calibration.parameter_names:
        raise MagcalError(f'no calibration: {response.message}')
    saved = call_service(node, SaveCalibration, f'{ns}/{NODE}/save_calibration',
                         SaveCalibration.Request(filename=out.name), timeout=60.0)
    if not saved.success:
        raise MagcalError(f'the calibration was not saved: {saved.message}')
    return calibration_from_msg(response.calibration), saved


def run_calibration_node(args: argparse.Namespace, params: dict, log_dir: pathlib.Path,
                         out: pathlib.Path, display: Display, done: Callable[[Any], bool],
                         check_inputs: Optional[Callable[[Any], None]] = None):
    """Run the calibration node on ``args.topic`` until a fit is committed and saved.

    Checks the topic (and ``check_inputs(node)``, the mode's other inputs), starts
    ``calibration_node`` as :data:`NODE` under ``args.namespace`` with ``params`` (logs in
    ``log_dir``), shows its status on ``display`` until ``done(status)``, Enter, Ctrl-C or
    ``args.timeout`` [s], then commits the fit and saves it as ``out``. Return (the last
    CalibrationStatus or None, the CalibrationResult, the SaveCalibration response), or None
    when interrupted while committing (the command then exits 130). MagcalError for a graph
    error or a failed commit (with ``args.json`` its message is printed as a JSON object too).
    """
    ns = '/' + args.namespace.strip('/') if args.namespace.strip('/') else ''
    with client_node('magcal_calibrate_client') as node:
        check_topic(node, args.topic, args.topic_wait)
        if check_inputs is not None:
            check_inputs(node)
        names = {f'{n_ns.rstrip("/")}/{n}' for n, n_ns in node.get_node_names_and_namespaces()}
        if f'{ns}/{NODE}' in names:
            raise MagcalError(f'a node {ns}/{NODE} is already running on this domain: give '
                              'another --namespace')
        proc = NodeProcess(NODE, 'magcal_node', 'calibration_node',
                           ros_args(NODE, ns, params, {'magnetic_field': args.topic}),
                           log_dir, env=dict(os.environ))
        try:
            with deferred_interrupts():
                status = _follow(node, proc, args, ns, display, done)
                try:
                    result, saved = commit(node, proc, ns, out)
                except MagcalError as err:
                    if args.json:   # scripts get an object either way
                        print(json.dumps({'success': False, 'message': str(err)}))
                    raise
        except KeyboardInterrupt:
            print('\nmagcal calibrate: interrupted: no calibration', file=sys.stderr)
            return None
        except GraphError as err:
            raise MagcalError(str(err)) from None
        finally:
            proc.stop()
    return status, result, saved


def _follow(node, proc: NodeProcess, args: argparse.Namespace, ns: str, display: Display,
            done: Callable[[Any], bool]):
    """Show the status until ``done(status)``, Enter, Ctrl-C or the time-out; return it."""
    from magcal_msgs.msg import CalibrationStatus

    latest = {}
    node.create_subscription(CalibrationStatus, f'{ns}/{NODE}/status',
                             lambda m: latest.__setitem__('status', m), 10)
    service = f'{ns}/{NODE}/get_calibration'
    spin_until(node, lambda: service_available(node, service), 30.0, service,
               proc.check_running)
    deadline = time.monotonic() + args.timeout
    try:
        while time.monotonic() < deadline:
            proc.check_running()
            spin_for(node, 0.1)
            status = latest.get('status')
            if status is None:
                continue
            display.show(status)
            if done(status) or enter_pressed():
                break
    except KeyboardInterrupt:
        print('\nmagcal calibrate: fitting with the samples so far', file=sys.stderr)
    status = latest.get('status')
    if status is not None:
        display.show(status, force=True)
    return status
