"""``magcal session``: a simulated calibration session, start to finish.

``--scenario helmholtz`` (default) starts three nodes as separate processes on a private ROS
domain (the coil simulator, the magnetometer driver with the simulated sensor, the calibration
node); ``--scenario orsted`` starts the Ørsted scalar calibration instead: the rotating
platform in the Earth's field at ``--site`` on ``--date`` (IGRF-14) with its two-zone thermal
chamber, the driver (default sensor ``config/sensor_orsted.yaml``), the ``scalar_reference``
Overhauser magnetometer and the calibration node fitting the 24-parameter ``orsted`` model
against it (``--field igrf``: no scalar magnetometer, the IGRF modulus at the site as a
constant reference; ``--field 50.1uT``: that constant). All run on simulated time,
shows the progress, waits for the sequence to finish and the node's automatic fit, asks the
node for its coefficients through ``~/get_calibration``, has the node save the YAML file, and
prints a summary (or ``--json``). Exit status 0 exactly when the fit succeeded.
``--scenario tumble`` (:mod:`.session_tumble`) starts only a robot turned by hand and runs
``magcal calibrate`` against it.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import random
import sys
import tempfile
import time

import numpy as np

from ..calibration import METHODS, MODELS, format_summary
from ..calibration.errors import MagcalError
from ..calibration.units import parse_field
from ..certificate_file import budget_outputs, load_certificate
from ..coverage_map import coverage_map_text
from .fit import add_certificate_argument
from .ros_graph import (GraphError, Link, NodeProcess, call_service, client_node, ros_args,
                        service_available, spin_for, spin_until, terminate_as_interrupt,
                        wait_for_links, wait_for_readings)

HELP = ('run a simulated calibration session: a Helmholtz coil, or the Orsted scalar '
        'calibration on a rotating platform (--scenario orsted)')

SCENARIOS = ('helmholtz', 'orsted', 'tumble')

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
                             'tumble: a robot turned by hand, calibrated by magcal calibrate')
    parser.add_argument('--field',
                        help='helmholtz: modulus of the commanded field (default 50uT); '
                             'orsted: the scalar reference, default the simulated Overhauser '
                             'magnetometer, "igrf" the IGRF-14 modulus at the site as a '
                             'constant (no scalar magnetometer; good to ~1e-3..1e-2 in '
                             'scale), or a constant modulus such as 50.2uT')
    parser.add_argument('--site', default=None, metavar='LAT,LON[,ALT]',
                        help='orsted, tumble: the site, degrees and metres (default '
                             '55.625,11.672,80: Brorfelde, Denmark)')
    parser.add_argument('--date', default=None, metavar='YYYY-MM-DD',
                        help='orsted, tumble: date of the IGRF-14 evaluation (default today, UTC)')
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
                        help='tumble: sim time the robot is turned for [s] (default 45)')
    parser.add_argument('--speed', type=float,
                        help='simulated seconds per wall second (default 10: what this '
                             'kind of 2-core machine sustains without losing samples; '
                             'tumble: 5)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the simulation noise')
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
    from helmholtz_sim.geomagnetic import DEFAULT_SITE, igrf_modulus, parse_date, parse_site

    try:
        args.site_value = parse_site(args.site) if args.site else DEFAULT_SITE
        args.date_value = parse_date(args.date) if args.date else None
    except ValueError as err:
        raise MagcalError(f'--site/--date: {err}') from None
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

    from helmholtz_sim.coil_model import (CoilErrors, ERROR_SCALAR_PARAMETERS,
                                          ERROR_VECTOR_PARAMETERS)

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


def _validate(args: argparse.Namespace) -> float:
    """Check the options; return the field modulus [T] (orsted: the constant reference)."""
    if args.scenario == 'tumble':
        from .session_tumble import validate

        validate(args)
    elif args.duration is not None:
        raise MagcalError('--duration belongs to --scenario tumble')
    if args.speed is None:
        args.speed = 10.0
    if not args.speed > 0:
        raise MagcalError(f'--speed must be positive, got {args.speed}')
    if args.scenario == 'orsted':
        field = _validate_orsted(args)
    elif args.scenario == 'tumble':
        field = 0.0
    else:
        if args.steps < 6:
            raise MagcalError(f'--steps must be at least 6, got {args.steps}')
        if args.site is not None or args.date is not None:
            raise MagcalError('--site and --date belong to --scenario orsted')
        field = parse_field(args.field if args.field is not None else '50uT')
        if not 0 < field < 1e-2:
            raise MagcalError(f'--field must be between 0 and 10 mT, got {args.field}')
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
        if args.scenario == 'tumble':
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
        from ..report import check_output_dir

        check_output_dir(args.report)   # refuse a bad --report before the session runs
    return field


def _progress(status, width: int = 30) -> str:
    """Return a one-line progress bar for a CalibrationStatus message."""
    total = max(status.steps_expected, 1)
    done = min(status.steps_seen, total)
    bar = '#' * int(width * done / total)
    return (f'step {status.steps_seen:>4}/{status.steps_expected:<4} [{bar:<{width}}] '
            f'coverage {100 * status.coverage:3.0f} %  samples {status.samples:>7}  '
            f'rejected {status.samples_rejected:>5}  {status.state}')


class _Display:
    """The progress display: a bar and, on a terminal, the sphere coverage map redrawn."""

    def __init__(self, interactive: bool) -> None:
        self.interactive = interactive
        self.directions: list[tuple[float, float, float]] = []
        self._lines = 0
        self._last = 0.0

    def on_command(self, msg) -> None:
        """Note the direction of every settled coil step (what the coverage map shows)."""
        if msg.settled and msg.step_index < msg.step_count:
            self.directions.append((msg.field.x, msg.field.y, msg.field.z))

    def show(self, status, force: bool = False) -> None:
        """Redraw (a terminal, at most 5 times a second) or print a line (every 5 s)."""
        now = time.monotonic()
        if not force and now - self._last < (0.2 if self.interactive else 5.0):
            return
        self._last = now
        if not self.interactive:
            print(_progress(status), file=sys.stderr, flush=True)
            return
        text = coverage_map_text(np.array(self.directions).reshape(-1, 3)) + '\n' + \
            _progress(status)
        # Move up over the previous drawing and overwrite it.
        up = f'\x1b[{self._lines}F' if self._lines else ''
        print(up + '\n'.join(line + '\x1b[K' for line in text.splitlines()),
              file=sys.stderr, flush=True)
        self._lines = text.count('\n') + 1


class _Session:
    """The session's processes and client node."""

    def __init__(self, args: argparse.Namespace, field: float) -> None:
        self.args = args
        self.field = field
        self.processes: list[NodeProcess] = []
        self.recorder = None
        self.log_dir = args.log_dir or pathlib.Path(tempfile.mkdtemp(prefix='magcal-session-'))

    def start_nodes(self) -> None:
        args = self.args
        if args.record is not None:
            from .record import SESSION_TOPICS, RecorderProcess
            topics = SESSION_TOPICS
            if args.scenario == 'orsted':
                # The scalar reference is what an Ørsted session is calibrated against.
                topics = topics + ('/scalar_field',)
            self.recorder = RecorderProcess(args.record, topics, self.log_dir)
        out = args.out.resolve()
        params = {
            'helmholtz_coil': {'use_sim_time': False, 'steps': args.steps,
                               'field_T': float(self.field), 'speed': float(args.speed),
                               'seed': args.seed, 'autostart': False,
                               'ideal': bool(args.ideal_coil), **args.coil_params},
            'magnetometer_driver': {'use_sim_time': True, 'backend': 'sim', 'reliable': True,
                                    'seed': args.seed + 1,
                                    'sensor_config': str(args.sensor_config.resolve())
                                    if args.sensor_config else ''},
            'calibration_node': {'use_sim_time': False, 'model': args.model,
                                 'method': args.method, 'reliable_input': True,
                                 'output_dir': str(out.parent), 'output_file': out.name,
                                 'journal': str(self.journal),
                                 'reference_certificate': str(pathlib.Path(
                                     args.reference_certificate).resolve())
                                 if args.reference_certificate else ''},
        }
        nodes = NODES
        if args.scenario == 'orsted':
            params = self._orsted_params(params)
            nodes = {k: v for k, v in ORSTED_NODES.items() if k in params}
        for name, (package, executable) in nodes.items():
            self.processes.append(NodeProcess(name, package, executable,
                                              ros_args(name, params=params[name]),
                                              self.log_dir, env=dict(os.environ)))

    def side_channels(self) -> tuple[str, ...]:
        """Return the status counts besides readings that must flow before the start."""
        if any(p.name == 'scalar_reference' for p in self.processes):
            return ('temperature', 'scalar')
        return ()

    def links(self, source: str) -> list[Link]:
        """Return the topic links that must be matched before ``source`` may start."""
        links = [('/sim/produced_field', f'/{source}', '/magnetometer_driver'),
                 ('/magnetic_field', '/magnetometer_driver', '/calibration_node'),
                 ('/field_command', f'/{source}', '/calibration_node')]
        if any(p.name == 'scalar_reference' for p in self.processes):
            links += [('/sim/site_field', f'/{source}', '/scalar_reference'),
                      ('/scalar_field', '/scalar_reference', '/calibration_node')]
        return links

    def _orsted_params(self, params: dict) -> dict:
        """Return the Ørsted scenario's node parameters (the driver's and node's adapted)."""
        from ament_index_python.packages import get_package_share_directory

        args = self.args
        site = args.site_value
        sensor_c, electronics_c = args.plateau_values
        platform = {'use_sim_time': False, 'speed': float(args.speed), 'seed': args.seed,
                    'site_latitude_deg': float(site.latitude_deg),
                    'site_longitude_deg': float(site.longitude_deg),
                    'site_altitude_m': float(site.altitude_m),
                    'date': args.date_value.isoformat() if args.date_value else '',
                    'attitudes': args.attitudes, 'chamber_sensor_C': sensor_c,
                    'chamber_electronics_C': electronics_c,
                    'plateau_settle_s': float(args.plateau_settle), 'autostart': False}
        driver = dict(params['magnetometer_driver'])
        if not args.sensor_config:
            driver['sensor_config'] = str(pathlib.Path(get_package_share_directory(
                'magcal_node')) / 'config' / 'sensor_orsted.yaml')
        node = dict(params['calibration_node'])
        model = args.model if args.model != 'linear12' else 'orsted'
        method = args.method if args.method != 'auto' else 'orsted'
        node.update(model=model, method=method)
        out = {'rotating_platform': platform, 'magnetometer_driver': driver}
        if self.field:
            node.update(reference='field', field_T=float(self.field))
        else:
            node['reference'] = 'scalar'
            out['scalar_reference'] = {'use_sim_time': True, 'seed': args.seed + 2}
        out['calibration_node'] = node
        return out

    @property
    def journal(self) -> pathlib.Path:
        """Where the calibration node journals its samples; kept when the session fails."""
        return self.log_dir / 'calibration_node.journal'

    def check_children(self) -> None:
        """Raise GraphError if a node has ended, saying where its samples are kept."""
        for proc in self.processes:
            try:
                proc.check_running()
            except GraphError as err:
                kept = ''
                if self.journal.is_file():
                    kept = (f'; the samples taken so far are kept in {self.journal} '
                            f'(magcal fit {self.journal} fits them)')
                raise GraphError(f'{err}{kept}') from None

    def stop(self) -> None:
        """Stop the nodes, then the recorder.

        In this order the recorder's drain (it closes the bag once nothing came for a
        moment) ends as soon as the nodes are gone, instead of recording a driver that runs
        on for its full drain limit.
        """
        try:
            for proc in reversed(self.processes):
                proc.stop()
        finally:
            if self.recorder is not None:
                self.recorder.stop()


