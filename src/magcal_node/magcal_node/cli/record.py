"""``magcal record BAG``: record a calibration session's topics into a rosbag2 bag.

By default every topic of the session's types is recorded as it appears on the graph
(sensor_msgs/MagneticField except ``*/calibrated``, magcal_msgs/FieldCommand,
sensor_msgs/Temperature, magcal_msgs/ScalarField, magcal_msgs/Calibration); ``--topics``
names them instead. The bag is MCAP (``--storage sqlite3`` for sqlite3), metadata version 9,
with the definitions of every type embedded. It is written under a hidden temporary name next
to BAG and renamed to BAG when the recording ends cleanly (Ctrl-C, SIGTERM, ``--duration``),
so BAG never names a half-written bag.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import signal
import subprocess
import sys
import time
from typing import Callable, Sequence

from ..ingest.bags import STORAGES, BagWriter
from ..calibration.errors import MagcalError

HELP = "record a session's topics (readings, coil steps, temperatures, results) into a bag"

#: After the stop request, messages are taken until none came for DRAIN_S [s] (at most
#: DRAIN_MAX_S [s]).
DRAIN_S = 0.3
DRAIN_MAX_S = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the recorder's options."""
    parser.add_argument('bag', type=pathlib.Path, help='bag directory to create')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help="record these topics (default: discover the session's topics "
                             'by type)')
    parser.add_argument('--storage', choices=STORAGES, default='mcap',
                        help='storage plugin (default mcap)')
    parser.add_argument('--duration', type=float,
                        help='stop after this many seconds (default: until Ctrl-C/SIGTERM)')
    parser.add_argument('--ready-file', type=pathlib.Path,
                        help='create this file once every --topics topic is subscribed '
                             '(for scripts that must not start publishing earlier)')


class _StopFlag:
    """Set by SIGINT/SIGTERM; checked between callbacks so no write is cut in half."""

    def __init__(self) -> None:
        self.set = False

    def __call__(self, signum, frame) -> None:
        self.set = True


def run(args: argparse.Namespace) -> int:
    """Record until stopped; return 0 when the bag was closed and renamed."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from ..nodes.bag_recorder import BagRecorder

    if args.duration is not None and not args.duration > 0:
        raise MagcalError(f'--duration must be positive, got {args.duration}')
    writer = BagWriter(args.bag, storage=args.storage)
    stop = _StopFlag()
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    recorder = None
    closed = False
    try:
        recorder = BagRecorder(writer, topics=args.topics)
        # One executor for the whole recording: rclpy.spin_once adds and removes the node on
        # every call, which rebuilds the wait set per message and loses bursts.
        executor = SingleThreadedExecutor()
        executor.add_node(recorder)
        print(f'magcal record: recording into {args.bag} ({args.storage}); Ctrl-C stops',
              file=sys.stderr)
        end = time.monotonic() + args.duration if args.duration else None
        ready = args.ready_file is None
        while not stop.set and (end is None or time.monotonic() < end):
            executor.spin_once(timeout_sec=0.01)
            recorder.drain()
            if not ready and not recorder.missing():
                args.ready_file.touch()
                ready = True
        # Take what already arrived before closing: a stop request does not lose messages
        # that are on the wire. Until nothing came for DRAIN_S (at most DRAIN_MAX_S).
        quiet_since = time.monotonic()
        drain_end = quiet_since + DRAIN_MAX_S
        while time.monotonic() - quiet_since < DRAIN_S and time.monotonic() < drain_end:
            executor.spin_once(timeout_sec=0.02)
            if recorder.drain():
                quiet_since = time.monotonic()
        path = writer.close()
        closed = True
        counts = ', '.join(f'{t} {n}' for t, n in writer.counts.items()) or 'no topics'
        print(f'magcal record: wrote {path}: {counts}', file=sys.stderr)
        if args.topics and recorder.missing():
            print(f'magcal record: warning: never saw {", ".join(recorder.missing())}',
                  file=sys.stderr)
        return 0
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if not closed:
            writer.abort()
        if recorder is not None:
            recorder.destroy_node()
        rclpy.try_shutdown()


#: What ``magcal session --record`` records: the calibration node's inputs and its result.
SESSION_TOPICS = ('/magnetic_field', '/field_command', '/temperature/sensor',
                  '/temperature/electronics', '/calibration_node/calibration',
                  '/calibration_node/status')


class RecorderProcess:
    """``magcal record`` as a child process, for a script that drives a session."""

    def __init__(self, bag: pathlib.Path, topics: Sequence[str], log_dir: pathlib.Path,
                 storage: str = 'mcap') -> None:
        """Start recording ``topics`` into ``bag``; its output goes to log_dir/recorder.log."""
        if bag.exists():
            raise MagcalError(f'--record {bag}: exists already (a bag is never overwritten)')
        log_dir.mkdir(parents=True, exist_ok=True)
        self.bag = bag
        self.log_path = log_dir / 'recorder.log'
        self._ready = log_dir / 'recorder.ready'
        self._ready.unlink(missing_ok=True)
        self._log = open(self.log_path, 'wb')
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'magcal_node.cli', 'record', str(bag), '--storage', storage,
             '--ready-file', str(self._ready), '--topics', *topics],
            stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=dict(os.environ), start_new_session=True)

    def _failed(self) -> MagcalError:
        tail = ' | '.join(self.log_path.read_text(errors='replace').strip().splitlines()[-2:])
        return MagcalError(f'the recorder exited with status {self.process.returncode} '
                           f'(log {self.log_path}: {tail})')

    def wait_ready(self, deadline: float, idle: Callable[[], None]) -> None:
        """Call ``idle`` until every topic is subscribed (monotonic ``deadline`` [s])."""
        while not self._ready.exists():
            if self.process.poll() is not None:
                raise self._failed()
            if time.monotonic() > deadline:
                raise MagcalError(f'the recorder did not subscribe to its topics in time (log '
                                  f'{self.log_path})')
            idle()

    def stop(self, timeout: float = 20.0) -> None:
        """Stop recording (SIGINT: the bag is closed and renamed); raise if that failed."""
        try:
            if self.process.poll() is None:
                self.process.send_signal(signal.SIGINT)
                try:
                    self.process.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait()
        finally:
            self._log.close()
        if self.process.returncode != 0 or not self.bag.is_dir():
            raise self._failed()
