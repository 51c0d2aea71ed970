"""``magcal replay BAG``: play a recorded session into a calibration node and print its fit.

An orbit session's bag is played into the session's own collector instead and fitted as
``magcal session --scenario orbit --bag BAG --replay`` does.

Starts a calibration node as a child process (``--target NODE`` uses a running one instead,
after resetting it), plays the bag into it over DDS (``--rate R`` scales the recorded timing;
``--rate 0`` is flow-controlled and lossless, see :mod:`magcal_node.nodes.bag_player`), asks the
node's ``~/get_calibration`` and prints the result (``--json``: the same JSON object as
``magcal fit --json``). The node runs on wall time (``use_sim_time`` false): the calibration
only uses the messages' header stamps, so no ``/clock`` is needed. Exit status 0 when the fit
succeeded and the node's counts equal the bag's (no message lost).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

from ..ingest.bags import read_recording
from ..calibration import METHODS, MODELS, format_summary
from ..calibration.errors import MagcalError
from .ros_graph import GraphError, NodeProcess, call_service, client_node, ros_args

HELP = 'play a recorded session bag into a calibration node and print its calibration'

#: Parameters of a calibration node that shape its accumulator (the shadow copies them).
ACCUMULATOR_PARAMETERS = ('extra_settle_s', 'outlier_cut', 'min_readings_per_step', 'frame_id')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the replay's options."""
    parser.add_argument('bag', type=pathlib.Path, help='bag directory, .mcap or .db3 file')
    parser.add_argument('--rate', type=float, default=0.0,
                        help='playback speed factor of the recorded timing; 0 (default): as '
                             'fast as the node takes messages without losing any')
    parser.add_argument('--topic', help='the MagneticField topic to replay, when the bag '
                                        'holds several magnetometers')
    parser.add_argument('--namespace', default='',
                        help='namespace of the calibration node started for the replay')
    parser.add_argument('--target', metavar='NODE',
                        help='replay into this running calibration node (fully qualified '
                             'name, e.g. /calibration_node) instead of starting one; its '
                             'samples are reset first')
    parser.add_argument('--model', choices=list(MODELS), default='linear12')
    parser.add_argument('--method', choices=list(METHODS), default='auto')
    parser.add_argument('--json', action='store_true',
                        help='print the result as one JSON object (as magcal fit --json)')
    parser.add_argument('--timeout', type=float, default=60.0,
                        help='wall seconds to wait for the node to come up (default 60; an '
                             "orbit session's bag: for the whole replay, plus 10 ms a "
                             'message)')
    parser.add_argument('--log-dir', type=pathlib.Path,
                        help="where the node's log goes (default: a temporary directory)")


def _namespace(text: str) -> str:
    text = text.strip('/')
    return f'/{text}' if text else ''


def _wait_for_node(node, fqn: str, process: NodeProcess | None, timeout: float) -> None:
    from .ros_graph import service_available, spin_for

    end = time.monotonic() + timeout
    while not service_available(node, f'{fqn}/get_calibration'):
        if process is not None and process.exited() is not None:
            tail = process.log_tail(3).replace('\n', ' | ')
            raise GraphError(f'the calibration node exited with status {process.exited()} '
                             f'(log {process.log_path}: {tail})')
        if time.monotonic() > end:
            raise GraphError(f'{fqn}/get_calibration did not come up within {timeout:.0f} s '
                             '(is the node running, on this ROS_DOMAIN_ID?)')
        spin_for(node, 0.05)


def _target_accumulator(node, fqn: str):
    """Return a StepAccumulator configured like the running node's (its parameters)."""
    from rcl_interfaces.srv import GetParameters

    from ..ingest.accumulator import StepAccumulator

    response = call_service(node, GetParameters, f'{fqn}/get_parameters',
                            GetParameters.Request(names=list(ACCUMULATOR_PARAMETERS)))
    values = {}
    for name, value in zip(ACCUMULATOR_PARAMETERS, response.values):
        values[name] = {1: value.bool_value, 2: value.integer_value, 3: value.double_value,
                        4: value.string_value}.get(value.type)
    return StepAccumulator(**{k: v for k, v in values.items() if v is not None})


