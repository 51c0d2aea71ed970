"""Shared pieces of the benchmarks: timing, the machine, the tests' truths and generators.

The synthetic problems are those of the calibration tests (``src/magcal_node/test/
calibration``): their sphere design, realistic truth and forward models are imported from the
test modules by path rather than copied, so the benchmark measures what the tests assert.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import pathlib
import platform
import statistics
import sys
import time
from types import ModuleType
from typing import Any, Callable, Sequence

import numpy as np

#: Repository root (test/bench -> two levels up).
REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
#: The shared real data sets beside the repository.
REALDATA = REPO_ROOT.parent / 'shared' / 'realdata'
_TESTS = REPO_ROOT / 'src' / 'magcal_node' / 'test' / 'calibration'

#: The tests' field modulus [T] and raw noise per axis [T].
FIELD = 50e-6
NOISE = 1e-9


def _load(name: str, path: pathlib.Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@functools.lru_cache(maxsize=None)
def test_helpers() -> tuple[ModuleType, ModuleType]:
    """Return the calibration tests' (conftest, test_monte_carlo) modules."""
    return (_load('bench_calibration_conftest', _TESTS / 'conftest.py'),
            _load('bench_calibration_monte_carlo', _TESTS / 'test_monte_carlo.py'))


def fibonacci(n: int) -> np.ndarray:
    """Return n near-uniform unit vectors (the tests' Fibonacci lattice)."""
    return test_helpers()[0]._fibonacci(n)


def sphere_directions() -> np.ndarray:
    """Return the tests' 200 near-uniform directions in their shuffled order."""
    return test_helpers()[0].sphere_directions.__wrapped__()


def half_sphere_directions(n: int = 200) -> np.ndarray:
    """Return n near-uniform directions of the upper half sphere (z > 0), shuffled."""
    dirs = fibonacci(2 * n)
    dirs = dirs[dirs[:, 2] > 0.0][:n]
    return dirs[np.random.default_rng(2024).permutation(len(dirs))]


def linear_truth() -> tuple[np.ndarray, np.ndarray]:
    """Return the tests' realistic (M, b) (fluxgate class: 1e-3 errors, 300 nT offsets)."""
    return test_helpers()[0].linear_truth.__wrapped__()


def raw_from_field(field_vectors: np.ndarray, matrix: np.ndarray,
                   offset: np.ndarray) -> np.ndarray:
    """Return raw readings of field vectors for calibrated = M (raw - b) (tests' model)."""
    return test_helpers()[1]._raw_from_field(field_vectors, matrix, offset)


def scalar_truth(matrix: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Return the QR-gauge (upper triangular) scalar parameters of (M, b) (tests' helper)."""
    return test_helpers()[1]._scalar_truth(matrix, offset)


def orsted_case():
    """Return the tests' Ørsted class (TRUTH and the _setup generator)."""
    return test_helpers()[1].TestOrsted


def add_outliers(raw: np.ndarray, rng: np.random.Generator, fraction: float = 0.02,
                 size: float = 200e-9) -> np.ndarray:
    """Return raw with ``fraction`` of its rows kicked by ``size`` in a random direction.

    The tests' outlier model (4 of 200 samples kicked by 200 nT), as a fraction.
    """
    raw = raw.copy()
    k = max(1, int(round(fraction * len(raw))))
    bad = rng.choice(len(raw), k, replace=False)
    kick = rng.standard_normal((k, 3))
    raw[bad] += size * kick / np.linalg.norm(kick, axis=1)[:, None]
    return raw


def median_time(func: Callable[[], Any], repeats: int = 5, warmup: int = 1,
                min_total: float = 0.0) -> tuple[float, list[float], Any]:
    """Return (median [s], all timings, last result) of ``func`` after ``warmup`` calls.

    With ``min_total`` > 0 a quick function is repeated until the repeats together took at
    least that long (each timing is still of one call).
    """
    result = None
    for _ in range(warmup):
        result = func()
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < repeats or (time.perf_counter() - start < min_total
                                   and len(times) < 1000):
        t0 = time.perf_counter()
        result = func()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, result


def interleaved_medians(funcs: Sequence[Callable[[], Any]], repeats: int = 5,
                        warmup: int = 1, min_total: float = 0.0
                        ) -> tuple[list[float], list[list[float]], list[Any]]:
    """Time several functions in turns (f1, f2, ..., f1, f2, ...); return their medians.

    On a shared machine whose load changes during the run, taking turns keeps the ratios of
    the medians fair: every function sees the same mix of quiet and busy moments. Returns
    (medians [s], timings per function, last result per function).
    """
    results: list[Any] = [None] * len(funcs)
    for _ in range(warmup):
        results = [f() for f in funcs]
    times: list[list[float]] = [[] for _ in funcs]
    start = time.perf_counter()
    while len(times[0]) < repeats or (time.perf_counter() - start < min_total
                                      and len(times[0]) < 1000):
        for i, f in enumerate(funcs):
            t0 = time.perf_counter()
            results[i] = f()
            times[i].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times], times, results


def blas_info() -> str:
    """Return which BLAS (and which kernel) numpy runs, as far as it can be told."""
    try:
        from threadpoolctl import threadpool_info
        infos = [f"{i.get('internal_api')} {i.get('version')} {i.get('architecture')} "
                 f"threads={i.get('num_threads')}" for i in threadpool_info()
                 if i.get('user_api') == 'blas']
        if infos:
            return '; '.join(infos)
    except ImportError:
        pass
    try:
        config = np.show_config(mode='dicts')
        blas = config['Build Dependencies']['blas']
        return f"{blas.get('name')} {blas.get('version')} (threadpoolctl not installed)"
    except Exception:  # noqa: BLE001 - informative only
        return 'unknown'


def machine() -> dict[str, Any]:
    """Return a description of the machine and the software the figures were measured on."""
    cpu = platform.processor() or ''
    try:
        for line in pathlib.Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    try:
        mem_kb = int(next(line.split()[1] for line in
                          pathlib.Path('/proc/meminfo').read_text().splitlines()
                          if line.startswith('MemTotal')))
    except (OSError, StopIteration, ValueError):
        mem_kb = 0
    import scipy
    env = {k: v for k, v in os.environ.items() if k.startswith('OPENBLAS_')}
    return {'cpu': cpu, 'cores': os.cpu_count(), 'memory_gb': round(mem_kb / 1e6, 1),
            'kernel': platform.release(), 'python': sys.version.split()[0],
            'numpy': np.__version__, 'scipy': scipy.__version__, 'blas': blas_info(),
            'openblas_env': env, 'load_average': os.getloadavg()}
