"""``magcal session --scenario drone``: a multirotor in flight, calibrated in operation.

Starts one node, ``drone`` (helmholtz_sim), on a private ROS domain: a vehicle flying banked
turns, climbs, dives and rolls for ``--duration`` seconds of sim time at ``--site`` (IGRF-14,
crustal field, diurnal variation), whose magnetometer (``--sensor-config``, default the
hard-iron MEMS compass ``config/sensor_mems_hard_iron.yaml``) is mounted 45 deg off the body
axes and sees the stray field of the battery current, and whose autopilot publishes
``/imu/mag``, ``/imu/data`` (the AHRS attitude, with its noise and slow bias),
``/battery_state`` and ``/gps/fix``. Then it runs, as a separate process on that domain as a
user runs it against a real vehicle::

    magcal calibrate --topic /imu/mag --attitude /imu/data --current /battery_state
        --position /gps/fix --site ... [--date ...] [--json]

with ``--attitude-std`` and ``--field-model-std`` the drone's AHRS noise and what IGRF leaves
out of the site's field (the crustal field, the diurnal variation), ``--attitude-bias-std``
and ``--attitude-bias-time`` its AHRS's slow bias per world axis (the fit estimates both as
nuisance parameters with these priors), ``--until-stopped`` (the
whole flight) and ``--reliable``. The drone waits for the calibration (and the recorder,
with ``--record``) to subscribe to every topic before it takes off, and publishes with
reliable QoS, so the live fit and the bag hold the same messages. When the drone has landed
and the calibration node holds every reading, ``calibrate`` is interrupted (Ctrl-C: it fits
with what it has; at most ``CALIBRATE_GRACE_S`` of waiting for the readings). What it
prints (its summary, or with ``--json`` its JSON line) is the session's output, and its exit
status the session's. The truth of the flight (matrix, offsets,
mounting, the current's coefficient and delay) is in ``drone_truth.yaml`` in the log
directory, and logged by the drone. ``--exact-reference`` takes the crustal field, the
diurnal variation and the AHRS's bias away, so that the calibration's reference is exact but
for the AHRS's noise.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time

from magcal_node.calibration.errors import MagcalError
from magcal_node.cli.ros_graph import GraphError, NodeProcess, ros_args, terminate_as_interrupt

from .site import check_vehicle_options, site_parameters

#: Sim seconds per wall second of the drone unless --speed says otherwise.
DRONE_SPEED = 4.0
#: Default sim time of the flight [s].
DRONE_DURATION_S = 90.0
#: Wall seconds the drone, started beside ``magcal calibrate``, may take to show its topics.
DRONE_START_S = 60.0
#: Wall seconds ``magcal calibrate``'s node may take, once the drone has landed, to hold every
#: reading before it is asked to fit with what it has.
CALIBRATE_GRACE_S = 20.0
#: Wall seconds ``magcal calibrate`` may take to fit after Ctrl-C.
FIT_TIMEOUT_S = 120.0
#: The drone's topics (global names), as the calibration reads them.
MAG, ATTITUDE, CURRENT, POSITION = '/imu/mag', '/imu/data', '/battery_state', '/gps/fix'
#: Name of the calibration node ``magcal calibrate`` starts (its topics are under it).
CALIBRATE_NODE = 'magcal_calibrate'
#: The drone's name for the truth file in the log directory.
TRUTH_FILE = 'drone_truth.yaml'
#: Wall seconds the drone waits after its subscribers are on the graph (DDS matching).
START_DELAY_S = 1.0
#: The rate of the drone's BatteryState [Hz]. At 10 Hz (an autopilot log's usual rate) the
#: linear interpolation of the current between samples misses the load's changes within a
#: second: in a 90 s flight it biased the stray field's coefficient by about 5 sigma
#: (measured on the flight with the true 100 Hz current: within 2.4 sigma).
BATTERY_RATE_HZ = 50.0
#: The drone's parameters of ``--exact-reference``: the site's field is IGRF, the AHRS unbiased.
EXACT_REFERENCE = {'crustal_field_T': [0.0, 0.0, 0.0], 'diurnal_amplitude_T': [0.0, 0.0, 0.0],
                   'ahrs_bias_deg': [0.0, 0.0, 0.0]}


def error_budget(exact: bool = False) -> tuple[float, float]:
    """Return the drone's white AHRS error [deg] and the field model's error [T], 1-sigma.

    What a user states from the AHRS's specification and from what IGRF leaves out: the rms
    over the axes of the drone's attitude noise (its slow bias is stated apart,
    :func:`bias_budget`), and the rms per component of the site's crustal field and diurnal
    variation (helmholtz_sim's defaults). ``exact`` (``--exact-reference``): no field model
    error.
    """
    import math

    from ..drone_motion import DroneConfig
    from ..geomagnetic import SITE_PARAMETERS

    c = DroneConfig()
    attitude = math.sqrt(sum(n * n for n in c.ahrs_noise_deg) / 3.0)
    if exact:
        return attitude, 0.0
    site = {row.name: row.default for row in SITE_PARAMETERS}
    field = math.sqrt(sum(v * v for v in site['crustal_field_T'])
                      + 0.5 * sum(v * v for v in site['diurnal_amplitude_T'])) / math.sqrt(3.0)
    return attitude, field


def bias_budget(exact: bool = False) -> tuple[tuple[float, float, float], float]:
    """Return the drone's AHRS bias, 1-sigma per world axis [deg], and its time constant [s].

    The world frame of the drone's (helmholtz_sim.drone_motion: tilt about east and north,
    heading about up), which the fit's bias is stated in; ``exact``: none.
    """
    from ..drone_motion import DroneConfig

    c = DroneConfig()
    return ((0.0, 0.0, 0.0) if exact else tuple(c.ahrs_bias_deg)), float(c.ahrs_bias_time_s)


ATTITUDE_STD_DEG, FIELD_MODEL_STD_T = error_budget()
ATTITUDE_BIAS_DEG, ATTITUDE_BIAS_TIME_S = bias_budget()


def bias_arguments(exact: bool = False) -> list[str]:
    """Return the ``--attitude-bias-std`` and ``--attitude-bias-time`` of the drone's AHRS."""
    bias, time_s = bias_budget(exact)
    return ['--attitude-bias-std', ','.join(repr(float(v)) for v in bias),
            '--attitude-bias-time', repr(time_s)]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the drone scenario's own options."""
    parser.add_argument('--exact-reference', action='store_true',
                        help="drone: the site's field is IGRF-14 exactly (no crustal field, no "
                             'diurnal variation) and the AHRS has no bias (its noise stays): '
                             'the calibration is then relative to an exact reference, as with '
                             '--ideal-coil')


