"""``magcal session --scenario tumble``: a robot turned by hand, calibrated as a user would.

Starts one node, ``tumbling_robot`` (helmholtz_sim), on a private ROS domain: a robot whose
IMU publishes only ``/imu/mag`` (sensor_msgs/MagneticField) and ``/temperature/sensor``, its
sensor (``--sensor-config``, default the LEMI-011B-class defaults) turned by hand for
``--duration`` seconds of sim time at ``--site`` (IGRF-14, crustal field, diurnal variation).
Then it runs ``magcal calibrate --topic /imu/mag --field igrf --site ...`` against it as a
separate process on that domain, as a user runs it against a real robot: the robot waits for
its subscriber before it begins to turn; when the robot has stopped, ``calibrate`` gets
``CALIBRATE_GRACE_S`` to finish on its own and is then interrupted (Ctrl-C: it fits with what
it has). ``calibrate`` writes to the session's own terminal: its live map while the robot
turns and its human summary at the end, as when a user runs it; with ``--json`` it prints one
JSON object instead (the session passes ``--json`` on). Its exit status is the session's.

Where ``magcal calibrate`` is not built, the robot runs for its duration and the session ends
with the one-line error ``magcal calibrate is not available in this build`` (exit 1).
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

from magcal_node.cli.ros_graph import GraphError, NodeProcess, ros_args, terminate_as_interrupt

from .site import check_vehicle_options, site_parameters

#: Sim seconds per wall second of the robot unless --speed says otherwise (100 Hz: 500/s).
TUMBLE_SPEED = 5.0
#: Default sim time the robot is turned for [s].
TUMBLE_DURATION_S = 45.0
#: Wall seconds the robot, started beside ``magcal calibrate``, may take to show its topic.
ROBOT_START_S = 60.0
#: Wall seconds ``magcal calibrate`` may take to finish after the robot stopped [s].
CALIBRATE_GRACE_S = 5.0


def validate(args: argparse.Namespace) -> None:
    """Check the tumble scenario's options (MagcalError naming the bad one)."""
    check_vehicle_options(args, 'tumble', (TUMBLE_DURATION_S, 1.0), TUMBLE_SPEED,
                          'at --site (a robot has no other reference)',
                          ('coil_config', 'record', 'report'))


def robot_parameters(args: argparse.Namespace) -> dict:
    """Return the tumbling_robot node's parameters for the session's options."""
    return {**site_parameters(args),
            'sensor_config': str(args.sensor_config.resolve()) if args.sensor_config else '',
            'rng_seed': args.rng_seed, 'duration_s': float(args.duration),
            'speed': float(args.speed), 'wait_for_subscribers': 1, 'exit_at_end': True}


def calibrate_command(args: argparse.Namespace) -> list[str]:
    """Return the ``magcal calibrate`` command the session runs against the robot."""
    site = args.site_value
    command = [sys.executable, '-m', 'magcal_node.cli', 'calibrate', '--topic', '/imu/mag',
               '--field', 'igrf', '--site',
               f'{site.latitude_deg!r},{site.longitude_deg!r},{site.altitude_m!r}',
               '--out', str(args.out.resolve()),
               # the robot starts at the same time: on a loaded machine its topic may take
               # longer than a user's running robot to appear on the graph
               '--topic-wait', str(ROBOT_START_S)]
    if args.date_value is not None:
        command += ['--date', args.date_value.isoformat()]
    if getattr(args, 'json', False):
        command.append('--json')
    return command


def run(args: argparse.Namespace, domain: int) -> int:
    """Run the robot (and ``magcal calibrate`` against it) on ``domain``; return the status."""
    log_dir = args.log_dir or pathlib.Path(tempfile.mkdtemp(prefix='magcal-session-'))
    print(f'magcal session: ROS_DOMAIN_ID={domain}, logs in {log_dir}', file=sys.stderr)
    deadline = time.monotonic() + args.timeout
    robot = None
    calibrate = None
    try:
        with terminate_as_interrupt():
            robot = NodeProcess('tumbling_robot', 'helmholtz_sim', 'tumbling_robot',
                                ros_args('tumbling_robot', params=robot_parameters(args)),
                                log_dir, env=dict(os.environ))
            # Its stdout and stderr are the session's: the live map and the summary (or the
            # JSON object) go where the user looks.
            calibrate = subprocess.Popen(
                calibrate_command(args), text=True, stdin=subprocess.DEVNULL,
                env=dict(os.environ))
            _wait_for_robot(robot, calibrate, deadline)
            return _finish_calibrate(calibrate)
    except KeyboardInterrupt:
        print('\nmagcal session: interrupted: stopping every process it started',
              file=sys.stderr)
        return 130
    except GraphError as err:
        print(f'magcal session: error: {err}', file=sys.stderr)
        return 1
    finally:
        if calibrate is not None and calibrate.poll() is None:
            calibrate.kill()
            calibrate.wait()
        if robot is not None:
            robot.stop()


def _wait_for_robot(robot: NodeProcess, calibrate, deadline: float) -> None:
    """Wait until the robot has turned for its duration and exited; GraphError otherwise."""
    while robot.exited() is None:
        if calibrate is not None and calibrate.poll() is not None:
            raise GraphError(f'magcal calibrate ended with status {calibrate.returncode} '
                             'before the robot had been turned')
        if time.monotonic() > deadline:
            raise GraphError('the robot did not finish before --timeout')
        time.sleep(0.1)
    if robot.exited() != 0:
        robot.check_running()


def _finish_calibrate(calibrate: subprocess.Popen) -> int:
    """Let ``magcal calibrate`` end (Ctrl-C after the grace time); return its status."""
    try:
        calibrate.wait(timeout=CALIBRATE_GRACE_S)
    except subprocess.TimeoutExpired:
        calibrate.send_signal(signal.SIGINT)
        try:
            calibrate.wait(timeout=60.0)
        except subprocess.TimeoutExpired:
            calibrate.kill()
            calibrate.wait()
            raise GraphError('magcal calibrate did not fit within 60 s of Ctrl-C') from None
    code = calibrate.returncode
    return code if code >= 0 else 1
