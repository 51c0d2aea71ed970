"""``magcal export``: write a calibration as an autopilot's or a ROS node's parameter file."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys

from ..calibration import load_calibration
from ..calibration.files.atomic_file import write_text_atomic
from ..deploy.export import export, ExportError, FORMATS

HELP = ('export a calibration for ArduPilot, PX4, imu_filter_madgwick or the '
        'magnetometer_corrector node')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``magcal export``."""
    parser.add_argument('calibration', metavar='CAL.yaml', help='calibration file written by '
                        'magcal fit, magcal session or ~/save_calibration')
    parser.add_argument('--format', required=True, choices=FORMATS, help='ardupilot: .param '
                        '(COMPASS_OFS/DIA/ODI, mG); px4: QGC .params (CAL_MAG0_*, gauss); '
                        'madgwick: imu_filter_madgwick mag_bias (T); ros-params: '
                        'magnetometer_corrector params')
    parser.add_argument('--out', metavar='FILE', help='write the file here (default: stdout)')
    parser.add_argument('--orientation', type=int, metavar='N',
                        help='ardupilot: COMPASS_ORIENT N (the numbers are turned into the '
                        'rotated frame); px4: CAL_MAG0_ROT N')
    parser.add_argument('--json', action='store_true', help='print one JSON object (with '
                        'the file text when there is no --out)')


def run(args: argparse.Namespace) -> int:
    """Export, write or print the file, report what the format lost; return 0."""
    if args.out and Path(args.out).resolve() == Path(args.calibration).resolve():
        raise ExportError(f'--out {args.out} is the calibration file itself: refusing to '
                          'overwrite it')
    result = load_calibration(args.calibration)
    out = export(result, args.format, args.calibration, args.orientation)
    if args.out:
        write_text_atomic(args.out, out.text, error=ExportError)
    for line in out.lost:
        print(f'magcal export: warning: lost: {line}', file=sys.stderr)
    for line in out.notes:
        print(f'magcal export: note: {line}', file=sys.stderr)
    if args.json:
        print(json.dumps({'success': True, 'format': out.format, 'out': args.out,
                          'parameters': out.parameters, 'lost': out.lost, 'notes': out.notes,
                          **({} if args.out else {'text': out.text})}, allow_nan=False))
    elif args.out:
        print(f'wrote {args.out} ({out.format}, {len(out.parameters)} parameters)')
    else:
        sys.stdout.write(out.text)
    return 0
