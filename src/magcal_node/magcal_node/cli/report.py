"""``magcal report``: figures and an HTML page of a calibration, for a file of samples.

Without ``--calibration`` the file is fitted exactly as ``magcal fit`` fits it (same options,
same defaults, :func:`load_and_fit`); with it, that calibration is applied to the file. With
``--reference-certificate`` the page carries the uncertainty budget, as ``magcal fit`` prints
it.
"""

from __future__ import annotations

import argparse

from ..calibration import load_calibration, METHODS, MODELS
from ..calibration.errors import MagcalError
from ..calibration.units import TESLA_PER_UNIT
from ..ingest.certificate_file import budget_outputs, load_certificate
from .fit import add_certificate_argument, load_and_fit, load_file
from ..field.reference_field import add_site_arguments, FIELD_HELP, reference_modulus

HELP = 'write PNG figures and an HTML page (index.html) of a calibration of a file'

DEFAULT_MODEL = 'linear12'
DEFAULT_METHOD = 'auto'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``magcal report``."""
    parser.add_argument('file', metavar='FILE', help='samples, as `magcal fit` reads them: a '
                        'rosbag2 session bag (directory, .mcap, .db3) or a CSV with t,bx,by,bz'
                        '[,ref_x,ref_y,ref_z][,ref_f][,temp_sensor,temp_electronics] columns')
    parser.add_argument('--calibration', metavar='CAL.yaml',
                        help='report this calibration applied to FILE (default: fit FILE as '
                        '`magcal fit` does)')
    parser.add_argument('--out', metavar='DIR', default='report',
                        help='output folder, created if needed (default report/)')
    parser.add_argument('--model', choices=tuple(MODELS), default=None,
                        help=f'calibration model when fitting (default {DEFAULT_MODEL})')
    parser.add_argument('--method', choices=METHODS, default=None,
                        help=f'estimator when fitting (default {DEFAULT_METHOD}: vector with '
                        'reference vectors, else scalar)')
    parser.add_argument('--units', default='T', help='unit of bx,by,bz: '
                        + '|'.join(TESLA_PER_UNIT) + ' (default T)')
    parser.add_argument('--field', metavar='VALUE|igrf', help=FIELD_HELP)
    add_site_arguments(parser)
    parser.add_argument('--topic', help='the MagneticField topic of a bag with several')
    parser.add_argument('--no-robust', action='store_true',
                        help='plain least squares when fitting (as `magcal fit --no-robust`)')
    add_certificate_argument(parser)
    parser.add_argument('--dpi', type=int, default=100,
                        help='resolution of the PNG figures (default 100)')


def run(args: argparse.Namespace) -> int:
    """Fit (or load the calibration), write the report; 0 unless the fit failed."""
    from .. import report  # matplotlib loads only for this subcommand

    if args.dpi < 10 or args.dpi > 600:
        raise MagcalError(f'--dpi must be between 10 and 600, got {args.dpi}')
    report.check_output_dir(args.out)   # refuse a bad --out before the work
    from ..ingest.orbit_streams import is_orbit_bag

    if is_orbit_bag(args.file):
        return _orbit_report(args)
    certificate = (load_certificate(args.reference_certificate)
                   if args.reference_certificate else None)
    if args.calibration:
        if args.model is not None or args.method is not None or args.no_robust:
            raise MagcalError('--model, --method and --no-robust choose a fit: with '
                              '--calibration that calibration is used as it is')
        result = load_calibration(args.calibration)
        data = load_file(args.file, args.units, args.topic)
        field, _ = reference_modulus(args.field, args.site, args.date, data.time)
    else:
        data, result = load_and_fit(args.file, args.units, args.field,
                                    args.model or DEFAULT_MODEL,
                                    args.method or DEFAULT_METHOD, not args.no_robust,
                                    args.topic, args.site, args.date)
        field, _ = reference_modulus(args.field, args.site, args.date, data.time)
    budget, _ = budget_outputs(result, certificate, args.reference_certificate or '',
                               data=data)
    built = report.build_report(data, result, field=field, source=str(args.file),
                                calibration_source=args.calibration, budget=budget)
    written = report.write_report(built, args.out, dpi=args.dpi)
    for name, figure in built.figures.items():
        if figure is None:
            print(f'{name}: {built.captions[name]}')
    print(f'wrote {len(written)} files to {args.out}: open {written[-1]}')
    if not result.success:
        print(f'the calibration FAILED: {result.message}')
        return 1
    return 0


def _orbit_report(args: argparse.Namespace) -> int:
    """Report an orbit session's bag: its windows' parameters over time, with error bars."""
    from ..report.windows import write_windows_report
    from .orbit_bag import fit_orbit_bag

    result = fit_orbit_bag(args.file)
    written = write_windows_report(result, args.out)
    print(f'wrote {len(written)} files to {args.out}: open {written[-1]}')
    return 0 if result['success'] else 1
