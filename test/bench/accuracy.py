"""Section 1: accuracy against the physical limit (Monte Carlo rms error / CRLB).

Per estimator and scenario, ``DRAWS`` noise draws of the tests' 200-direction design (50 uT,
1 nT white noise per raw axis, the tests' truths): rms over the draws of each parameter's
error divided by its Cramér-Rao bound for the same design, and the mean of residual rms /
noise floor. Scenarios: clean, 2 % outliers (the tests' 200 nT kicks, noise estimated, robust
fit), half-sphere coverage (the upper hemisphere of directions).

thin_shell_bisection fits all 12 linear12 terms, of which the modulus cannot see the three
rotations: its (M, b) are mapped to the upper-triangular QR gauge and compared with the scalar
bound, so it is scored on the same nine observable parameters as the scalar estimator; its
reported sigma is compared on the three offsets only (its covariance is in the 12-term
minimum-norm gauge, where only the offsets mean the same as in the QR gauge).
"""

from __future__ import annotations

import math
import pathlib
import time
from typing import Any, Callable

import numpy as np

from magcal_node.calibration import CalibrationData, cramer_rao_bound, fit
from magcal_node.sensor.model import calibration_truth, load_sensor_config

from . import common

#: Monte Carlo draws per estimator: the tests' 400 for the fast linear12 estimators, fewer
#: for the 24-term Ørsted fit (tests: 300) and the bisection, to keep make bench short.
DRAWS = {'vector linear12': 400, 'scalar linear12': 400, 'orsted (scalar, 24 terms)': 100,
         'thin_shell_bisection': 100}
SCENARIOS = ('clean', '2% outliers', 'half sphere', 'hard-iron MEMS')
#: The sensor of the hard-iron scenario (its offsets, gains, skew, mounting and noise).
HARD_IRON_CONFIG = (common.REPO_ROOT / 'src' / 'magcal_node' / 'config'
                    / 'sensor_mems_hard_iron.yaml')
#: Estimators without a hard-iron row (the Ørsted case has its own, fluxgate truth).
NO_HARD_IRON = ('orsted (scalar, 24 terms)',)


def hard_iron_truth(path: pathlib.Path = HARD_IRON_CONFIG
                    ) -> tuple[np.ndarray, np.ndarray, float]:
    """Return (M, b [T], noise [T]) of the hard-iron sensor config, B = M (raw - b).

    Only the linear part of the sensor model is used (no non-linearity, quantization or
    temperature): the row compares the estimators with the Gaussian-noise CRLB.
    """
    config = load_sensor_config(path)
    truth = calibration_truth(config)
    return truth.matrix, truth.offset, float(config.noise_T)


def _qr_gauge(matrix: np.ndarray, offset: np.ndarray) -> np.ndarray:
    return common.scalar_truth(matrix, offset)


def _problem(estimator: str, scenario: str):
    """Return (make(rng) -> data, truth, crlb, fit kwargs, to_params, to_sigma).

    ``to_sigma(result)`` returns (reported sigma, the CRLB of the same parameters).
    """
    dirs = (common.half_sphere_directions() if scenario == 'half sphere'
            else common.sphere_directions())
    if scenario == 'hard-iron MEMS':
        matrix, offset, sensor_noise = hard_iron_truth()
    else:
        matrix, offset = common.linear_truth()
        sensor_noise = common.NOISE
    noise = None if scenario in ('2% outliers', 'hard-iron MEMS') else sensor_noise

    def perturb(clean, rng):
        raw = clean + sensor_noise * rng.standard_normal(clean.shape)
        return common.add_outliers(raw, rng) if scenario == '2% outliers' else raw

    if estimator == 'orsted (scalar, 24 terms)':
        case = common.orsted_case()
        clean, _, columns = case()._setup(dirs)
        truth = case.TRUTH
        crlb = cramer_rao_bound(CalibrationData(clean, **columns), 'orsted', 'orsted', truth,
                                common.NOISE, field=common.FIELD)
        return (lambda rng: CalibrationData(perturb(clean, rng), **columns), truth, crlb,
                dict(model='orsted', field=common.FIELD, noise_std=noise),
                lambda r: r.parameters, lambda r: (r.std, crlb))
    ref = common.FIELD * dirs
    clean = common.raw_from_field(ref, matrix, offset)
    if estimator == 'vector linear12':
        truth = np.concatenate([matrix.ravel(), offset])
        crlb = cramer_rao_bound(CalibrationData(clean, reference_vector=ref), 'linear12',
                                'vector', truth, sensor_noise)
        return (lambda rng: CalibrationData(perturb(clean, rng), reference_vector=ref),
                truth, crlb, dict(method='vector', noise_std=noise), lambda r: r.parameters,
                lambda r: (r.std, crlb))
    truth = common.scalar_truth(matrix, offset)
    crlb = cramer_rao_bound(CalibrationData(clean), 'linear12', 'scalar', truth,
                            sensor_noise, field=common.FIELD)
    method = 'scalar' if estimator == 'scalar linear12' else 'thin_shell_bisection'
    if method == 'scalar':
        to_params, to_sigma = (lambda r: r.parameters), (lambda r: (r.std, crlb))
    else:
        # offsets: the last three of both the 12-term and the QR-gauge (scalar) names
        to_params = (lambda r: _qr_gauge(r.matrix, r.offset))
        to_sigma = (lambda r: (r.std[-3:], crlb[-3:]))
    return (lambda rng: CalibrationData(perturb(clean, rng)), truth, crlb,
            dict(method=method, field=common.FIELD, noise_std=noise), to_params, to_sigma)