#: How long [s] a domain is watched for other participants before a session takes it.
DOMAIN_CHECK_S = 1.5


def _nodes_on_domain(domain: int) -> list[str]:
    """Return the names of the nodes already on ROS domain ``domain`` (watched briefly)."""
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    with client_node('magcal_session_probe') as node:
        spin_for(node, DOMAIN_CHECK_S)
        names = node.get_node_names_and_namespaces()
    return sorted(f'{ns.rstrip("/")}/{name}' for name, ns in names
                  if name != 'magcal_session_probe')


def _private_domain(requested: int | None, attempts: int = 5) -> int:
    """Return a ROS domain with no other nodes on it and put it in the environment.

    A session's samples must not mix with another graph's (another session, a benchmark, a
    lab's robots): a requested domain that is in use is an error; a random one is drawn again.
    """
    for _ in range(attempts):
        domain = requested if requested is not None else random.randint(1, 101)
        others = _nodes_on_domain(domain)
        if not others:
            return domain
        if requested is not None:
            raise MagcalError(f'ROS domain {domain} is in use by {", ".join(others[:4])}'
                              f'{" ..." if len(others) > 4 else ""}: choose another '
                              '--domain-id (a session needs a domain of its own)')
    raise MagcalError(f'{attempts} random ROS domains were all in use: give --domain-id')