def default_sensor_config() -> pathlib.Path:
    """Return the hard-iron MEMS compass's sensor config (magcal_node's share directory)."""
    from ament_index_python.packages import get_package_share_directory

    return (pathlib.Path(get_package_share_directory('magcal_node')) / 'config'
            / 'sensor_mems_hard_iron.yaml')


def validate(args: argparse.Namespace) -> None:
    """Check the drone scenario's options (MagcalError naming the bad one)."""
    check_vehicle_options(args, 'drone', (DRONE_DURATION_S, 10.0), DRONE_SPEED,
                          'at the GPS fix (a vehicle has no other reference)',
                          ('coil_config', 'report'))
    if args.sensor_config is None:
        args.sensor_config = default_sensor_config()
    if args.record is not None and args.record.exists():
        raise MagcalError(f'--record {args.record}: exists already (a bag is never '
                          'overwritten)')


def start_stamp(args: argparse.Namespace) -> float:
    """Return the stamp of the flight's first reading [s]: the date's 10:00 UTC.

    Wall-clock stamps (a log's date can be read off them) at the diurnal variation's phase
    (helmholtz_sim's ``time_of_day_s``), the same in every run of a date: with the seeded
    noise keyed by sim time, a session is its ``--rng-seed`` and date to the last digit.
    """
    import datetime

    from ..geomagnetic import SITE_PARAMETERS

    date = args.date_value or datetime.datetime.now(datetime.timezone.utc).date()
    midnight = datetime.datetime(date.year, date.month, date.day,
                                 tzinfo=datetime.timezone.utc).timestamp()
    return midnight + dict((row.name, row.default) for row in SITE_PARAMETERS)['time_of_day_s']


