"""``magcal calibrate --attitude TOPIC``: calibrate a vehicle's magnetometer in operation.

The vehicle's attitude (``sensor_msgs/msg/Imu`` and the other types of
:data:`~magcal_node.ingest.attitude_messages.ATTITUDE_TYPES`) and IGRF-14 at its position
(``--position``, a NavSatFix topic, or ``--site``) give the field vector of every reading in the
body frame; ``--current`` channels (a BatteryState's current, or ``TOPIC:FIELD``) are the
stray field's regressors. It checks the topics' types on the graph, starts a calibration node
with ``reference:=attitude`` as a child process and shows what the vehicle must still do
(the node's guidance, from its latest fit): turn through more attitudes while offsets or
gains are undetermined, run the motors up and down while a coupling or a delay is. It fits
once nothing is undetermined, on Enter, on Ctrl-C or at ``--timeout``, commits the fit,
has the node save the YAML (``--out``) and prints it (the saved file: its interference terms,
mounting and held-out figures included). Exit 0 exactly when a calibration was committed and
written.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

from ..calibration import format_summary, load_calibration
from ..calibration.errors import MagcalError
from ..field.geomagnetic import parse_date, parse_site
from ..ingest.attitude_messages import ATTITUDE_TYPES, BATTERY_STATE, NAV_SAT_FIX, parse_channel
from ..ingest.attitude_samples import READY
from .fit_operation import add_bias_arguments, bias_options, DEFAULT_FIELD_MODEL_STD_NT
from .live_view import cell_directions, Display, next_turn, run_calibration_node
from .ros_graph import spin_for


def add_attitude_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of the attitude mode of ``calibrate``."""
    parser.add_argument('--attitude', metavar='TOPIC',
                        help="calibrate in operation against the vehicle's attitude on TOPIC "
                             f'({", ".join(ATTITUDE_TYPES)}) and IGRF-14 at --position or '
                             '--site (no --field)')
    parser.add_argument('--current', action='append', default=[], metavar='TOPIC[:FIELD]',
                        help='with --attitude: a current channel, a stray-field regressor: '
                             f'TOPIC ({BATTERY_STATE}: its current [A]) or TOPIC:FIELD (a '
                             'numeric field of any message); repeatable')
    parser.add_argument('--position', metavar='TOPIC',
                        help=f'with --attitude: the {NAV_SAT_FIX} topic (IGRF-14 at each fix); '
                             'else --site')
    parser.add_argument('--attitude-std', type=float, default=0.3, metavar='DEG',
                        help="with --attitude: the attitude's 1-sigma error per axis [deg] "
                             '(default 0.3)')
    parser.add_argument('--field-model-std', type=float, default=DEFAULT_FIELD_MODEL_STD_NT,
                        metavar='NT',
                        help="with --attitude: the field model's 1-sigma error per component "
                             f'[nT] (default {DEFAULT_FIELD_MODEL_STD_NT:g}: IGRF-14 plus a '
                             'typical crustal field)')
    add_bias_arguments(parser)
    parser.add_argument('--max-delay', type=float, default=1.0, metavar='S',
                        help='with --attitude: the longest delay of a channel [s] (default 1)')
    parser.add_argument('--until-stopped', action='store_true',
                        help='with --attitude: fit on Enter, Ctrl-C or --timeout only, not once '
                             'nothing is undetermined (the whole flight)')
    parser.add_argument('--reliable', action='store_true',
                        help='with --attitude: reliable QoS on every input (a recorded session: '
                             'the fit holds every message the bag does)')


def _validate(args: argparse.Namespace) -> dict:
    """Return the node's parameters of the options (MagcalError, one line, if bad)."""
    if args.field is not None:
        raise MagcalError('--attitude fits against IGRF-14 at --position or --site: --field '
                          'does not apply')
    if args.position is None and args.site is None:
        raise MagcalError('--attitude needs the position: --position TOPIC (a NavSatFix) or '
                          '--site LAT,LON[,ALT]')
    if not args.timeout > 0.0 or not args.topic_wait > 0.0:
        raise MagcalError('--timeout and --topic-wait must be positive')
    if not (0.0 <= args.attitude_std <= 90.0 and 0.0 <= args.field_model_std <= 1e6
            and 0.0 <= args.max_delay <= 60.0):
        raise MagcalError('--attitude-std is 0..90 deg, --field-model-std 0..1e6 nT, '
                          '--max-delay 0..60 s')
    bias_std, bias_time = bias_options(args)
    out_dir = args.out.resolve().parent
    if not out_dir.is_dir():
        raise MagcalError(f'--out {args.out}: directory {out_dir} does not exist')
    params = {'reference': 'attitude', 'attitude_topic': _topic(args.attitude),
              'attitude_std_deg': float(args.attitude_std),
              'field_model_std_T': float(args.field_model_std) * 1e-9,
              'max_delay_s': float(args.max_delay), 'reliable_input': bool(args.reliable),
              'output_dir': str(out_dir), 'output_file': args.out.name}
    try:
        channels = [parse_channel(text) for text in args.current]
        if args.site is not None:
            site = parse_site(args.site)
            params.update(site_latitude_deg=site.latitude_deg,
                          site_longitude_deg=site.longitude_deg,
                          site_altitude_m=site.altitude_m)
        if args.date:
            params['date'] = parse_date(args.date).isoformat()
    except ValueError as err:
        raise MagcalError(str(err)) from err
    if args.attitude_bias_std is not None:
        params['attitude_bias_std_deg'] = [float(v) for v in bias_std]
    if args.attitude_bias_time is not None:
        params['attitude_bias_time_s'] = float(bias_time)
    if channels:
        params['current_topics'] = [_topic(c.topic) + ('' if c.type_name else f':{c.field}')
                                    for c in channels]
    if args.position is not None:
        params['position_topic'] = _topic(args.position)
    args.topic = _topic(args.topic)
    return params


