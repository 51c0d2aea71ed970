"""Section 3: fit time and peak memory against N, with the memory-bandwidth floor.

Each N runs in a subprocess of its own (``python -m bench.scaling N``, test/ on the path),
so that its peak resident memory (``ru_maxrss``) and the tracemalloc peak of one fit belong
to that N alone. The data: N directions uniform on the sphere through the tests' realistic
truth, 1 nT noise, robust scalar fit (the default ``fit(data, field=...)``).

The floor is one bare numpy pass over the same (N, 3) array that reads every element and
writes one number per sample, ``np.einsum('ij,ij->i', raw, raw)`` (the squared modulus: the
least a scalar fit must compute per iteration); ``raw.sum()`` (read only) is reported too.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tracemalloc
from typing import Any

import numpy as np

from . import common

SIZES = (200, 1_000, 10_000, 100_000, 1_000_000)


def _data(n: int):
    from magcal_node.calibration import CalibrationData

    rng = np.random.default_rng(n)
    dirs = rng.standard_normal((n, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    matrix, offset = common.linear_truth()
    raw = common.raw_from_field(common.FIELD * dirs, matrix, offset)
    raw += common.NOISE * rng.standard_normal(raw.shape)
    return CalibrationData(raw)


def measure(n: int, repeats: int) -> dict[str, Any]:
    """Measure one N in this process (the subprocess side)."""
    from magcal_node.calibration import fit
    from magcal_node.calibration.scratch import kept_bytes

    data = _data(n)
    raw = data.raw
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    # in turns, so that the ratio fit / pass sees the same machine load on both sides
    (fit_median, pass_median, sum_median), times, results = common.interleaved_medians(
        [lambda: fit(data, field=common.FIELD), lambda: np.einsum('ij,ij->i', raw, raw),
         raw.sum], repeats=repeats, min_total=0.3)
    fit_times, result = times[0], results[0]
    rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    # the scratch the fit takes from earlier fits is its memory too, though not allocated in it
    kept = kept_bytes()
    tracemalloc.start()
    fit(data, field=common.FIELD)
    peak = tracemalloc.get_traced_memory()[1] + kept
    tracemalloc.stop()
    return {'n': n, 'fit_median_s': fit_median, 'fit_repeats': len(fit_times),
            'pass_median_s': pass_median, 'sum_median_s': sum_median,
            'ratio_fit_over_pass': fit_median / pass_median,
            'ratio_fit_over_sum': fit_median / sum_median,
            'input_bytes': int(raw.nbytes), 'tracemalloc_peak_bytes': int(peak),
            'scratch_kept_bytes': int(kept),
            'peak_over_input': peak / raw.nbytes, 'peak_bytes_per_sample': peak / n,
            'maxrss_growth_bytes': int(max(rss_after - rss_before, 0) * 1024),
            'iterations': result.iterations, 'success': result.success,
            'n_rejected': result.n_rejected}


def run(quick: bool = False) -> dict[str, Any]:
    """Run every N in its own subprocess; return the rows."""
    rows = []
    env = dict(os.environ)
    env['PYTHONPATH'] = str(common.REPO_ROOT / 'test') + os.pathsep + env.get('PYTHONPATH', '')
    for n in SIZES:
        repeats = 3 if quick else (7 if n >= 1_000_000 else 11)
        out = subprocess.run([sys.executable, '-m', 'bench.scaling', str(n), str(repeats)],
                             cwd=common.REPO_ROOT, env=env, capture_output=True, text=True,
                             timeout=600)
        if out.returncode != 0:
            raise RuntimeError(f'scaling N={n} failed:\n{out.stderr[-2000:]}')
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"  scaling N={n:>8d} fit {row['fit_median_s'] * 1e3:9.2f} ms  pass "
              f"{row['pass_median_s'] * 1e3:7.3f} ms  ratio {row['ratio_fit_over_pass']:7.1f}  "
              f"peak {row['tracemalloc_peak_bytes'] / 1e6:7.1f} MB", flush=True)
    return {'rows': rows}


if __name__ == '__main__':
    print(json.dumps(measure(int(sys.argv[1]), int(sys.argv[2]))))