def drone_parameters(args: argparse.Namespace, log_dir: pathlib.Path) -> dict:
    """Return the drone node's parameters for the session's options."""
    wait = [MAG, ATTITUDE, CURRENT, POSITION]
    return {**site_parameters(args),
            'sensor_config': str(pathlib.Path(args.sensor_config).resolve()),
            'rng_seed': args.rng_seed, 'sensor_rng_seed': args.rng_seed + 1,
            'duration_s': float(args.duration),
            'speed': float(args.speed), 'reliable': True, 'battery_rate_hz': BATTERY_RATE_HZ,
            'wait_for_subscribers': 2 if args.record is not None else 1,
            'wait_topics': [t.lstrip('/') for t in wait], 'start_delay_s': START_DELAY_S,
            'truth_file': str(log_dir / TRUTH_FILE), 'exit_at_end': True,
            'start_time_s': start_stamp(args),
            **(EXACT_REFERENCE if args.exact_reference else {})}


def calibrate_command(args: argparse.Namespace, log_dir: pathlib.Path) -> list[str]:
    """Return the ``magcal calibrate`` command the session runs against the drone.

    Its calibration node logs into ``log_dir`` (the session's).
    """
    site = args.site_value
    attitude_std, field_model_std = error_budget(args.exact_reference)
    command = [sys.executable, '-m', 'magcal_node.cli', 'calibrate', '--topic', MAG,
               '--attitude', ATTITUDE, '--current', CURRENT, '--position', POSITION,
               '--site',
               f'{site.latitude_deg!r},{site.longitude_deg!r},{site.altitude_m!r}',
               '--attitude-std', f'{attitude_std!r}',
               '--field-model-std', f'{field_model_std * 1e9!r}',
               *bias_arguments(args.exact_reference),
               # the whole flight, every message as the bag has it
               '--until-stopped', '--reliable',
               '--out', str(args.out.resolve()), '--log-dir', str(log_dir),
               # the drone starts at the same time: on a loaded machine its topics may take
               # longer than a user's running vehicle to appear on the graph
               '--topic-wait', str(DRONE_START_S)]
    if args.date_value is not None:
        command += ['--date', args.date_value.isoformat()]
    if args.json:
        command.append('--json')
    return command


def recorded_topics() -> tuple[str, ...]:
    """Return what ``--record`` records: the drone's topics and the calibration's result."""
    return (MAG, ATTITUDE, CURRENT, POSITION, f'/{CALIBRATE_NODE}/calibration',
            f'/{CALIBRATE_NODE}/status')


