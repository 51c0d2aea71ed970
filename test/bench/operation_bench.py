"""Section 6: a one-hour 100 Hz vehicle log read and fitted in operation (``--attitude``).

The log: a rosbag2 bag (MCAP) of one hour at 100 Hz, 360 000 ``sensor_msgs/MagneticField``
readings, 360 000 ``sensor_msgs/Imu`` attitudes (100 Hz), 36 000 ``sensor_msgs/BatteryState``
(10 Hz) and 3600 ``sensor_msgs/NavSatFix`` (1 Hz): a vehicle turning through every attitude
(a new random attitude every 5 s, slerped) while its current varies, its magnetometer
reading ``A R(q)^T B_IGRF + b + c I + noise``. It is written once
(:func:`magcal_node.ingest.vehicle_bag.write_vehicle_bag`, not timed). Measured in a child
process of its own, so that its peak resident memory belongs to the measurement: the
command's own path, :func:`magcal_node.cli.fit_operation.operation_data` (open the bag, read
the four topics in one pass, decode, slerp the attitude at each reading, IGRF at each fix)
then ``fit_operation``. Timing: the median of the repeats after a warm-up run (wall time,
and the child's CPU time, which the shared machine's load inflates less); memory: the
growth of the peak resident memory (VmHWM) over all runs from after the imports, against the
bag's bytes.

Target: read + fit <= 10 s, memory <= 5x the input (issue 28).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np

HOUR_S = 3600.0
RATE_HZ = 100.0
CURRENT_HZ = 10.0
GPS_HZ = 1.0
SITE = (47.3977, 8.5456, 488.0)
DATE = '2024-03-18'
TARGET_S = 10.0
TARGET_MEMORY = 5.0


def write_log(path: pathlib.Path, duration_s: float, rng_seed: int = 28) -> dict[str, Any]:
    """Write the benchmark's vehicle bag at ``path``; return its truth and sizes."""
    import datetime

    from scipy.spatial.transform import Rotation, Slerp

    from magcal_node.field.geomagnetic import igrf_enu
    from magcal_node.ingest.vehicle_bag import write_vehicle_bag

    rng = np.random.default_rng(rng_seed)
    t0 = 1.7e9
    time_s = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    knots = np.arange(0.0, duration_s + 5.0, 5.0)
    quat = Slerp(knots, Rotation.random(len(knots), random_state=rng_seed))(time_s)
    t_cur = np.arange(0.0, duration_s, 1.0 / CURRENT_HZ)
    current = 15.0 + 10.0 * np.sin(2 * np.pi * t_cur / 37.0) + rng.normal(0.0, 1.0, len(t_cur))
    t_gps = np.arange(0.0, duration_s, 1.0 / GPS_HZ)
    fixes = np.column_stack([SITE[0] + 1e-5 * np.sin(t_gps / 300.0),
                             SITE[1] + 1e-5 * np.cos(t_gps / 300.0),
                             SITE[2] + 20.0 * np.sin(t_gps / 600.0)])
    world = igrf_enu(*SITE, datetime.date.fromisoformat(DATE))[0]
    matrix = np.array([[1.03, 0.02, -0.01], [0.01, 0.97, 0.015], [-0.02, 0.01, 1.01]])
    offset = np.array([4e-6, -2.5e-6, 6e-6])
    coupling = np.array([1.5e-7, -0.8e-7, 2.0e-7])
    raw = quat.inv().apply(world) @ matrix.T + offset
    raw += np.interp(time_s, t_cur, current)[:, None] * coupling
    raw += rng.normal(0.0, 50e-9, raw.shape)
    write_vehicle_bag(path, magnetometer=('/imu/mag', t0 + time_s, raw, 'imu_link'),
                      attitude=('/imu/data', t0 + time_s, quat.as_quat()),
                      currents=[('/battery_state', t0 + t_cur, current)],
                      position=('/gps/fix', t0 + t_gps, fixes))
    size = sum(f.stat().st_size for f in path.rglob('*') if f.is_file())
    return {'readings': len(time_s), 'attitudes': len(time_s), 'currents': len(t_cur),
            'fixes': len(t_gps), 'bag_bytes': int(size), 'offset_T': offset.tolist(),
            'coupling_T_per_A': coupling.tolist()}