def run(args: argparse.Namespace) -> int:
    """Replay the bag; print the node's calibration; return 0 on a lossless successful fit."""
    from std_srvs.srv import Trigger

    from magcal_msgs.srv import GetCalibration

    from ..nodes.bag_player import BagPlayer, default_topics, discover_topics
    from ..ros.conversions import calibration_from_msg

    if args.rate < 0:
        raise MagcalError(f'--rate must be >= 0, got {args.rate}')
    from ..ingest.orbit_streams import is_orbit_bag

    if is_orbit_bag(args.bag):
        return _replay_orbit(args)
    recording = read_recording(args.bag, args.topic)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    process = None
    if args.target is None:
        namespace = _namespace(args.namespace)
        fqn = f'{namespace}/calibration_node'
        log_dir = args.log_dir or pathlib.Path(tempfile.mkdtemp(prefix='magcal-replay-'))
        # A bag with a scalar reference (an Ørsted session) is fitted against it, as offline.
        params = {'use_sim_time': False, 'reliable_input': True, 'model': args.model,
                  'method': args.method, 'reference': recording.reference}
        process = NodeProcess('calibration_node', 'magcal_node', 'calibration_node',
                              ros_args('calibration_node', namespace=namespace, params=params),
                              log_dir, env=dict(os.environ))
    else:
        fqn = '/' + args.target.strip('/')

    def check() -> None:
        if process is not None and process.exited() is not None:
            raise GraphError(f'the calibration node exited with status {process.exited()} '
                             f'(log {process.log_path})')

    try:
        with client_node('magcal_replay') as node:
            _wait_for_node(node, fqn, process, args.timeout)
            if process is None:
                topics = discover_topics(node, fqn)
                shadow = _target_accumulator(node, fqn)
                reset = call_service(node, Trigger, f'{fqn}/reset', Trigger.Request())
                if not reset.success:
                    raise GraphError(f'{fqn}/reset failed: {reset.message}')
            else:
                topics = default_topics(fqn)
                shadow = None
            player = BagPlayer(node, recording, topics, shadow=shadow, check=check)
            player.wait_matched(args.timeout)
            report = player.play(args.rate)
            # A fit of everything the node took: its automatic fit may have come before the
            # last temperatures and scalar readings, which travel on their own topics (the
            # lossless check has waited until the node counts every one of them).
            response = call_service(node, GetCalibration, topics.get_calibration,
                                    GetCalibration.Request(refit=report.lossless),
                                    timeout=120.0)
    finally:
        if process is not None:
            process.stop()
    rate = (report.published / report.wall_s) if report.wall_s > 0 else float('inf')
    print(f'magcal replay: {report.published} messages of {args.bag} into {fqn} in '
          f'{report.wall_s:.2f} s ({rate:.0f}/s); node: {report.node or "no status"}; '
          f'bag: {report.expected}', file=sys.stderr)
    if not report.lossless:
        print('magcal replay: error: the node did not take every message as the bag holds them'
              f' (node {report.node}, bag {report.expected}); try --rate 0', file=sys.stderr)
    if not response.calibration.parameter_names and not response.success:
        raise MagcalError(f'the node has no calibration: {response.message}')
    result = calibration_from_msg(response.calibration)
    if args.json:
        print(json.dumps(result.to_json_dict()))
    else:
        print(format_summary(result))
    return 0 if response.success and report.lossless else 1


def _replay_orbit(args: argparse.Namespace) -> int:
    """Play an orbit session's bag over DDS into the session's collector, then fit it."""
    from .orbit_bag import format_result, replay_orbit_bag

    if args.target is not None:
        raise MagcalError("--target: an orbit session's bag is fitted by its collector, not "
                          'by a calibration node')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    domain = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    result = replay_orbit_bag(args.bag, domain, args.timeout)
    print(json.dumps(result) if args.json else format_result(result))
    return 0 if result['success'] else 1
