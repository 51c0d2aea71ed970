"""``magcal calibrate``: calibrate a robot's magnetometer live, turned by hand, no coil.

Joins the user's own ROS domain (``ROS_DOMAIN_ID`` and the discovery settings as they are),
checks that ``--topic`` is a ``sensor_msgs/msg/MagneticField`` topic, starts a calibration
node with ``steps:=free`` on it as a child process, and shows the coverage (a map and a bar on
a terminal, plain lines otherwise) with the direction to turn next. It fits once the coverage
reaches ``--coverage``, on Enter, or on Ctrl-C with what it has; commits the fit through
``~/get_calibration``, has the node save the YAML (``--out``) and prints the coefficients with
their sigma and the expected heading error in degrees
(:mod:`magcal_node.calibration.metrology.heading`) at the site's inclination (IGRF-14 at
``--site``, or ``--inclination``; without either it cannot be given). With
``--reference-certificate`` (a ``kind: modulus`` certificate for the ``--field`` given, or a scalar
one) the node gives every fit its uncertainty budget, saved with the calibration, and the summary
prints it. Exit 0 exactly when a calibration was committed and written.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import tempfile
from typing import Optional

from ..calibration import format_summary
from ..calibration.errors import MagcalError
from ..calibration.metrology.heading import heading_error_deg, heading_noise_deg
from ..field.reference_field import add_site_arguments, FIELD_HELP, reference_modulus
from ..ingest.certificate_file import budget_outputs, load_certificate
from .calibrate_attitude import add_attitude_arguments, run_attitude
from .fit import add_certificate_argument
from .live_view import Display, run_calibration_node, TOPIC_WAIT_S

HELP = ("calibrate a robot's magnetometer live: turn it by hand in the Earth's field "
        "(no coil; any sensor_msgs/MagneticField topic), or a vehicle's in operation "
        'against its attitude (--attitude)')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``calibrate``."""
    parser.add_argument('--topic', default='/imu/mag',
                        help='the sensor_msgs/MagneticField topic (default /imu/mag)')
    parser.add_argument('--field', help=FIELD_HELP + ' (required, but with --attitude)')
    add_site_arguments(parser)
    parser.add_argument('--inclination', type=float, metavar='DEG',
                        help='with a constant --field: the inclination (dip) at the site '
                             '[deg, positive down], for the heading error and the words '
                             'up/down (with --field igrf IGRF gives it)')
    parser.add_argument('--namespace', default='',
                        help='namespace of the calibration node it starts (default: global)')
    parser.add_argument('--coverage', type=float, default=0.9,
                        help='fit once this fraction of the 48 direction cells holds samples '
                             '(default 0.9)')
    parser.add_argument('--out', type=pathlib.Path, default=pathlib.Path('calibration.yaml'),
                        help='calibration file to write (default calibration.yaml)')
    parser.add_argument('--json', action='store_true',
                        help="print one JSON object (the fit's, plus heading_error_deg and "
                             'coverage)')
    parser.add_argument('--topic-wait', type=float, default=TOPIC_WAIT_S,
                        help='wall seconds to wait for --topic to appear on the graph '
                             f'(default {TOPIC_WAIT_S:g}; longer when the sensor starts too)')
    parser.add_argument('--timeout', type=float, default=1800.0,
                        help='fit with what it has after this many wall seconds (default 1800)')
    parser.add_argument('--log-dir', type=pathlib.Path,
                        help="where the calibration node's log goes (default: a temporary "
                             'directory)')
    add_certificate_argument(parser)
    add_attitude_arguments(parser)


def _reference(args: argparse.Namespace) -> tuple[float, Optional[float], Optional[str]]:
    """Return (modulus [T], inclination [deg] or None, the IGRF note) of the options."""
    if args.field is None:
        raise MagcalError('give the field modulus: --field 50uT, or --field igrf --site '
                          'LAT,LON[,ALT] (the fit scales the sensor to it)')
    modulus, note = reference_modulus(args.field, args.site, args.date)
    if not (modulus is not None and 0.0 < modulus < 1e-2):
        raise MagcalError(f'--field must be igrf or between 0 and 10 mT, got {args.field}')
    inclination = args.inclination
    if inclination is not None and not abs(inclination) <= 90.0:
        raise MagcalError(f'--inclination must be within -90..90 deg, got {inclination}')
    if note is not None:
        import datetime

        from ..field.geomagnetic import igrf_ned, parse_date, parse_site

        when = (parse_date(args.date) if args.date
                else datetime.datetime.now(datetime.timezone.utc).date())
        ned = igrf_ned(parse_site(args.site), when)
        inclination = math.degrees(math.atan2(ned[2], math.hypot(ned[0], ned[1])))
    return modulus, inclination, note


