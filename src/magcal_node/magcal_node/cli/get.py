"""``magcal get``: ask a running calibration node for its current coefficients."""

from __future__ import annotations

import argparse
import json

from ..calibration import format_summary
from .ros_graph import call_service, client_node

HELP = 'print the current coefficients of a running calibration node'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``get``."""
    parser.add_argument('--namespace', default='',
                        help='namespace of the calibration node (default: the global one)')
    parser.add_argument('--node', default='calibration_node',
                        help='name of the calibration node (default calibration_node)')
    parser.add_argument('--refit', action='store_true',
                        help='fit again from the samples accumulated so far')
    parser.add_argument('--method', default='', help='estimator for --refit')
    parser.add_argument('--timeout', type=float, default=10.0,
                        help='seconds to wait for the node to answer (default 10)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')


def service_name(namespace: str, node: str) -> str:
    """Return the fully qualified name of the node's ``get_calibration`` service."""
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return f'{ns}/{node}/get_calibration'


def run(args: argparse.Namespace) -> int:
    """Call the service and print the answer; return 0 exactly when it succeeded."""
    from magcal_msgs.srv import GetCalibration

    from ..ros.conversions import calibration_from_msg

    name = service_name(args.namespace, args.node)
    with client_node('magcal_get') as node:
        response = call_service(node, GetCalibration, name,
                                GetCalibration.Request(refit=args.refit, method=args.method),
                                timeout=args.timeout)
    if not response.calibration.model or not response.calibration.parameter_names:
        # No fit: the node says what is missing or what went wrong.
        if args.json:
            print(json.dumps({'success': False, 'message': response.message}))
        else:
            print(f'magcal get: {name}: {response.message}')
        return 1
    result = calibration_from_msg(response.calibration)
    if args.json:
        print(json.dumps(result.to_json_dict()))
    else:
        print(format_summary(result))
    return 0 if response.success else 1
