"""A simulated fleet: N vehicles x M small rosbag2 bags whose compasses drift, one with a step.

Each log is a free-motion bag (``sensor_msgs/MagneticField`` on ``/imu/mag``, no coil
steps), the vehicle turned through the Earth's field of modulus ``field`` [T]:
``raw = inv(M) @ B + b + noise``, so ``M @ (raw - b) = B``, as ``magcal fit BAG --field``
fits it. ``M`` is upper triangular (what a modulus fit determines) and ``b`` [T]; both
drift slowly from log to log (well under one standard deviation of a fit per log), and the
``step_vehicle`` gets a step of ``step_size`` in ``step_parameter`` from its log
``step_at`` on (a magnetised screw, a new payload). Logs are a day apart; a log's time is its
first stamp. Corrupted logs (a truncated bag, a CSV of garbage, an empty CSV, a bag without
a magnetometer topic) are added to the first vehicles' folders.

Layout: ``OUT/<vehicle>/log_<k>/`` (bags, ``--vehicle '{vehicle}/*'``).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Optional

import numpy as np
from numpy.typing import NDArray

#: The parameter names of a modulus fit's ``linear12`` (upper triangular M, then b).
PARAMETERS = ('M_xx', 'M_xy', 'M_xz', 'M_yy', 'M_yz', 'M_zz', 'b_x', 'b_y', 'b_z')
_INDEX = {'M_xx': (0, 0), 'M_xy': (0, 1), 'M_xz': (0, 2), 'M_yy': (1, 1), 'M_yz': (1, 2),
          'M_zz': (2, 2)}
#: The first stamp of the fleet's first log [s] (2027-01-15T08:00:00Z) and the days between.
EPOCH_S = 1_800_000_000.0
DAY_S = 86_400.0
TOPIC = '/imu/mag'


@dataclasses.dataclass
class SimulatedLog:
    """One log of the simulated fleet and its truth: ``M @ (raw - b) = B``."""

    path: str
    vehicle: str
    index: int
    time_s: float
    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]


@dataclasses.dataclass
class SimulatedFleet:
    """The logs written, the corrupted ones, and where the step is."""

    logs: list[SimulatedLog]
    corrupted: list[str]
    step_vehicle: str
    step_parameter: str
    step_at: int

    def truth(self, name: str, log: SimulatedLog) -> float:
        """Return the true value of parameter ``name`` of ``log``."""
        if name in _INDEX:
            return float(log.matrix[_INDEX[name]])
        return float(log.offset['xyz'.index(name[-1])])


def vehicle_name(index: int) -> str:
    """Return the name of vehicle ``index`` (``v00``, ``v01``, ...)."""
    return f'v{index:02d}'


def write_fleet(out: str | os.PathLike, vehicles: int = 5, logs: int = 8, samples: int = 240,
                noise: float = 30e-9, field: float = 50e-6, step_vehicle: int = 1,
                step_parameter: str = 'b_y', step_size: float = 400e-9,
                step_at: Optional[int] = None, drift_per_log: float = 0.5e-9,
                corrupted: int = 4, rng_seed: int = 0) -> SimulatedFleet:
    """Write ``vehicles`` x ``logs`` bags (and ``corrupted`` bad logs) under ``out``.

    ``noise`` is the raw noise per component [T], ``field`` the modulus [T], ``step_size``
    the step [T for b, 1 for M], ``drift_per_log`` the drift of each offset per log [T]
    (the matrix drifts by ``drift_per_log / field`` per log). ``rng_seed`` seeds everything.
    """
    if step_parameter not in PARAMETERS:
        raise ValueError(f'step_parameter must be one of {", ".join(PARAMETERS)}')
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(rng_seed)
    step_at = logs // 2 if step_at is None else step_at
    written = []
    for v in range(vehicles):
        name = vehicle_name(v)
        (out / name).mkdir(exist_ok=True)
        matrix = np.eye(3) + np.triu(rng.uniform(-0.02, 0.02, (3, 3)))
        offset = rng.uniform(-5e-6, 5e-6, 3)
        drift_b = rng.standard_normal(3)
        drift_m = np.triu(rng.standard_normal((3, 3)))
        for k in range(logs):
            m_k = matrix + drift_m * (drift_per_log / field) * k
            b_k = offset + drift_b * drift_per_log * k
            if v == step_vehicle and k >= step_at:
                if step_parameter in _INDEX:
                    m_k = m_k.copy()
                    m_k[_INDEX[step_parameter]] += step_size
                else:
                    b_k = b_k.copy()
                    b_k['xyz'.index(step_parameter[-1])] += step_size
            t0 = EPOCH_S + k * DAY_S + v * 600.0
            path = out / name / f'log_{k:03d}'
            write_free_bag(path, m_k, b_k, t0, samples, noise, field, rng)
            written.append(SimulatedLog(str(path), name, k, t0, m_k, b_k))
    bad = write_corrupted(out, min(corrupted, 4), vehicles, rng)
    return SimulatedFleet(written, bad, vehicle_name(step_vehicle), step_parameter, step_at)


def write_free_bag(path: Path, matrix: NDArray[np.float64], offset: NDArray[np.float64],
                   t0: float, samples: int, noise: float, field: float,
                   rng: np.random.Generator, rate: float = 50.0) -> None:
    """Write one free-motion bag of ``samples`` readings at ``rate`` Hz from ``t0`` [s]."""
    from ..ingest.bags import BagWriter, MAGNETIC_FIELD, magcal_typestore

    typestore = magcal_typestore()
    types = typestore.types
    directions = rng.standard_normal((samples, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    raw = (field * directions) @ np.linalg.inv(matrix).T + offset
    raw += noise * rng.standard_normal(raw.shape)
    zero9 = np.zeros(9)
    start_ns = int(round(t0 * 1e9))
    tick_ns = int(round(1e9 / rate))
    with BagWriter(path, storage='mcap', typestore=typestore) as writer:
        writer.add_topic(TOPIC, MAGNETIC_FIELD)
        for i, reading in enumerate(raw):
            stamp = start_ns + i * tick_ns
            header = types['std_msgs/msg/Header'](
                stamp=types['builtin_interfaces/msg/Time'](sec=stamp // 1_000_000_000,
                                                           nanosec=stamp % 1_000_000_000),
                frame_id='compass')
            msg = types[MAGNETIC_FIELD](
                header=header, magnetic_field_covariance=zero9,
                magnetic_field=types['geometry_msgs/msg/Vector3'](
                    x=reading[0], y=reading[1], z=reading[2]))
            data = typestore.serialize_cdr(msg, MAGNETIC_FIELD)
            writer.write(TOPIC, stamp + 200_000, bytes(data))


def write_corrupted(out: Path, count: int, vehicles: int, rng: np.random.Generator
                    ) -> list[str]:
    """Write ``count`` (at most 4) logs that cannot be read or fitted; return their paths."""
    from ..ingest.bags import BagWriter, TEMPERATURE, magcal_typestore

    paths = []
    kinds = ('truncated', 'garbage', 'empty', 'no_magnetometer')[:count]
    for i, kind in enumerate(kinds):
        folder = out / vehicle_name(i % max(vehicles, 1))
        folder.mkdir(parents=True, exist_ok=True)
        if kind == 'truncated':
            path = folder / 'log_truncated'
            write_free_bag(path, np.eye(3), np.zeros(3), EPOCH_S, 120, 30e-9, 50e-6, rng)
            storage = next(path.glob('*.mcap'))
            data = storage.read_bytes()
            storage.write_bytes(data[:len(data) // 3])
        elif kind == 'garbage':
            path = folder / 'log_garbage.csv'
            path.write_text('t,bx,by,bz\n0,1e-5,zz,3e-5\n1,?,2,\n', encoding='utf-8')
        elif kind == 'empty':
            path = folder / 'log_empty.csv'
            path.write_bytes(b'')
        else:
            path = folder / 'log_no_magnetometer'
            typestore = magcal_typestore()
            types = typestore.types
            with BagWriter(path, storage='mcap', typestore=typestore) as writer:
                writer.add_topic('/temperature/sensor', TEMPERATURE)
                for k in range(5):
                    stamp = int(EPOCH_S * 1e9) + k * 1_000_000_000
                    msg = types[TEMPERATURE](
                        header=types['std_msgs/msg/Header'](
                            stamp=types['builtin_interfaces/msg/Time'](
                                sec=stamp // 1_000_000_000, nanosec=0), frame_id='sensor'),
                        temperature=21.0, variance=0.01)
                    writer.write('/temperature/sensor', stamp,
                                 bytes(typestore.serialize_cdr(msg, TEMPERATURE)))
        paths.append(str(path))
    return paths


def main(argv: Optional[list[str]] = None) -> int:
    """Write a simulated fleet: ``python -m magcal_node.fleet.simulate OUT [options]``."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument('out', help='folder to write OUT/<vehicle>/log_<k>/ into')
    parser.add_argument('--vehicles', type=int, default=5)
    parser.add_argument('--logs', type=int, default=8, help='logs per vehicle')
    parser.add_argument('--samples', type=int, default=240, help='readings per log')
    parser.add_argument('--corrupted', type=int, default=4, help='bad logs (at most 4)')
    parser.add_argument('--rng-seed', type=int, default=0)
    args = parser.parse_args(argv)
    fleet = write_fleet(args.out, vehicles=args.vehicles, logs=args.logs,
                        samples=args.samples, corrupted=args.corrupted,
                        rng_seed=args.rng_seed)
    print(f'wrote {len(fleet.logs)} logs and {len(fleet.corrupted)} corrupted ones to '
          f'{args.out}; {fleet.step_vehicle} steps in {fleet.step_parameter} from its log '
          f'{fleet.step_at}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