def peak_rss_bytes() -> int:
    """Return this process's peak resident memory, VmHWM of /proc/self/status [bytes].

    Not ``ru_maxrss``: a child's starts at its parent's resident size at the fork (the
    parent here has just written a 200 MB bag), while VmHWM belongs to the process's own
    memory since its exec.
    """
    for line in pathlib.Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmHWM:'):
            return int(line.split()[1]) * 1024
    return 0


def _args(path: pathlib.Path) -> argparse.Namespace:
    return argparse.Namespace(file=str(path), topic='/imu/mag', attitude='/imu/data',
                              position='/gps/fix', site=None, date=DATE,
                              current=['/battery_state'], attitude_std=0.3,
                              field_model_std=150.0, field=None)


def measure(path: str, repeats: int) -> dict[str, Any]:
    """Read and fit the bag ``repeats`` times after a warm-up (the child process side)."""
    from magcal_node.calibration.operation.fit import fit_operation
    from magcal_node.cli.fit_operation import operation_data

    args = _args(pathlib.Path(path))
    rss_before = peak_rss_bytes()
    reads, fits, totals, cpus = [], [], [], []
    result = None
    for k in range(repeats + 1):
        start, cpu = time.perf_counter(), time.process_time()
        data, _, _ = operation_data(args)
        read = time.perf_counter()
        result = fit_operation(data)
        end = time.perf_counter()
        if k:
            reads.append(read - start)
            fits.append(end - read)
            totals.append(end - start)
            cpus.append(time.process_time() - cpu)
        if k == 0:
            rss_first = peak_rss_bytes()
        del data
    rss_after = peak_rss_bytes()
    return {'read_median_s': statistics.median(reads), 'fit_median_s': statistics.median(fits),
            'total_median_s': statistics.median(totals), 'repeats': repeats,
            'cpu_median_s': statistics.median(cpus),
            'peak_before_bytes': int(rss_before),
            'peak_growth_first_bytes': int(max(rss_first - rss_before, 0)),
            'peak_growth_bytes': int(max(rss_after - rss_before, 0)),
            'success': bool(result.success), 'n_samples': int(result.n_samples),
            'fitted_offset_T': [float(v) for v in result.offset],
            'std_b': [float(result.std[result.parameter_names.index(f'b_{a}')])
                      for a in 'xyz'],
            'fitted_coupling_T_per_A': [float(v)
                                        for v in result.interference[0].coefficient]
            if result.interference else None}


def run(quick: bool = False) -> dict[str, Any]:
    """Write the log, measure it in a child process; return the section's figures."""
    duration = HOUR_S / 10.0 if quick else HOUR_S
    repeats = 1 if quick else 3
    workdir = pathlib.Path(tempfile.mkdtemp(prefix='magcal-operation-bench-'))
    try:
        path = workdir / 'flight'
        started = time.perf_counter()
        truth = write_log(path, duration)
        write_s = time.perf_counter() - started
        code = ('import json, sys; sys.path.insert(0, sys.argv[3]); '
                'from bench import operation_bench as b; '
                'print(json.dumps(b.measure(sys.argv[1], int(sys.argv[2]))))')
        proc = subprocess.run([sys.executable, '-c', code, str(path), str(repeats),
                               str(pathlib.Path(__file__).resolve().parents[1])],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            return {'error': proc.stderr.strip().splitlines()[-1:] or ['failed'],
                    'duration_s': duration, **truth}
        figures = json.loads(proc.stdout.strip().splitlines()[-1])
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    memory = figures['peak_growth_bytes'] / truth['bag_bytes']
    return {'duration_s': duration, 'write_s': write_s, **truth, **figures,
            'memory_over_input': memory, 'target_s': TARGET_S,
            'target_memory': TARGET_MEMORY,
            'met_time': figures['total_median_s'] <= TARGET_S and not quick,
            'met_memory': memory <= TARGET_MEMORY}
