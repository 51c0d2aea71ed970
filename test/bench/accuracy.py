"""Section 1: accuracy against the physical limit (Monte Carlo rms error / CRLB).

Per estimator and scenario, ``seeds`` noise draws of the tests' 200-direction design (50 uT,
1 nT white noise per raw axis, the tests' truths): rms over the draws of each parameter's
error divided by its Cramér-Rao bound for the same design, and the mean of residual rms /
noise floor. Scenarios: clean, 2 % outliers (the tests' 200 nT kicks, noise estimated, robust
fit), half-sphere coverage (the upper hemisphere of directions).

thin_shell_bisection fits all 12 linear12 terms, of which the modulus cannot see the three
rotations: its (M, b) are mapped to the upper-triangular QR gauge and compared with the scalar
bound, so it is scored on the same nine observable parameters as the scalar estimator.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from magcal_node.calibration import CalibrationData, cramer_rao_bound, fit

from . import common

#: Monte Carlo draws per estimator: the tests' 400 for the fast linear12 estimators, fewer
#: for the 24-term Ørsted fit (tests: 300) and the bisection, to keep make bench short.
SEEDS = {'vector linear12': 400, 'scalar linear12': 400, 'orsted (scalar, 24 terms)': 100,
         'thin_shell_bisection': 100}
SCENARIOS = ('clean', '2% outliers', 'half sphere')


def _qr_gauge(matrix: np.ndarray, offset: np.ndarray) -> np.ndarray:
    return common.scalar_truth(matrix, offset)


def _problem(estimator: str, scenario: str):
    """Return (make(rng) -> CalibrationData, truth, crlb, fit kwargs, to_params)."""
    dirs = (common.half_sphere_directions() if scenario == 'half sphere'
            else common.sphere_directions())
    matrix, offset = common.linear_truth()
    noise = None if scenario == '2% outliers' else common.NOISE

    def perturb(clean, rng):
        raw = clean + common.NOISE * rng.standard_normal(clean.shape)
        return common.add_outliers(raw, rng) if scenario == '2% outliers' else raw

    if estimator == 'orsted (scalar, 24 terms)':
        case = common.orsted_case()
        clean, _, columns = case()._setup(dirs)
        truth = case.TRUTH
        crlb = cramer_rao_bound(CalibrationData(clean, **columns), 'orsted', 'orsted', truth,
                                common.NOISE, field=common.FIELD)
        return (lambda rng: CalibrationData(perturb(clean, rng), **columns), truth, crlb,
                dict(model='orsted', field=common.FIELD, noise_std=noise),
                lambda r: r.parameters)
    ref = common.FIELD * dirs
    clean = common.raw_from_field(ref, matrix, offset)
    if estimator == 'vector linear12':
        truth = np.concatenate([matrix.ravel(), offset])
        crlb = cramer_rao_bound(CalibrationData(clean, reference_vector=ref), 'linear12',
                                'vector', truth, common.NOISE)
        return (lambda rng: CalibrationData(perturb(clean, rng), reference_vector=ref),
                truth, crlb, dict(method='vector', noise_std=noise), lambda r: r.parameters)
    truth = common.scalar_truth(matrix, offset)
    crlb = cramer_rao_bound(CalibrationData(clean), 'linear12', 'scalar', truth,
                            common.NOISE, field=common.FIELD)
    method = 'scalar' if estimator == 'scalar linear12' else 'thin_shell_bisection'
    to_params = ((lambda r: r.parameters) if method == 'scalar'
                 else (lambda r: _qr_gauge(r.matrix, r.offset)))
    return (lambda rng: CalibrationData(perturb(clean, rng)), truth, crlb,
            dict(method=method, field=common.FIELD, noise_std=noise), to_params)


def _monte_carlo(make: Callable, truth, crlb, kwargs, to_params, seeds: int,
                 seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    errors, floors, failures = [], [], 0
    for _ in range(seeds):
        result = fit(make(rng), **kwargs)
        if not result.success:
            failures += 1
            continue
        errors.append(to_params(result) - truth)
        floors.append(result.residual_rms / result.noise_floor)
    if not errors:
        return {'failures': failures, 'runs': seeds}
    rms = np.sqrt(np.mean(np.array(errors) ** 2, axis=0))
    ratio = rms / crlb
    return {'runs': seeds, 'failures': failures, 'ratio_max': float(np.max(ratio)),
            'ratio_median': float(np.median(ratio)),
            'ratio_per_parameter': [float(v) for v in ratio],
            'residual_over_floor': float(np.mean(floors)),
            # sampling error of an rms over k draws: about 1/sqrt(2k) relative
            'ratio_sampling_error': 1.0 / math.sqrt(2.0 * len(errors))}


def run(quick: bool = False) -> dict[str, Any]:
    """Return the accuracy table (one row per estimator and scenario)."""
    rows = []
    for i, (estimator, seeds) in enumerate(SEEDS.items()):
        for j, scenario in enumerate(SCENARIOS):
            n = max(10, seeds // 5) if quick else seeds
            t0 = time.perf_counter()
            make, truth, crlb, kwargs, to_params = _problem(estimator, scenario)
            row = _monte_carlo(make, truth, crlb, kwargs, to_params, n, 100 + 10 * i + j)
            row.update(estimator=estimator, scenario=scenario,
                       seconds=time.perf_counter() - t0,
                       target={'clean': 1.1, '2% outliers': 1.3}.get(scenario))
            rows.append(row)
            print(f'  accuracy {estimator:28s} {scenario:12s} rms/CRLB max '
                  f"{row.get('ratio_max', math.nan):.3f} ({row['seconds']:.1f} s)", flush=True)
    return {'rows': rows}
