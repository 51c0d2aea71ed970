"""``magcal session``'s scenarios: their nodes, their arguments and how those are checked.

The supervisor that starts the nodes and drives the session is :mod:`.command`; the
``tumble`` scenario's is :mod:`.tumble`, the ``drone`` scenario's :mod:`.drone`, the
``orbit`` scenario's :mod:`.orbit`.
"""

from __future__ import annotations

import argparse
import pathlib

from magcal_node.calibration import METHODS, MODELS
from magcal_node.calibration.errors import MagcalError
from magcal_node.calibration.units import parse_field
from magcal_node.cli.fit import add_certificate_argument
from magcal_node.ingest.certificate_file import load_certificate

from .site import parse_site_and_date

SCENARIOS = ('helmholtz', 'orsted', 'tumble', 'drone', 'orbit')

#: Names of the session's nodes (global namespace) and their packages and executables.
NODES = {
    'helmholtz_coil': ('helmholtz_sim', 'helmholtz_coil'),
    'magnetometer_driver': ('magcal_node', 'magnetometer_driver'),
    'calibration_node': ('magcal_node', 'calibration_node'),
}

#: The Ørsted scenario's nodes: the platform replaces the coil, plus the scalar reference.
ORSTED_NODES = {
    'rotating_platform': ('helmholtz_sim', 'rotating_platform'),
    'magnetometer_driver': ('magcal_node', 'magnetometer_driver'),
    'scalar_reference': ('helmholtz_sim', 'scalar_reference'),
    'calibration_node': ('magcal_node', 'calibration_node'),
}

#: Coil node parameters of its timing that a ``--coil-config`` may set besides its errors.
COIL_TIMING_PARAMETERS = ('settle_time_s', 'dwell_time_s')
#: The coil node's defaults of them [s] (helmholtz_coil.yaml).
COIL_SETTLE_S = 0.2
COIL_DWELL_S = 0.5

