#!/usr/bin/env python3
"""Write synthetic calibration-session bags (and, with ``--record``, re-record the shipped ones).

Synthetic bags are what the tests use to exercise the reader without a ROS graph: a coil
session (FieldCommand steps of ``settle`` + ``dwell`` seconds, the end-of-sequence marker) and a
linear sensor, ``raw = inv(M) @ B + b + noise`` (so that ``M @ (raw - b) = B``), sampled at
``rate`` Hz on ``/magnetic_field``, with temperatures at 1 Hz. They are written with
:class:`magcal_node.bag_io.BagWriter` (the recorder's writer) and serialized with the rosbags
typestore, so no rclpy is needed.

Usage: ``python bags/make_bags.py --record`` records the shipped bags with ``magcal session
--record`` (see bags/README.md for the configurations).
"""

from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys
from typing import Optional, Sequence

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent

#: The truth of the synthetic sensor: calibrated = M @ (raw - b).
TRUTH_MATRIX = np.array([[1.02, 0.004, -0.003],
                         [0.0, 0.985, 0.006],
                         [0.0, 0.0, 1.011]])
TRUTH_OFFSET = np.array([120e-9, -75e-9, 40e-9])


def directions(n: int, seed: int = 0) -> np.ndarray:
    """Return ``n`` unit vectors spread over the sphere (a Fibonacci lattice, rotated)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5 ** 0.5) * k + seed
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _header(typestore, stamp_ns: int, frame_id: str):
    time_cls = typestore.types['builtin_interfaces/msg/Time']
    header_cls = typestore.types['std_msgs/msg/Header']
    return header_cls(stamp=time_cls(sec=stamp_ns // 1_000_000_000,
                                     nanosec=stamp_ns % 1_000_000_000), frame_id=frame_id)


def write_synthetic_session(path: pathlib.Path, *, steps: int = 30, field: float = 50e-6,
                            rate: float = 100.0, settle: float = 0.2, dwell: float = 0.5,
                            noise: float = 2e-9, seed: int = 0, storage: str = 'mcap',
                            magnetic_topics: Sequence[str] = ('/magnetic_field',),
                            frame_id: str = 'magnetometer', with_commands: bool = True,
                            with_end_marker: bool = True, outlier_fraction: float = 0.0,
                            t0: float = 100.0, typestore=None,
                            skip_readings: Optional[set] = None) -> dict:
    """Write a synthetic session bag at ``path``; return its truth and message counts."""
    from magcal_node.bag_io import (BagWriter, FIELD_COMMAND, MAGNETIC_FIELD, TEMPERATURE,
                                    magcal_typestore)

    rng = np.random.default_rng(seed)
    typestore = typestore or magcal_typestore()
    types = typestore.types
    fields = field * directions(steps, seed)
    inverse = np.linalg.inv(TRUTH_MATRIX)
    step_s = settle + dwell
    tick = int(round(1e9 / rate))
    t0_ns = int(t0 * 1e9)
    end_ns = t0_ns + int(round(steps * step_s * 1e9))
    events = []  # (stamp_ns, order, topic, payload)
    if with_commands:
        for k in range(steps + (1 if with_end_marker else 0)):
            start = t0_ns + int(round(k * step_s * 1e9))
            vec = fields[k] if k < steps else np.zeros(3)
            for settled, stamp in ((False, start), (True, start + int(round(settle * 1e9)))):
                if k == steps and settled:
                    continue
                msg = types[FIELD_COMMAND](
                    header=_header(typestore, stamp, 'coil'), step_index=k, step_count=steps,
                    field=types['geometry_msgs/msg/Vector3'](x=vec[0], y=vec[1], z=vec[2]),
                    settled=settled, sequence_id=7)
                events.append((stamp, 0, '/field_command',
                               typestore.serialize_cdr(msg, FIELD_COMMAND)))
    counts = {}
    zero9 = np.zeros(9)
    for topic_index, topic in enumerate(magnetic_topics):
        n = 0
        for i, stamp in enumerate(range(t0_ns - 5 * tick, end_ns + 5 * tick, tick)):
            if skip_readings and i in skip_readings:
                continue
            k = min(max((stamp - t0_ns) // int(round(step_s * 1e9)), 0), steps - 1)
            true_field = fields[k] if t0_ns <= stamp < end_ns else np.zeros(3)
            raw = inverse @ true_field + TRUTH_OFFSET + noise * rng.standard_normal(3)
            if outlier_fraction and rng.random() < outlier_fraction:
                raw = raw + 2e-6 * rng.standard_normal(3)
            msg = types[MAGNETIC_FIELD](
                header=_header(typestore, stamp, frame_id if topic_index == 0
                               else f'{frame_id}_{topic_index}'),
                magnetic_field=types['geometry_msgs/msg/Vector3'](x=raw[0], y=raw[1], z=raw[2]),
                magnetic_field_covariance=zero9)
            events.append((stamp, 1 + topic_index, topic,
                           typestore.serialize_cdr(msg, MAGNETIC_FIELD)))
            n += 1
        counts[topic] = n
    for which, base in (('sensor', 21.5), ('electronics', 30.0)):
        for stamp in range(t0_ns, end_ns, 1_000_000_000):
            msg = types[TEMPERATURE](header=_header(typestore, stamp, which),
                                     temperature=base + 1e-10 * (stamp - t0_ns) / 1e9,
                                     variance=0.01)
            events.append((stamp, 9, f'/temperature/{which}',
                           typestore.serialize_cdr(msg, TEMPERATURE)))
    events.sort(key=lambda e: (e[0], e[1]))
    topic_types = {'/field_command': FIELD_COMMAND, '/temperature/sensor': TEMPERATURE,
                   '/temperature/electronics': TEMPERATURE,
                   **{t: MAGNETIC_FIELD for t in magnetic_topics}}
    with BagWriter(path, storage=storage, typestore=typestore) as writer:
        for topic in sorted({e[2] for e in events}):
            writer.add_topic(topic, topic_types[topic])
        for stamp, _, topic, data in events:
            # Receive time: the stamp plus a small transport delay, as a recorder would see.
            writer.write(topic, stamp + 300_000, bytes(data))
    return {'matrix': TRUTH_MATRIX, 'offset': TRUTH_OFFSET, 'counts': counts,
            'fields': fields, 'messages': len(events)}


def record_shipped(out: pathlib.Path) -> None:
    """Record the shipped bags with ``magcal session --record`` (see bags/README.md)."""
    root = HERE.parent
    configs = {
        'helmholtz_default': [],
        'outliers_drift': ['--sensor-config', str(HERE / 'configs' / 'outliers_drift.yaml')],
    }
    for name, extra in configs.items():
        target = out / name
        if target.exists():
            print(f'{target} exists: skipped', file=sys.stderr)
            continue
        cmd = [str(root / 'magcal'), 'session', '--steps', '60', '--seed', '3', '--record',
               str(target), '--out', str(out / f'{name}.calibration.yaml'), '--json',
               *extra]
        print(' '.join(cmd), file=sys.stderr)
        result = subprocess.run(cmd, check=False, capture_output=True, text=True)
        (out / f'{name}.session.json').write_text(result.stdout)
        if result.returncode != 0:
            raise SystemExit(f'{name}: session failed: {result.stderr.strip()}')


def main() -> int:
    """Write a synthetic bag (default) or record the shipped ones (``--record``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--record', action='store_true', help='record the shipped bags')
    parser.add_argument('--synthetic', type=pathlib.Path, help='write one synthetic bag here')
    parser.add_argument('--steps', type=int, default=30)
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    args = parser.parse_args()
    if args.record:
        record_shipped(HERE)
    if args.synthetic:
        info = write_synthetic_session(args.synthetic, steps=args.steps, storage=args.storage)
        print(f'{args.synthetic}: {info["messages"]} messages')
    return 0


if __name__ == '__main__':
    sys.exit(main())