def run(args: argparse.Namespace) -> int:
    """Run the session; return 0 when the calibration succeeded."""
    field = _validate(args)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    domain = _private_domain(args.domain_id)
    if args.scenario == 'tumble':
        from .session_tumble import run as run_tumble

        return run_tumble(args, domain)
    session = _Session(args, field)
    print(f'magcal session: ROS_DOMAIN_ID={domain}, logs in {session.log_dir}', file=sys.stderr)
    try:
        with terminate_as_interrupt():
            session.start_nodes()
            return _drive(session)
    except KeyboardInterrupt:
        print('\nmagcal session: interrupted: stopping every node it started', file=sys.stderr)
        return 130
    except GraphError as err:
        print(f'\nmagcal session: error: {err}; stopping the other nodes', file=sys.stderr)
        return 1
    finally:
        session.stop()


def _session_samples(session: _Session):
    """Return the samples of a coil session's journal for the budget's drift line, or None."""
    if session.args.certificate is None or session.args.scenario != 'helmholtz':
        return None
    from ..ingest import load_samples

    try:
        return load_samples(session.journal)
    except MagcalError as err:
        print(f'magcal session: warning: the journal does not load ({err}): the residual '
              'drift moves only the offsets in the budget', file=sys.stderr)
        return None


def _sequence_length(args: argparse.Namespace) -> float | None:
    """Return the coil sequence's length [s of sim time] (the residual drift's span)."""
    if args.scenario != 'helmholtz':
        return None
    timing = {'settle_time_s': COIL_SETTLE_S, 'dwell_time_s': COIL_DWELL_S, **args.coil_params}
    return args.steps * (timing['settle_time_s'] + timing['dwell_time_s'])