def _validate(args: argparse.Namespace) -> tuple[float, Optional[float], Optional[str]]:
    if not 0.0 < args.coverage <= 1.0:
        raise MagcalError(f'--coverage must be in (0, 1], got {args.coverage}')
    if not args.timeout > 0.0:
        raise MagcalError(f'--timeout must be positive, got {args.timeout}')
    if not args.topic_wait > 0.0:
        raise MagcalError(f'--topic-wait must be positive, got {args.topic_wait}')
    out_dir = args.out.resolve().parent
    if not out_dir.is_dir():
        raise MagcalError(f'--out {args.out}: directory {out_dir} does not exist')
    args.topic = '/' + args.topic.strip().lstrip('/')
    args.certificate = _certificate(args)
    return _reference(args)


def _certificate(args: argparse.Namespace):
    """Return the ``--reference-certificate`` (None without one); refuse a coil's."""
    if not args.reference_certificate:
        return None
    certificate = load_certificate(args.reference_certificate)
    if certificate.kind == 'coil':
        raise MagcalError(f'--reference-certificate {args.reference_certificate}: a coil '
                          'certificate is for a vector fit, and magcal calibrate fits against '
                          'the field modulus: give a modulus certificate (or a scalar one)')
    return certificate


def run(args: argparse.Namespace) -> int:
    """Run the live calibration; return 0 when a calibration was committed and written."""
    if args.attitude is not None:
        if args.reference_certificate:
            raise MagcalError('--reference-certificate: a fit in operation (--attitude) has '
                              'no certificate budget (its reference is the field model and '
                              'the attitude)')
        return run_attitude(args)
    field, inclination, note = _validate(args)
    if note and not args.json:
        print(f'magcal calibrate: {note}', file=sys.stderr)
    log_dir = args.log_dir or pathlib.Path(tempfile.mkdtemp(prefix='magcal-calibrate-'))
    out = args.out.resolve()
    params = {'steps': 'free', 'reference': 'field', 'field_T': float(field),
              'output_dir': str(out.parent), 'output_file': out.name}
    if inclination is not None:
        params['inclination_deg'] = float(inclination)
    if args.certificate is not None:
        params['reference_certificate'] = str(pathlib.Path(args.reference_certificate).resolve())
    ran = run_calibration_node(
        args, params, log_dir, out, Display(sys.stderr.isatty() and not args.json, args.coverage),
        lambda status: status.coverage >= args.coverage - 1e-9)
    if ran is None:
        return 130
    status, result, saved = ran
    return _print(args, result, saved, status, field, inclination)


def _print(args, result, saved, status, field: float, inclination: Optional[float]) -> int:
    heading = noise = None
    why = ''
    if inclination is None:
        why = ('no heading error: the inclination is unknown (give --inclination DEG, or '
               '--field igrf --site)')
    else:
        try:
            heading = heading_error_deg(result, field, inclination)
            noise = heading_noise_deg(result, field, inclination)
        except MagcalError as err:
            why = f'no heading error: {err}'
    cells = [int(c) for c in status.coverage_cells] if status is not None else []
    budget, keys = budget_outputs(result, args.certificate, args.reference_certificate or '')
    if args.json:
        out = {**result.to_json_dict(), **(keys if budget is not None else {})}
        out.update(heading_error_deg=heading, heading_noise_deg=noise,
                   inclination_deg=inclination, coverage_cells=cells, path=saved.path,
                   live_coverage=None if status is None else float(status.coverage))
        print(json.dumps(out))
    else:
        print(format_summary(result, budget))
        if heading is not None:
            print(f'heading error at inclination {inclination:.1f} deg: {heading:.2f} deg '
                  f'(1-sigma, from the calibration; one reading scatters {noise:.2f} deg)')
        else:
            print(why)
        print(saved.message)
    return 0 if result.success else 1