def _topic(text: str) -> str:
    return '/' + str(text).strip().lstrip('/')


def _wait_for(node, topic: str, wait_s: float) -> list[str]:
    """Return the types of ``topic`` once it is on the graph ([] after ``wait_s``)."""
    end = time.monotonic() + wait_s
    while True:
        kinds = dict(node.get_topic_names_and_types()).get(topic, [])
        if kinds or time.monotonic() > end:
            return kinds
        spin_for(node, 0.1)


def check_attitude_topics(node, params: dict, args: argparse.Namespace) -> None:
    """Check the attitude, position and current topics on the graph; set ``attitude_type``.

    Raise MagcalError (one line) for a topic missing or of another type, naming the topics
    of the types it takes.
    """
    domain = os.environ.get('ROS_DOMAIN_ID', '0')
    topic = params['attitude_topic']
    kinds = _wait_for(node, topic, args.topic_wait)
    readable = [k for k in kinds if k in ATTITUDE_TYPES]
    if not readable:
        types = dict(node.get_topic_names_and_types())
        seen = sorted(t for t, ks in types.items() if any(k in ATTITUDE_TYPES for k in ks))
        what = (f'is {", ".join(kinds)}, not an attitude type ({", ".join(ATTITUDE_TYPES)})'
                if kinds else f'is not on the graph (ROS_DOMAIN_ID={domain})')
        raise MagcalError(f'attitude topic {topic} {what}; attitude topics seen: '
                          f'{", ".join(seen) if seen else "none"}')
    params['attitude_type'] = readable[0]
    expected = [(t, NAV_SAT_FIX, 'position') for t in [params.get('position_topic')] if t]
    for channel in (parse_channel(text) for text in args.current):
        expected.append((_topic(channel.topic), channel.type_name, 'current'))
    for name, kind, role in expected:
        kinds = _wait_for(node, name, args.topic_wait)
        if not kinds:
            raise MagcalError(f'{role} topic {name} is not on the graph '
                              f'(ROS_DOMAIN_ID={domain})')
        if kind and kind not in kinds:
            raise MagcalError(f'{role} topic {name} is {", ".join(kinds)}, not {kind}')


def ready(status) -> bool:
    """Whether the node's latest fit left nothing undetermined (the status says so)."""
    return status.state == 'done' and READY in status.message


class _AttitudeDisplay(Display):
    """The live view of the attitude mode: the body-frame field directions and the guidance."""

    def line(self, status) -> str:
        """Return the progress line of a CalibrationStatus."""
        cells = sum(1 for c in status.coverage_cells if c)
        return (f'field directions in the body frame {cells}/48 cells, readings kept '
                f'{status.samples}  {status.state}')

    def show(self, status, force: bool = False) -> None:
        """Show the map, the line and what to do next (as :class:`Display` paces it)."""
        now = time.monotonic()
        if not force and now - self._last < (0.2 if self.interactive else 2.0):
            return
        self._last = now
        turn = next_turn(status) or (
            'ready: nothing undetermined' if ready(status) else status.message.rsplit('; ')[-1])
        if not self.interactive:
            print(f'{self.line(status)}; next: {turn}', file=sys.stderr, flush=True)
            return
        from ..display.coverage_map import coverage_map_text

        text = (coverage_map_text(cell_directions(status.coverage_cells)) + '\n'
                + self.line(status) + f'\nnext: {turn}'
                + '\n(Enter: fit now; Ctrl-C: fit with what there is)')
        up = f'\x1b[{self._lines}F' if self._lines else ''
        print(up + '\n'.join(row + '\x1b[K' for row in text.splitlines()),
              file=sys.stderr, flush=True)
        self._lines = text.count('\n') + 1


def run_attitude(args: argparse.Namespace) -> int:
    """Run the calibration in operation; return 0 when a calibration was committed and written."""
    params = _validate(args)
    log_dir = args.log_dir or pathlib.Path(tempfile.mkdtemp(prefix='magcal-calibrate-'))
    out = args.out.resolve()
    ran = run_calibration_node(
        args, params, log_dir, out, _AttitudeDisplay(sys.stderr.isatty() and not args.json, 1.0),
        lambda status: ready(status) and not args.until_stopped,
        lambda node: check_attitude_topics(node, params, args))
    if ran is None:
        return 130
    status, _, saved = ran
    return _print(args, saved, status)


def _print(args: argparse.Namespace, saved, status) -> int:
    """Print the saved calibration (human or JSON); return the exit code.

    From the file the node saved, so that what is printed is what was written: its
    interference terms, mounting and held-out figures included (the Calibration message
    carries their parameters only).
    """
    result = load_calibration(saved.path)
    guidance = next_turn(status).split('; ') if status is not None and next_turn(status) else []
    if args.json:
        out = result.to_json_dict()
        cells = [] if status is None else [int(c) for c in status.coverage_cells]
        out.update(path=saved.path, guidance=guidance, coverage_cells=cells)
        print(json.dumps(out))
        return 0 if result.success else 1
    print(format_summary(result))
    if guidance:
        print('still undetermined when it was fitted: ' + '; '.join(guidance))
    print(saved.message)
    return 0 if result.success else 1
