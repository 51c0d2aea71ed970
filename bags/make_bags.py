#!/usr/bin/env python3
"""Write synthetic calibration-session bags (and, with ``--record``, re-record the shipped ones).

Synthetic bags are what the tests use to exercise the reader without a ROS graph: a coil
session (FieldCommand steps of ``settle`` + ``dwell`` seconds, the end-of-sequence marker) and a
linear sensor, ``raw = inv(M) @ B + b + noise`` (so that ``M @ (raw - b) = B``), sampled at
``rate`` Hz on ``/magnetic_field``, with temperatures at 1 Hz. They are written with
:class:`magcal_node.ingest.bags.BagWriter` (the recorder's writer) and serialized with the rosbags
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
#: The Ørsted-class sensor of the scalar session (its eq. 7 temperature and time terms).
ORSTED_SENSOR = HERE.parent / 'src' / 'magcal_node' / 'config' / 'sensor_orsted.yaml'

#: The truth of the synthetic sensor: calibrated = M @ (raw - b).
TRUTH_MATRIX = np.array([[1.02, 0.004, -0.003],
                         [0.0, 0.985, 0.006],
                         [0.0, 0.0, 1.011]])
TRUTH_OFFSET = np.array([120e-9, -75e-9, 40e-9])


def directions(n: int, rng_seed: int = 0) -> np.ndarray:
    """Return ``n`` unit vectors spread over the sphere (a Fibonacci lattice, rotated)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5 ** 0.5) * k + rng_seed
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _header(typestore, stamp_ns: int, frame_id: str):
    time_cls = typestore.types['builtin_interfaces/msg/Time']
    header_cls = typestore.types['std_msgs/msg/Header']
    return header_cls(stamp=time_cls(sec=stamp_ns // 1_000_000_000,
                                     nanosec=stamp_ns % 1_000_000_000), frame_id=frame_id)


def write_synthetic_session(path: pathlib.Path, *, steps: int = 30, field: float = 50e-6,
                            rate: float = 100.0, settle: float = 0.2, dwell: float = 0.5,
                            noise: float = 2e-9, rng_seed: int = 0, storage: str = 'mcap',
                            magnetic_topics: Sequence[str] = ('/magnetic_field',),
                            frame_id: str = 'magnetometer', with_commands: bool = True,
                            with_end_marker: bool = True, outlier_fraction: float = 0.0,
                            t0: float = 100.0, typestore=None,
                            skip_readings: Optional[set] = None,
                            scalar_rate: float = 0.0) -> dict:
    """Write a synthetic session bag at ``path``; return its truth and message counts.

    ``scalar_rate`` [Hz] > 0 adds ``/scalar_field``: an absolute scalar magnetometer reading
    the modulus of the true field (``field`` [T]) over the sequence, as in an Ørsted session.
    """
    from magcal_node.ingest.bags import (BagWriter, FIELD_COMMAND, MAGNETIC_FIELD,
                                         SCALAR_FIELD, TEMPERATURE, magcal_typestore)

    rng = np.random.default_rng(rng_seed)
    typestore = typestore or magcal_typestore()
    types = typestore.types
    fields = field * directions(steps, rng_seed)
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
    if scalar_rate > 0:
        for stamp in range(t0_ns, end_ns, int(round(1e9 / scalar_rate))):
            msg = types[SCALAR_FIELD](header=_header(typestore, stamp, 'overhauser'),
                                      field=field, variance=1e-20)
            events.append((stamp, 8, '/scalar_field', typestore.serialize_cdr(msg, SCALAR_FIELD)))
    events.sort(key=lambda e: (e[0], e[1]))
    topic_types = {'/field_command': FIELD_COMMAND, '/temperature/sensor': TEMPERATURE,
                   '/temperature/electronics': TEMPERATURE, '/scalar_field': SCALAR_FIELD,
                   **{t: MAGNETIC_FIELD for t in magnetic_topics}}
    with BagWriter(path, storage=storage, typestore=typestore) as writer:
        for topic in sorted({e[2] for e in events}):
            writer.add_topic(topic, topic_types[topic])
        for stamp, _, topic, data in events:
            # Receive time: the stamp plus a small transport delay, as a recorder would see.
            writer.write(topic, stamp + 300_000, bytes(data))
    return {'matrix': TRUTH_MATRIX, 'offset': TRUTH_OFFSET, 'counts': counts,
            'fields': fields, 'messages': len(events)}