def run(args: argparse.Namespace, domain: int) -> int:
    """Run the drone (and ``magcal calibrate`` against it) on ``domain``; return the status."""
    log_dir = args.log_dir or pathlib.Path(tempfile.mkdtemp(prefix='magcal-session-'))
    log_dir.mkdir(parents=True, exist_ok=True)
    print(f'magcal session: ROS_DOMAIN_ID={domain}, logs in {log_dir}; the truth in '
          f'{log_dir / TRUTH_FILE}', file=sys.stderr)
    deadline = time.monotonic() + args.timeout
    drone = calibrate = recorder = None
    code = 1
    try:
        with terminate_as_interrupt():
            if args.record is not None:
                from magcal_node.cli.record import RecorderProcess

                recorder = RecorderProcess(args.record, recorded_topics(), log_dir)
            drone = NodeProcess('drone', 'helmholtz_sim', 'drone',
                                ros_args('drone', params=drone_parameters(args, log_dir)),
                                log_dir, env=dict(os.environ))
            calibrate = subprocess.Popen(
                calibrate_command(args, log_dir), stdout=subprocess.PIPE, text=True,
                stdin=subprocess.DEVNULL, env=dict(os.environ))
            readings = _wait_for_drone(drone, calibrate, deadline)
            code = _finish_calibrate(calibrate, readings, deadline)
    except KeyboardInterrupt:
        print('\nmagcal session: interrupted: stopping every process it started',
              file=sys.stderr)
        code = 130
    except (GraphError, MagcalError) as err:
        print(f'magcal session: error: {err}', file=sys.stderr)
        code = 1
    finally:
        if calibrate is not None and calibrate.poll() is None:
            calibrate.kill()
            calibrate.wait()
        if drone is not None:
            drone.stop()
        if recorder is not None:
            try:
                recorder.stop()
            except MagcalError as err:   # the bag was asked for: the session failed
                print(f'magcal session: error: {err}', file=sys.stderr)
                code = 1
    return code


def _wait_for_drone(drone: NodeProcess, calibrate, deadline: float) -> int:
    """Wait until the drone has flown for its duration and exited; return its readings.

    GraphError when ``magcal calibrate`` ends first (its output printed) or the drone fails.
    """
    while drone.exited() is None:
        if calibrate.poll() is not None:
            out = (calibrate.stdout.read() or '').strip()
            if out:
                print(out)
            raise GraphError(f'magcal calibrate ended with status {calibrate.returncode} '
                             'before the drone had landed')
        if time.monotonic() > deadline:
            raise GraphError('the drone did not land before --timeout')
        time.sleep(0.1)
    if drone.exited() != 0:
        drone.check_running()
    for line in reversed(drone.log_path.read_text(errors='replace').splitlines()):
        if 'flight complete: ' in line:
            return int(line.split('flight complete: ', 1)[1].split()[0])
    raise GraphError(f'the drone exited without completing its flight (log {drone.log_path})')


def _held_readings(wait_s: float, readings: int) -> None:
    """Wait (at most ``wait_s``) until the calibration node's status counts ``readings``."""
    from magcal_msgs.msg import CalibrationStatus

    from magcal_node.cli.ros_graph import client_node, spin_for

    latest = {}
    with client_node('magcal_session_drone') as node:
        node.create_subscription(CalibrationStatus, f'/{CALIBRATE_NODE}/status',
                                 lambda m: latest.__setitem__('status', m), 10)
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            spin_for(node, 0.2)
            status = latest.get('status')
            if status is not None and status.samples + status.samples_rejected >= readings:
                return
    print(f'magcal session: warning: after {wait_s:g} s the calibration node did not yet '
          f'count all {readings} readings: it fits with what it has', file=sys.stderr)


def _finish_calibrate(calibrate: subprocess.Popen, readings: int, deadline: float) -> int:
    """Once the node holds every reading, Ctrl-C ``magcal calibrate``; print its JSON."""
    if calibrate.poll() is None:
        _held_readings(min(CALIBRATE_GRACE_S, max(deadline - time.monotonic(), 0.0)), readings)
    if calibrate.poll() is None:
        calibrate.send_signal(signal.SIGINT)
    try:
        out, _ = calibrate.communicate(timeout=FIT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        calibrate.kill()
        calibrate.communicate()
        raise GraphError(f'magcal calibrate did not fit within {FIT_TIMEOUT_S:g} s of '
                         'Ctrl-C') from None
    if out.strip():
        print(out.strip())
    code = calibrate.returncode
    return code if code >= 0 else 1
