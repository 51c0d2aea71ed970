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
``--scenario tumble`` (:mod:`.tumble`) starts only a robot turned by hand and runs
``magcal calibrate`` against it; ``--scenario drone`` (:mod:`.drone`) a multirotor in
flight, and ``magcal calibrate --attitude --current`` against it; ``--scenario orbit``
(:mod:`.orbit`) a satellite for a day.

The ``session`` subcommand of the ``magcal`` command line comes with helmholtz_sim, the
simulated lab: this module is its entry point in the ``magcal.commands`` group (setup.py),
with the contract of magcal_node's own subcommands (``HELP``, ``add_arguments(parser)``,
``run(args) -> int``).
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

from magcal_node.calibration import format_summary
from magcal_node.calibration.errors import MagcalError
from magcal_node.cli.ros_graph import (call_service, client_node, deferred_interrupts,
                                       GraphError, Link, NodeProcess, nodes_on_domain,
                                       ros_args, service_available, spin_for, spin_until,
                                       stop_all, wait_for_links, wait_for_readings)
from magcal_node.display.coverage_map import coverage_map_text
from magcal_node.ingest.certificate_file import budget_outputs

from .scenarios import (add_arguments, COIL_DWELL_S, COIL_SETTLE_S,  # noqa: F401
                        NODES, ORSTED_NODES, validate)
from .site import site_parameters

