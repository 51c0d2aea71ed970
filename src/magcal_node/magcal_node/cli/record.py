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
import pathlib
import signal
import sys
import time

from ..bag_io import STORAGES, BagWriter
from ..calibration.errors import MagcalError

HELP = "record a session's topics (readings, coil steps, temperatures, results) into a bag"

#: Time spent after the stop request taking what is already on the wire [s].
DRAIN_S = 0.3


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
    from rclpy.signals import SignalHandlerOptions

    from ..bag_recorder import BagRecorder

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
        print(f'magcal record: recording into {args.bag} ({args.storage}); Ctrl-C stops',
              file=sys.stderr)
        end = time.monotonic() + args.duration if args.duration else None
        ready = args.ready_file is None
        while not stop.set and (end is None or time.monotonic() < end):
            rclpy.spin_once(recorder, timeout_sec=0.05)
            if not ready and not recorder.missing():
                args.ready_file.touch()
                ready = True
        # Take what already arrived before closing: a stop request does not lose messages
        # that are on the wire.
        drain_end = time.monotonic() + DRAIN_S
        while time.monotonic() < drain_end:
            rclpy.spin_once(recorder, timeout_sec=0.02)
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