#: Defaults of the Ørsted scenario: 84 attitudes at 4 chamber plateaus (sensor zone /
#: electronics zone, degC). Four, returning to 10 degC, because with three plateaus that rise
#: with time the temperature and time terms are collinear at the plateau level.
ORSTED_ATTITUDES = 84
ORSTED_PLATEAUS = '10/30,40/15,25/40,10/20'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the session's options."""
    parser.add_argument('--sensor-config', type=pathlib.Path,
                        help='YAML sensor error model of the simulated magnetometer '
                             '(default: a LEMI-011B-class fluxgate)')
    parser.add_argument('--steps', type=int, default=200, help='field vectors (default 200)')
    parser.add_argument('--scenario', choices=SCENARIOS, default='helmholtz',
                        help='helmholtz (default): the coil session; orsted: the Orsted '
                             "scalar calibration on a rotating platform in the Earth's field; "
                             'tumble: a robot turned by hand, calibrated by magcal calibrate; '
                             'drone: a multirotor in flight, calibrated in operation by magcal '
                             'calibrate --attitude --current')
    parser.add_argument('--field',
                        help='helmholtz: modulus of the commanded field (default 50uT); '
                             'orsted: the scalar reference, default the simulated Overhauser '
                             'magnetometer, "igrf" the IGRF-14 modulus at the site as a '
                             'constant (no scalar magnetometer; good to ~1e-3..1e-2 in '
                             'scale), or a constant modulus such as 50.2uT')
    parser.add_argument('--site', default=None, metavar='LAT,LON[,ALT]',
                        help='orsted, tumble, drone: the site, degrees and metres (default '
                             '55.625,11.672,80: Brorfelde, Denmark)')
    parser.add_argument('--date', default=None, metavar='YYYY-MM-DD',
                        help='orsted, tumble, drone: date of the IGRF-14 evaluation (default '
                             'today, UTC)')
    parser.add_argument('--attitudes', type=int, default=ORSTED_ATTITUDES,
                        help=f'orsted: platform attitudes per plateau (default '
                             f'{ORSTED_ATTITUDES})')
    parser.add_argument('--plateaus', default=ORSTED_PLATEAUS, metavar='TS/TA,...',
                        help='orsted: chamber plateaus, sensor-zone/electronics-zone degC '
                             f'(default {ORSTED_PLATEAUS}; "25" for 25/25)')
    parser.add_argument('--plateau-settle', type=float, default=30.0, metavar='S',
                        help='orsted: thermal settling at each plateau [s of sim time] '
                             '(default 30)')
    parser.add_argument('--duration', type=float, metavar='S',
                        help='tumble: sim time the robot is turned for [s] (default 45); '
                             'drone: of the flight (default 90)')
    parser.add_argument('--speed', type=float,
                        help='simulated seconds per wall second (default 10: what this '
                             'kind of 2-core machine sustains without losing samples; '
                             'tumble: 5; drone: 4)')
    parser.add_argument('--rng-seed', type=int, default=0, help='RNG seed of the simulation noise')
    parser.add_argument('--model', choices=list(MODELS), default='linear12')
    parser.add_argument('--method', choices=list(METHODS), default='auto')
    parser.add_argument('--ideal-coil', action='store_true',
                        help='a coil without constant errors, non-orthogonality or residual '
                             'field (the commanded field is the field at the sensor)')
    parser.add_argument('--coil-config', type=pathlib.Path, metavar='YAML',
                        help="helmholtz: the simulated coil's errors and timing, a mapping of "
                             "the coil node's parameters (e.g. residual_drift_amplitude_T: "
                             '[5e-9, -4e-9, 3e-9]; SI units, ppm for the constants); unset '
                             'ones keep their defaults')
    add_certificate_argument(parser)
    from .drone import add_arguments as add_drone_arguments
    from .orbit import add_arguments as add_orbit_arguments

    add_drone_arguments(parser)
    add_orbit_arguments(parser)
    parser.add_argument('--out', type=pathlib.Path, default=pathlib.Path('calibration.yaml'),
                        help='calibration file to write (default calibration.yaml)')
    parser.add_argument('--json', action='store_true',
                        help='print the result as one JSON object (as magcal fit --json)')
    parser.add_argument('--domain-id', type=int,
                        help='ROS domain of the session (default: a random private one)')
    parser.add_argument('--timeout', type=float, default=600.0,
                        help='give up after this many wall seconds (default 600)')
    parser.add_argument('--log-dir', type=pathlib.Path,
                        help="where the nodes' logs go (default: a temporary directory)")
    parser.add_argument('--report', type=pathlib.Path, metavar='DIR',
                        help='write the calibration report (PNG figures and index.html, as '
                             'magcal report) of the session into this folder at the end')
    parser.add_argument('--record', type=pathlib.Path, metavar='BAG',
                        help='record the session (readings, coil steps, temperatures, result) '
                             'into this new bag (see magcal record)')


def parse_plateaus(text: str) -> tuple[list[float], list[float]]:
    """Parse ``'TS/TA,TS/TA,...'`` (or ``'T'`` for ``T/T``) into two setpoint lists [degC]."""
    sensor, electronics = [], []
    for item in str(text).split(','):
        parts = item.strip().split('/')
        try:
            values = [float(v) for v in parts]
        except ValueError:
            values = []
        if len(values) not in (1, 2) or not all(-80.0 <= v <= 150.0 for v in values):
            raise MagcalError(f'--plateaus: {item.strip()!r} is not TS/TA or T in degC '
                              '(-80..150)')
        sensor.append(values[0])
        electronics.append(values[-1])
    return sensor, electronics


def _validate_orsted(args: argparse.Namespace) -> float:
    """Check the Ørsted options; return the constant reference modulus [T] (0: scalar)."""
    from magcal_node.field.geomagnetic import igrf_modulus

    parse_site_and_date(args)
    if args.attitudes < 12:
        raise MagcalError(f'--attitudes must be at least 12, got {args.attitudes}')
    if not args.plateau_settle >= 0.0:
        raise MagcalError(f'--plateau-settle must not be negative, got {args.plateau_settle}')
    args.plateau_values = parse_plateaus(args.plateaus)
    if args.field is None:
        return 0.0
    if args.field.strip().lower() == 'igrf':
        import datetime

        date = args.date_value or datetime.datetime.now(datetime.timezone.utc).date()
        return igrf_modulus(args.site_value, date)
    field = parse_field(args.field)
    if not 0 < field < 1e-2:
        raise MagcalError(f'--field must be igrf or between 0 and 10 mT, got {args.field}')
    return field