HELP = ('run a simulated calibration session: a Helmholtz coil, or the Orsted scalar '
        'calibration on a rotating platform (--scenario orsted)')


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
            from magcal_node.cli.record import SESSION_TOPICS, RecorderProcess
            topics = SESSION_TOPICS
            if args.scenario == 'orsted':
                # The scalar reference is what an Ørsted session is calibrated against.
                topics = topics + ('/scalar_field',)
            self.recorder = RecorderProcess(args.record, topics, self.log_dir)
        out = args.out.resolve()
        params = {
            'helmholtz_coil': {'use_sim_time': False, 'steps': args.steps,
                               'field_T': float(self.field), 'speed': float(args.speed),
                               'rng_seed': args.rng_seed, 'autostart': False,
                               **START, **source_pacing(args.speed),
                               'ideal': bool(args.ideal_coil), **args.coil_params},
            'magnetometer_driver': {'use_sim_time': True, 'backend': 'sim', 'reliable': True,
                                    'rng_seed': args.rng_seed + 1,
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
        sensor_c, electronics_c = args.plateau_values
        platform = {'use_sim_time': False, 'speed': float(args.speed), 'rng_seed': args.rng_seed,
                    **site_parameters(args),
                    'attitudes': args.attitudes, 'chamber_sensor_C': sensor_c,
                    'chamber_electronics_C': electronics_c,
                    'plateau_settle_s': float(args.plateau_settle), 'autostart': False,
                    **START, **source_pacing(args.speed)}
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
            out['scalar_reference'] = {'use_sim_time': True, 'rng_seed': args.rng_seed + 2}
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
            stop_all(self.processes)
        finally:
            if self.recorder is not None:
                self.recorder.stop()


#: A session's step 0 (the coil's or the platform's) begins at this sim time [s] whenever
#: the graph is up before it (its start then comes at least START_DELAY_S earlier), and sim
#: time runs at SPEED_UNTIL_START until the start: so a session's timeline, and with the
#: seeded noise keyed by time every reading, is the same from run to run. At 0.1x the nodes
#: have 40 s of wall time to come up (they take 3 to 4 s here), readings still flow before the
#: start, and little sim time is run for nothing (the coil used to run 30 to 40 s of it at 10x).
START_AT_S = 5.0
START_DELAY_S = 1.0
SPEED_UNTIL_START = 0.1
#: The parameters of the coil and of the platform that make that start.
START = {'start_at_s': START_AT_S, 'start_delay_s': START_DELAY_S,
         'speed_until_start': SPEED_UNTIL_START}

#: Ticks (of 10 ms) a session's source (the coil, the platform) runs per wake-up of its timer.
#: Every wake-up costs each node downstream an executor wake-up (a batch of produced fields,
#: a /clock), which costs more than the messages: the nodes' default of 5 ms (5 ticks at 10x)
#: made a default coil session take 27 CPU-s, 25 ticks about 23 (17 Dec 2026). The stamps come
#: from the tick counter, so the readings, and the fit, are the same to the last digit.
TICKS_PER_WAKEUP = 25
#: Ticks a late wake-up may catch up before sim time slips: four wake-ups' worth, as the
#: nodes' default (50 ticks) is ten of their own.
MAX_TICKS_PER_WAKEUP = 100
#: The sim time step a session gives its source [s] (the nodes' default, set explicitly so
#: that the wake-up period above is in ticks of the source the session runs).
SOURCE_TICK_S = 0.01


def source_pacing(speed: float) -> dict:
    """Return the tick and wake-up parameters of a session's source at ``speed``.

    ``speed`` is in sim seconds per wall second; the tick and the period are in seconds.
    """
    return {'tick_s': SOURCE_TICK_S,
            'wakeup_period_s': max(0.005, TICKS_PER_WAKEUP * SOURCE_TICK_S / speed),
            'max_ticks_per_wakeup': MAX_TICKS_PER_WAKEUP}


def _private_domain(requested: int | None, attempts: int = 5) -> int:
    """Return a ROS domain with no other nodes on it and put it in the environment.

    A session's samples must not mix with another graph's (another session, a benchmark, a
    lab's robots): a requested domain that is in use is an error; a random one is drawn again.
    """
    for _ in range(attempts):
        domain = requested if requested is not None else random.randint(1, 101)
        others = nodes_on_domain(domain)
        if not others:
            return domain
        if requested is not None:
            raise MagcalError(f'ROS domain {domain} is in use by {", ".join(others[:4])}'
                              f'{" ..." if len(others) > 4 else ""}: choose another '
                              '--domain-id (a session needs a domain of its own)')
    raise MagcalError(f'{attempts} random ROS domains were all in use: give --domain-id')


def run(args: argparse.Namespace) -> int:
    """Run the session; return 0 when the calibration succeeded."""
    field = validate(args)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if args.scenario == 'orbit':
        from .orbit import run as run_orbit

        return run_orbit(args, None if args.bag and not args.replay
                         else _private_domain(args.domain_id))
    domain = _private_domain(args.domain_id)
    if args.scenario == 'tumble':
        from .tumble import run as run_tumble

        return run_tumble(args, domain)
    if args.scenario == 'drone':
        from .drone import run as run_drone

        return run_drone(args, domain)
    session = _Session(args, field)
    print(f'magcal session: ROS_DOMAIN_ID={domain}, logs in {session.log_dir}', file=sys.stderr)
    try:
        with deferred_interrupts():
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
    from magcal_node.ingest import load_samples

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
    from magcal_node import report
    from magcal_node.ingest import load_samples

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

    from magcal_node.ros.conversions import calibration_from_msg

    args = session.args
    deadline = time.monotonic() + args.timeout
    display = _Display(sys.stderr.isatty())
    with client_node('magcal_session') as node:
        latest = {}
        first_step: list = []

        def on_command(msg: FieldCommand) -> None:
            display.on_command(msg)
            if msg.step_index == 0 and not msg.settled and not first_step:
                first_step.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)

        node.create_subscription(FieldCommand, '/field_command', on_command,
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
        spin_until(node, lambda: first_step, max(deadline - time.monotonic(), 0.0),
                   'step 0', session.check_children)
        if abs(first_step[0] - START_AT_S) > 1e-6:
            print(f'magcal session: warning: the nodes came up after {START_AT_S:g} s '
                  f'of sim time, so step 0 began at {first_step[0]:.2f} s: this session '
                  'is not reproducible from its rng_seed', file=sys.stderr)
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
