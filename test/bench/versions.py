"""The fits of two versions of the code timed side by side, each in processes of its own.

Usage (from the repository root, the environment of ``tools/env.sh``)::

    python -m bench.versions BASE_SRC NEW_SRC [--rounds 5] [--sets 'synthetic 24,qmc']

``BASE_SRC`` and ``NEW_SRC`` are ``src/magcal_node`` directories of two trees (e.g. a
``git worktree`` of the code before a change). Each round runs, for every data set, one child
process with each version in turn (warm-up, then the median of five timed loops of
``fit(CalibrationData(raw), field=50uT)``); the table gives the medians over the rounds and
their ratio. Processes, not turns in one process: the C allocator's heap is the process's, and
two versions in one process share it, so a change in how the fit takes its memory (issue 30,
calibration/scratch.py) would be hidden by the other version's arrays.

Data sets: ``synthetic N`` (the tests' truth, 1 nT noise; N <= 1000 on the Fibonacci
lattice, more in random directions), ``synthetic N 2%`` (with 2 % of the samples kicked by
200 nT), ``cave 23`` (a leave-one-out fold of the first 24-shot instrument) and ``qmc`` (the
QMC5883L training half of section 4, 11373 samples).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

from . import common

SETS = ('synthetic 24', 'synthetic 200', 'synthetic 1000', 'synthetic 1000 2%', 'cave 23',
        'synthetic 3000', 'qmc', 'synthetic 10000', 'synthetic 100000', 'synthetic 1000000')


def _data(name: str) -> tuple[np.ndarray, str]:
    """Return (raw, units) of a data set named as in :data:`SETS`."""
    from magcal_node.ingest import load_samples

    if name == 'cave 23':
        path = sorted((common.REALDATA / 'cave_survey_24shot').glob('*.csv'))[0]
        return load_samples(path, 'uT').raw[1:], 'T'
    if name == 'qmc':
        path = common.REALDATA / 'qmc5883l_handheld' / 'filtered.csv'
        return load_samples(path, 'counts').raw[::2].copy(), 'counts'
    words = name.split()
    n = int(words[1])
    rng = np.random.default_rng(5)
    dirs = common.fibonacci(n) if n <= 1000 else rng.standard_normal((n, 3))
    dirs = dirs / np.linalg.norm(dirs, axis=1)[:, None]
    matrix, offset = common.linear_truth()
    raw = common.raw_from_field(common.FIELD * dirs, matrix, offset)
    raw += common.NOISE * rng.standard_normal(raw.shape)
    if words[-1] == '2%':
        raw = common.add_outliers(raw, rng)
    return raw, 'T'


def child(name: str) -> float:
    """Return the median time [s] of one fit of a data set in this process."""
    from magcal_node.calibration import CalibrationData, fit

    raw, units = _data(name)

    def once():
        return fit(CalibrationData(raw, units=units), field=common.FIELD)

    reps = max(3, int(3e5 / (len(raw) + 300)))
    for _ in range(max(1, reps // 5)):
        once()
    loops = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(reps):
            once()
        loops.append((time.perf_counter() - start) / reps)
    return float(np.median(loops))


def _run(src: str, name: str) -> float:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [os.path.abspath(src), str(common.REPO_ROOT / 'test'), env.get('PYTHONPATH', '')])
    out = subprocess.run([sys.executable, '-m', 'bench.versions', '--child', name], env=env,
                         capture_output=True, text=True, check=True, timeout=600)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('base', nargs='?')
    parser.add_argument('new', nargs='?')
    parser.add_argument('--rounds', type=int, default=5)
    parser.add_argument('--sets', default=','.join(SETS))
    parser.add_argument('--child', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child)))
        return
    if not (args.base and args.new):
        parser.error('give the src/magcal_node directories of both versions')
    print(f"{'set':20s} {'base us':>10s} {'new us':>10s} {'base / new':>10s}")
    for name in args.sets.split(','):
        base, new = [], []
        for _ in range(args.rounds):
            base.append(_run(args.base, name))
            new.append(_run(args.new, name))
        b, n = float(np.median(base)), float(np.median(new))
        print(f'{name:20s} {b * 1e6:10.1f} {n * 1e6:10.1f} {b / n:10.2f}', flush=True)


if __name__ == '__main__':
    main()