def load_coil_config(path: pathlib.Path) -> dict:
    """Return the coil node parameters of a ``--coil-config`` file (checked as the coil does)."""
    import yaml

    from ..coil_model import CoilErrors, ERROR_SCALAR_PARAMETERS, ERROR_VECTOR_PARAMETERS

    try:
        loaded = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise MagcalError(f'--coil-config {path}: cannot read it ({err})'.splitlines()[0]
                          ) from None
    if not isinstance(loaded, dict) or not loaded:
        raise MagcalError(f'--coil-config {path}: expected a mapping of coil parameters')
    scalars = ERROR_SCALAR_PARAMETERS + COIL_TIMING_PARAMETERS
    unknown = sorted(set(loaded) - set(ERROR_VECTOR_PARAMETERS + scalars))
    if unknown:
        raise MagcalError(f'--coil-config {path}: unknown parameter(s) {", ".join(unknown)}')
    params = {}
    try:
        for name, value in loaded.items():
            if name in ERROR_VECTOR_PARAMETERS:
                if not (isinstance(value, list) and len(value) == 3):
                    raise ValueError(f'{name} must be a list of 3 numbers')
                params[name] = [float(v) for v in value]
            else:
                params[name] = float(value)
        CoilErrors.from_parameters(params)  # the coil's own checks (finite, signs)
    except (TypeError, ValueError) as err:
        raise MagcalError(f'--coil-config {path}: {err}') from None
    return params


def validate(args: argparse.Namespace) -> float:
    """Check the options; return the field modulus [T] (orsted: the constant reference)."""
    if args.scenario == 'orbit':
        from .orbit import validate as validate_orbit

        validate_orbit(args)
        return 0.0
    if args.days is not None or args.tle or args.window or args.orbit_param or args.bag:
        raise MagcalError('--days, --tle, --window, --orbit-param and --bag belong to '
                          '--scenario orbit')
    if args.scenario == 'tumble':
        from .tumble import validate as validate_tumble

        validate_tumble(args)
    elif args.scenario == 'drone':
        from .drone import validate as validate_drone

        validate_drone(args)
    elif args.duration is not None:
        raise MagcalError('--duration belongs to --scenario tumble or drone')
    if args.speed is None:
        args.speed = 10.0
    if not args.speed > 0:
        raise MagcalError(f'--speed must be positive, got {args.speed}')
    if args.scenario == 'orsted':
        field = _validate_orsted(args)
    elif args.scenario in ('tumble', 'drone'):
        field = 0.0
    else:
        if args.steps < 6:
            raise MagcalError(f'--steps must be at least 6, got {args.steps}')
        if args.site is not None or args.date is not None:
            raise MagcalError('--site and --date belong to --scenario orsted')
        field = parse_field(args.field if args.field is not None else '50uT')
        if not 0 < field < 1e-2:
            raise MagcalError(f'--field must be between 0 and 10 mT, got {args.field}')
    if args.exact_reference and args.scenario != 'drone':
        raise MagcalError('--exact-reference belongs to --scenario drone')
    if args.coil_config is not None:
        if args.scenario == 'orsted':
            raise MagcalError('--coil-config belongs to --scenario helmholtz')
        if args.ideal_coil:
            raise MagcalError('--coil-config and --ideal-coil contradict each other')
        args.coil_params = load_coil_config(args.coil_config)
    else:
        args.coil_params = {}
    args.certificate = None
    if args.reference_certificate:
        if args.scenario in ('tumble', 'drone'):
            raise MagcalError('--reference-certificate belongs to --scenario helmholtz or '
                              'orsted')
        args.certificate = load_certificate(args.reference_certificate)
    if args.sensor_config is not None and not args.sensor_config.is_file():
        raise MagcalError(f'--sensor-config {args.sensor_config}: no such file')
    if args.domain_id is not None and not 0 <= args.domain_id <= 101:
        raise MagcalError(f'--domain-id must be 0..101, got {args.domain_id}')
    out_dir = args.out.resolve().parent
    if not out_dir.is_dir():
        raise MagcalError(f'--out {args.out}: directory {out_dir} does not exist')
    if args.report is not None:
        from magcal_node.report import check_output_dir

        check_output_dir(args.report)   # refuse a bad --report before the session runs
    return field