#: The shipped sessions: ``magcal session`` options, spikes injected or not, the sensor and
#: coil configs (None: defaults). Each bag is small: a couple of MB at most.
SHIPPED = {
    'helmholtz_default': {'options': ['--steps', '40', '--rng-seed', '1', '--speed', '5'],
                          'spikes': False, 'sensor': None, 'coil': None},
    'outliers_drift': {'options': ['--steps', '40', '--rng-seed', '2', '--speed', '5'],
                       'spikes': True, 'sensor': None,
                       'coil': HERE / 'configs' / 'drifting_coil.yaml'},
    'orsted_scalar': {'options': ['--scenario', 'orsted', '--attitudes', '24',
                                  '--plateau-settle', '5', '--date', '2026-12-14',
                                  '--rng-seed', '3', '--speed', '5'],
                      'spikes': False, 'sensor': ORSTED_SENSOR, 'coil': None},
}
#: Every SPIKE_EVERY-th settled reading gets a spike reading 1 ms after it.
SPIKE_EVERY = 40
SPIKE_T = np.array([3.0e-6, -2.0e-6, 2.5e-6])
#: Readings received this long [s] before the first coil command are kept in a rewritten bag.
TRIM_S = 2.0


def expected_fit(sensor_path: Optional[pathlib.Path], coil_path: Optional[pathlib.Path],
                 rng_seed: int, commands: Sequence, samples: Sequence) -> dict:
    """Return what a linear12 fit against the (non-ideal) coil's commands should find.

    The session again without the sensor's noise: the coil model, seeded as the session's
    coil was, is stepped tick by tick from sim time 0 under the bag's commands (``commands``:
    its FieldCommand messages), so its residual field, drift, random walk and lag are the
    ones the sensor saw. The sensor reads that field with every deterministic error (offset
    drift, cubic non-linearity) at each tick of each step sample's readings (``samples``: the
    accumulator's, with their first and last reading stamps). The vector fit of those step
    means is what the recorded fit must find up to the sensor's noise. ``matrix_linear`` and
    ``offset_linear_T`` are the first-order closed form ``M = (S0 P R A)^-1``, ``b0 + S0 P R
    mean(r)``, for comparison: it leaves out the non-linearity and the drift's effect on M.
    """
    import dataclasses

    from helmholtz_sim.coil_model import CoilErrors, CoilModel
    from helmholtz_sim.session.scenarios import load_coil_config
    from magcal_node.calibration import CalibrationData, fit
    from magcal_node.sensor.model import (SensorConfig, SensorModel, calibration_truth,
                                          load_sensor_config)

    tick_ns = 10_000_000
    config = load_sensor_config(sensor_path) if sensor_path else SensorConfig()
    quiet = SensorModel(dataclasses.replace(config, noise_T=0.0, quantization_T=0.0))
    coil = CoilModel(CoilErrors.from_parameters(load_coil_config(coil_path) if coil_path
                                                else {}), tick_ns * 1e-9, rng_seed)
    changes = sorted((c.stamp_ns, tuple(vector3(c.msg.field))) for c in commands
                     if not c.msg.settled)
    end_ns = max(int(round(s.last_stamp * 1e9)) for s in samples)
    field_at, command, k = {}, (0.0, 0.0, 0.0), 0
    for n in range(end_ns // tick_ns + 1):
        while k < len(changes) and changes[k][0] <= n * tick_ns:
            command = changes[k][1]
            k += 1
        field_at[n] = coil.step(command, n * tick_ns * 1e-9)
    raw, reference = [], []
    for sample in samples:
        ticks = range(int(round(sample.first_stamp * 1e9)) // tick_ns,
                      int(round(sample.last_stamp * 1e9)) // tick_ns + 1)
        raw.append(np.mean([quiet.raw(field_at[n], n * tick_ns * 1e-9) for n in ticks],
                           axis=0))
        reference.append(sample.reference)
    result = fit(CalibrationData(np.array(raw), reference_vector=np.array(reference)),
                 model='linear12', method='vector', robust=False)
    truth = calibration_truth(config)
    forward = np.linalg.inv(truth.matrix)
    mean_time = float(np.mean([s.time for s in samples]))
    residual = np.mean([coil.residual_deterministic(s.time) for s in samples], axis=0)
    return {'matrix': result.matrix.tolist(), 'offset_T': result.offset.tolist(),
            'matrix_linear': np.linalg.inv(forward @ coil.matrix).tolist(),
            'offset_linear_T': (truth.offset + np.asarray(config.offset_drift_T_per_s)
                                * mean_time + forward @ residual).tolist()}


def vector3(v) -> np.ndarray:
    """Return a geometry_msgs/Vector3 as an array."""
    return np.array([v.x, v.y, v.z])


def orsted_truth(sensor_path: pathlib.Path, reference_time_s: float) -> dict:
    """Return the 24 eq. 8 parameters of the Ørsted sensor at the fit's reference epoch."""
    from magcal_node.calibration import default_parameter_names
    from magcal_node.sensor.model import calibration_truth, load_sensor_config

    names = default_parameter_names('orsted', 'orsted')
    values = calibration_truth(load_sensor_config(sensor_path)).parameters_at(
        names, reference_time_s)
    return {'parameters': dict(zip(names, values.tolist())),
            'reference_time_s': reference_time_s}


def rewrite_bag(src: pathlib.Path, dst: pathlib.Path, spikes: bool) -> int:
    """Copy bag ``src`` to ``dst`` (plain rosbags calls), trimmed; return the spikes added.

    Readings, temperatures and scalar readings stamped (header, sim time) more than TRIM_S
    before the first coil command or after the last are left out (by stamp, not by the time
    the recorder received them: a driver lagging behind the coil on a busy machine delivers
    the last steps' readings seconds after the end marker, and a receipt-time cut lost those
    steps from the bag while the live node had them); they only count as before the sequence or
    as settling after it, and they would be most of a small bag (the driver runs while the
    session waits for the graph and for the nodes to stop). With
    ``spikes``, an extra MagneticField message comes 1 ms after every SPIKE_EVERY-th reading
    stamped in a settled interval (and 1 ms or more before its end), offset by SPIKE_T: the
    robust step mean must reject it.
    """
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    from magcal_node.ingest.bags import (FIELD_COMMAND, MAGNETIC_FIELD, SCALAR_FIELD,
                                         TEMPERATURE, magcal_typestore)

    trimmed = (MAGNETIC_FIELD, TEMPERATURE, SCALAR_FIELD)
    typestore = magcal_typestore()
    with Reader(src) as reader:
        messages = list(reader.messages())
        connections = list(reader.connections)
    commands = [(log_ns, typestore.deserialize_cdr(data, FIELD_COMMAND))
                for conn, log_ns, data in messages if conn.msgtype == FIELD_COMMAND]
    stamps = sorted((c.header.stamp.sec * 10**9 + c.header.stamp.nanosec, c.settled)
                    for _, c in commands)
    first_stamp, last_stamp = stamps[0][0], stamps[-1][0]
    intervals = [(start, end) for (start, settled), (end, _) in zip(stamps, stamps[1:])
                 if settled]
    out = []
    n_settled = 0
    added = 0
    for conn, log_ns, data in messages:
        if conn.msgtype in trimmed:
            header = typestore.deserialize_cdr(data, conn.msgtype).header.stamp
            stamp = header.sec * 10**9 + header.nanosec
            if not first_stamp - TRIM_S * 1e9 <= stamp <= last_stamp + TRIM_S * 1e9:
                continue
        out.append((conn, log_ns, data))
        if not spikes or conn.msgtype != MAGNETIC_FIELD:
            continue
        msg = typestore.deserialize_cdr(data, MAGNETIC_FIELD)
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        if not any(start <= stamp and stamp + 1_000_000 < end for start, end in intervals):
            continue
        n_settled += 1
        if n_settled % SPIKE_EVERY:
            continue
        stamp += 1_000_000
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
        msg.magnetic_field.x += SPIKE_T[0]
        msg.magnetic_field.y += SPIKE_T[1]
        msg.magnetic_field.z += SPIKE_T[2]
        out.append((conn, log_ns + 1000, bytes(typestore.serialize_cdr(msg, MAGNETIC_FIELD))))
        added += 1
    with Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        new = {}
        for conn in connections:
            new[conn.id] = writer.add_connection(
                conn.topic, conn.msgtype, msgdef=conn.msgdef.data, rihs01=conn.digest,
                offered_qos_profiles=conn.ext.offered_qos_profiles)
        for conn, log_ns, data in sorted(out, key=lambda m: m[1]):
            writer.write(new[conn.id], log_ns, data)
    return added


def session_rng_seed(options: Sequence[str]) -> int:
    """Return the ``--rng-seed`` of ``magcal session`` options (its default 0 if not given)."""
    return int(options[list(options).index('--rng-seed') + 1]) if '--rng-seed' in options else 0


def record_shipped(out: pathlib.Path, names: Sequence[str] = ()) -> None:
    """Record the shipped bags with ``magcal session --record`` (see bags/README.md)."""
    import json
    import shutil
    import tempfile

    from magcal_node.ingest.bags import read_recording, recording_accumulator

    root = HERE.parent
    for name, spec in SHIPPED.items():
        target = out / name
        if names and name not in names:
            continue
        if target.exists():
            print(f'{target} exists: skipped', file=sys.stderr)
            continue
        work = pathlib.Path(tempfile.mkdtemp(prefix=f'make-bags-{name}-'))
        recorded = work / name
        cmd = [str(root / 'magcal'), 'session', '--record', str(recorded),
               '--out', str(work / 'calibration.yaml'), '--json', *spec['options']]
        if spec['sensor']:
            cmd += ['--sensor-config', str(spec['sensor'])]
        if spec['coil']:
            cmd += ['--coil-config', str(spec['coil'])]
        print(' '.join(cmd), file=sys.stderr)
        result = subprocess.run(cmd, check=False, capture_output=True, text=True)
        if result.returncode != 0:
            raise SystemExit(f'{name}: session failed: {result.stderr.strip()}')
        spikes = rewrite_bag(recorded, target, spec['spikes'])
        live = json.loads(result.stdout)
        recording = read_recording(target)
        if recording.reference == 'scalar':
            truth = orsted_truth(spec['sensor'], live['reference_time_s'])
        else:
            truth = expected_fit(spec['sensor'], spec['coil'], session_rng_seed(spec['options']),
                                 recording.commands, recording_accumulator(recording).samples)
        info = {'session': ' '.join(cmd[1:]).replace(str(work) + '/', '').replace(
                    str(HERE) + '/', 'bags/').replace(str(root) + '/', ''),
                'sensor_config': spec['sensor'].name if spec['sensor'] else 'default',
                'coil_config': spec['coil'].name if spec['coil'] else 'default',
                'spikes_injected': spikes, 'truth': truth, 'live_result': live}
        (out / f'{name}.json').write_text(json.dumps(info, indent=1) + '\n')
        shutil.rmtree(work, ignore_errors=True)


#: The real hand-turned QMC5883L data set (bags/README.md, handheld_qmc5883l) and its bag.
REALDATA = HERE.parent.parent / 'shared' / 'realdata'
HANDHELD = 'handheld_qmc5883l'
#: The QMC5883L's nominal gain at +-2 G: 12000 LSB/G, so one count is 1e-4 / 12000 T.
QMC5883L_TESLA_PER_COUNT = 1e-4 / 12000.0
HANDHELD_TOPIC = '/imu/mag'
HANDHELD_FRAME = 'imu_link'


def handheld_samples(csv_path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    """Return (stamps [ns] from the ``t`` column, readings [T] at the nominal gain)."""
    table = np.loadtxt(csv_path, delimiter=',', skiprows=1, usecols=(0, 1, 2, 3), ndmin=2)
    stamps = np.rint(table[:, 0] * 1e9).astype(np.int64)
    return stamps, table[:, 1:4] * QMC5883L_TESLA_PER_COUNT


def write_handheld_bag(csv_path: pathlib.Path, dst: pathlib.Path) -> int:
    """Write the hand-turned QMC5883L readings as a robot's ``/imu/mag`` bag; return its size.

    sensor_msgs/MagneticField in tesla at the nominal gain, header stamps from the CSV's
    ``t`` column (receive times the same), covariance zero (unknown), frame ``imu_link``;
    MCAP with zstd-compressed chunks, written with plain rosbags calls.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.typesys import get_typestore, Stores

    from magcal_node.ingest.bags import MAGNETIC_FIELD, type_definition

    typestore = get_typestore(Stores.ROS2_JAZZY)
    types = typestore.types
    stamps, field = handheld_samples(csv_path)
    zero9 = np.zeros(9)
    msgdef, digest = type_definition(typestore, MAGNETIC_FIELD)
    writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection(HANDHELD_TOPIC, MAGNETIC_FIELD, msgdef=msgdef,
                                     rihs01=digest)
        for stamp, (x, y, z) in zip(stamps.tolist(), field.tolist()):
            msg = types[MAGNETIC_FIELD](
                header=_header(typestore, stamp, HANDHELD_FRAME),
                magnetic_field=types['geometry_msgs/msg/Vector3'](x=x, y=y, z=z),
                magnetic_field_covariance=zero9)
            writer.write(conn, stamp, bytes(typestore.serialize_cdr(msg, MAGNETIC_FIELD)))
    return sum(p.stat().st_size for p in dst.iterdir())


def main() -> int:
    """Write a synthetic bag (default) or record the shipped ones (``--record``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--record', nargs='*', metavar='NAME',
                        help='record the shipped bags (default: every one that is missing)')
    parser.add_argument('--synthetic', type=pathlib.Path, help='write one synthetic bag here')
    parser.add_argument('--handheld', action='store_true',
                        help=f'write bags/{HANDHELD} from the real data set (if missing)')
    parser.add_argument('--realdata', type=pathlib.Path, default=REALDATA,
                        help=f'folder of the real data sets (default {REALDATA})')
    parser.add_argument('--steps', type=int, default=30)
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    args = parser.parse_args()
    if args.record is not None:
        record_shipped(HERE, args.record)
    if args.handheld:
        target = HERE / HANDHELD
        if target.exists():
            print(f'{target} exists: skipped', file=sys.stderr)
        else:
            size = write_handheld_bag(args.realdata / 'qmc5883l_handheld' / 'filtered.csv',
                                      target)
            print(f'{target}: {size} bytes')
    if args.synthetic:
        info = write_synthetic_session(args.synthetic, steps=args.steps, storage=args.storage)
        print(f'{args.synthetic}: {info["messages"]} messages')
    return 0


if __name__ == '__main__':
    sys.exit(main())
