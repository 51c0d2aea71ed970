"""Section 2: the seed's thin-shell bisection against the Gauss-Newton scalar fit.

Same data for both: the tests' 200 directions at 50 uT with 1 nT noise and their realistic
truth. Measured: median wall time of a whole ``fit`` call, cost-function evaluations (the
bisection's ``result.evaluations``; for Gauss-Newton the residual-vector evaluations, counted
by wrapping the residual function), and the final sigma of seed eq. 2.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from magcal_node.calibration import CalibrationData, fit
from magcal_node.calibration.estimators import scalar as scalar_module

from . import common


class _Counter:
    """Count the calls of the scalar residual the Gauss-Newton fit makes."""

    def __init__(self) -> None:
        self.calls = 0
        self._original = scalar_module.scalar_linear_residual

    def __enter__(self) -> '_Counter':
        def counted(*args, **kwargs):
            self.calls += 1
            return self._original(*args, **kwargs)
        scalar_module.scalar_linear_residual = counted
        return self

    def __exit__(self, *exc) -> None:
        scalar_module.scalar_linear_residual = self._original


def run(quick: bool = False) -> dict[str, Any]:
    """Return timings, evaluations and sigma of both methods on the same 200-vector data."""
    matrix, offset = common.linear_truth()
    clean = common.raw_from_field(common.FIELD * common.sphere_directions(), matrix, offset)
    rng = np.random.default_rng(7)
    data = CalibrationData(clean + common.NOISE * rng.standard_normal(clean.shape))
    repeats = 3 if quick else 11
    rows = {}
    variants = {'thin_shell_bisection': dict(method='thin_shell_bisection'),
                'scalar (Gauss-Newton, robust)': dict(method='scalar', robust=True),
                'scalar (Gauss-Newton, not robust)': dict(method='scalar', robust=False)}
    # in turns, so that the time ratio sees the same machine load on both sides; per turn
    # one bisection and ten of each Gauss-Newton fit (each call timed on its own)
    calls = [lambda kwargs=kwargs: fit(data, field=common.FIELD, **kwargs)
             for kwargs in variants.values()]
    per_turn = [1, 10, 10]
    all_times: list[list[float]] = [[] for _ in calls]
    results = [call() for call in calls]                    # warm-up
    for _ in range(repeats):
        for i, call in enumerate(calls):
            for _ in range(per_turn[i]):
                t0 = time.perf_counter()
                results[i] = call()
                all_times[i].append(time.perf_counter() - t0)
    medians = [statistics.median(t) for t in all_times]
    for (label, kwargs), median, times, result in zip(variants.items(), medians, all_times,
                                                      results):
        with _Counter() as counter:
            fit(data, field=common.FIELD, **kwargs)
        evaluations = result.evaluations if kwargs['method'] != 'scalar' else counter.calls
        rows[label] = {'median_s': median, 'repeats': len(times), 'success': result.success,
                       'evaluations': int(evaluations), 'iterations': result.iterations,
                       'sigma_eq2_T2': result.sigma_eq2, 'residual_rms_T': result.residual_rms,
                       'n_rejected': result.n_rejected}
        print(f'  seed method {label:34s} {median * 1e3:9.2f} ms  evals {evaluations:6d}  '
              f'sigma {result.sigma_eq2:.4e}', flush=True)
    ts = rows['thin_shell_bisection']
    for label in list(rows)[1:]:
        gn = rows[label]
        gn['speedup_vs_thin_shell'] = ts['median_s'] / gn['median_s']
        gn['sigma_ratio_vs_thin_shell'] = gn['sigma_eq2_T2'] / ts['sigma_eq2_T2']
    return {'rows': rows, 'n_samples': data.n_samples}