def _write_report(journal: pathlib.Path, result, out: pathlib.Path) -> None:
    """Write the report of the session's samples (its journal) and its calibration."""
    from .. import report
    from ..ingest import load_samples

    data = load_samples(journal)
    built = report.build_report(data, result, source=str(journal))
    report.write_report(built, out)
    print(f'magcal session: report in {out / "index.html"}', file=sys.stderr)


def _drive(session: _Session) -> int:
    """Start the coil once the graph is up, follow progress, fetch and print the result."""
    from std_srvs.srv import Trigger

    from magcal_msgs.msg import Calibration, CalibrationStatus, FieldCommand
    from magcal_msgs.srv import GetCalibration, SaveCalibration
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from ..ros_conversions import calibration_from_msg

    args = session.args
    deadline = time.monotonic() + args.timeout
    display = _Display(sys.stderr.isatty())
    with client_node('magcal_session') as node:
        latest = {}
        node.create_subscription(FieldCommand, '/field_command', display.on_command,
                                 QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        node.create_subscription(CalibrationStatus, '/calibration_node/status',
                                 lambda m: latest.__setitem__('status', m), 10)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(Calibration, '/calibration_node/calibration',
                                 lambda m: latest.__setitem__('calibration', m), latched)
        # The coil waits for the driver and the calibration node: start it once both are up.
        source = 'rotating_platform' if args.scenario == 'orsted' else 'helmholtz_coil'
        for service in ('/calibration_node/get_calibration', f'/{source}/start'):
            spin_until(node, lambda: service_available(node, service),
                       max(deadline - time.monotonic(), 0.0), service, session.check_children)
        wait_for_links(node, session.links(source), max(deadline - time.monotonic(), 0.0),
                       check=session.check_children)
        wait_for_readings(node, ['/calibration_node'], max(deadline - time.monotonic(), 0.0),
                          session.side_channels(), check=session.check_children)
        if session.recorder is not None:
            session.recorder.wait_ready(deadline, lambda: spin_for(node, 0.1))
        started = call_service(node, Trigger, f'/{source}/start', Trigger.Request())
        if not started.success:
            raise GraphError(f'the {source} did not start: {started.message}')
        while 'calibration' not in latest:
            status = latest.get('status')
            if status is not None and status.state == 'error':
                break
            session.check_children()
            if time.monotonic() > deadline:
                raise GraphError(f'no calibration after {args.timeout:.0f} s')
            spin_for(node, 0.1)
            if latest.get('status') is not None:
                display.show(latest['status'])
        if latest.get('status') is not None:
            display.show(latest['status'], force=True)
        response = call_service(node, GetCalibration, '/calibration_node/get_calibration',
                                GetCalibration.Request(refit=False), timeout=60.0)
        saved = None
        if response.calibration.success:
            saved = call_service(node, SaveCalibration, '/calibration_node/save_calibration',
                                 SaveCalibration.Request(filename=args.out.resolve().name))
    if not response.calibration.parameter_names:
        if args.json:
            print(json.dumps({'success': False, 'message': response.message}))
        print(f'magcal session: no calibration: {response.message}', file=sys.stderr)
        return 1
    result = calibration_from_msg(response.calibration)
    budget, keys = budget_outputs(result, args.certificate, args.reference_certificate or '',
                                  _sequence_length(args), _session_samples(session))
    if args.json:
        print(json.dumps({**result.to_json_dict(), **keys}))
    else:
        print(format_summary(result, budget))
        if saved is not None:
            print(saved.message)
    if args.report is not None:
        _write_report(session.journal, result, args.report)
    if saved is not None and not saved.success:
        print(f'magcal session: error: {saved.message}', file=sys.stderr)
        return 1
    return 0 if response.success else 1