def _monte_carlo(make: Callable, truth, crlb, kwargs, to_params, to_sigma, draws: int,
                 rng_seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(rng_seed)
    errors, floors, sigmas, failures = [], [], [], 0
    for _ in range(draws):
        result = fit(make(rng), **kwargs)
        if not result.success:
            failures += 1
            continue
        errors.append(to_params(result) - truth)
        floors.append(result.residual_rms / result.noise_floor)
        sigma, bound = to_sigma(result)
        sigmas.append(np.asarray(sigma) / bound)
    if not errors:
        return {'failures': failures, 'runs': draws}
    rms = np.sqrt(np.mean(np.array(errors) ** 2, axis=0))
    ratio = rms / crlb
    # reported sigma / CRLB per parameter, mean over the draws, and the sampling error of
    # that mean (the largest over the parameters)
    sigma_ratio = np.array(sigmas)
    sigma_mean = np.mean(sigma_ratio, axis=0)
    sigma_error = np.std(sigma_ratio, axis=0) / math.sqrt(len(sigmas))
    return {'runs': draws, 'failures': failures, 'ratio_max': float(np.max(ratio)),
            'ratio_median': float(np.median(ratio)),
            'ratio_per_parameter': [float(v) for v in ratio],
            'residual_over_floor': float(np.mean(floors)),
            # sampling error of an rms over k draws: about 1/sqrt(2k) relative
            'ratio_sampling_error': 1.0 / math.sqrt(2.0 * len(errors)),
            'sigma_over_crlb_min': float(np.min(sigma_mean)),
            'sigma_over_crlb_max': float(np.max(sigma_mean)),
            'sigma_over_crlb_per_parameter': [float(v) for v in sigma_mean],
            'sigma_sampling_error': float(np.max(sigma_error))}


def run(quick: bool = False) -> dict[str, Any]:
    """Return the accuracy table (one row per estimator and scenario)."""
    rows = []
    for i, (estimator, draws) in enumerate(DRAWS.items()):
        for j, scenario in enumerate(SCENARIOS):
            if scenario == 'hard-iron MEMS' and estimator in NO_HARD_IRON:
                continue
            n = max(10, draws // 5) if quick else draws
            t0 = time.perf_counter()
            make, truth, crlb, kwargs, to_params, to_sigma = _problem(estimator, scenario)
            row = _monte_carlo(make, truth, crlb, kwargs, to_params, to_sigma, n,
                               100 + 10 * i + j)
            row.update(estimator=estimator, scenario=scenario,
                       seconds=time.perf_counter() - t0,
                       target={'clean': 1.1, '2% outliers': 1.3,
                               'hard-iron MEMS': 1.1}.get(scenario))
            rows.append(row)
            print(f'  accuracy {estimator:28s} {scenario:12s} rms/CRLB max '
                  f"{row.get('ratio_max', math.nan):.3f} ({row['seconds']:.1f} s)", flush=True)
    return {'rows': rows}
