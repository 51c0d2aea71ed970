"""Section 4: peers on the same data with the same scoring.

Methods: this library's ``fit`` (robust scalar, the default), ``circuitpython-mag-cal``
1.4.1 (``mag_cal.Sensor.fit_ellipsoid``, installed apart from the product by
:func:`ensure_peers`), and the independent sphere-then-ellipsoid Levenberg-Marquardt fit of
:mod:`.lm_ellipsoid`.

Scoring, identical for every method: each fits the training samples; its calibrated moduli
are scaled by one factor so that their median over the training samples is the reference
field F (the peers calibrate to a unit or arbitrary radius); the score is the rms of
``|B_cal| - F`` over the held-out samples in ppm of F. Held out: every other sample for the
large sets, leave-one-out for the 24-shot instruments. Offset error against the truth where
there is one; time: median of repeated fits of the training set.
"""

from __future__ import annotations

import glob
import importlib
import os
import subprocess
import sys
from typing import Any, Callable

import numpy as np

from magcal_node.calibration import CalibrationData, fit
from magcal_node.ingest import load_samples

from . import common, lm_ellipsoid

PEER_DIR = common.REPO_ROOT / 'build' / 'bench-peers'
#: The peer and what it needs beyond numpy and scipy (none: Adafruit-Blinka, which it
#: declares, is only used on CircuitPython boards and is not imported by mag_cal).
PEER_REQUIREMENTS = ('circuitpython-mag-cal==1.4.1',)


def ensure_peers() -> str:
    """Install the peer packages into build/bench-peers (once); put them on sys.path."""
    marker = PEER_DIR / '.installed'
    wanted = '\n'.join(PEER_REQUIREMENTS)
    if not (marker.is_file() and marker.read_text() == wanted):
        subprocess.run([sys.executable, '-m', 'pip', 'install', '--quiet', '--no-deps',
                        '--upgrade', '--target', str(PEER_DIR), *PEER_REQUIREMENTS],
                       check=True)
        marker.write_text(wanted)
    if str(PEER_DIR) not in sys.path:
        sys.path.append(str(PEER_DIR))
    importlib.invalidate_caches()
    return wanted


# --------------------------------------------------------------------------------------------
# the three methods: each returns calibrate(raw) -> (N, 3) and the offset in raw units

def _ours(train: np.ndarray, field: float, units: str):
    result = fit(CalibrationData(train, units=units), field=field)
    if not result.success:
        raise RuntimeError(result.message)
    return result.calibrate, result.offset


def _mag_cal(train: np.ndarray, field: float, units: str):
    from mag_cal import Sensor

    sensor = Sensor('+X+Y+Z')
    sensor.fit_ellipsoid(train.copy())
    return (lambda raw: sensor.apply(np.array(raw, dtype=float))), np.array(sensor.centre)


def _lm(train: np.ndarray, field: float, units: str):
    result = lm_ellipsoid.fit(train)
    return result.calibrate, result.offset


METHODS: dict[str, Callable] = {'magcal (ours)': _ours, 'circuitpython-mag-cal 1.4.1': _mag_cal,
                                'LM sphere+ellipsoid (PX4/ArduPilot-style)': _lm}


# --------------------------------------------------------------------------------------------
# data sets: (raw, F, units, peer scale, truth offset or None, split)

def _mems_truth() -> tuple[np.ndarray, np.ndarray]:
    """Return a MEMS-class (M, b): 5 % scale, 2 % cross-axis errors, ~10 uT offsets."""
    matrix = np.array([[1.05, 0.02, -0.015], [0.0, 0.97, 0.025], [0.0, 0.0, 1.02]])
    return matrix, np.array([12e-6, -7e-6, 4e-6])


def _synthetic(kind: str, rng: np.random.Generator) -> dict[str, Any]:
    n = 1000
    if kind == 'half sphere':
        dirs = common.fibonacci(2 * n)
        dirs = dirs[dirs[:, 2] > 0][rng.permutation(n)]
    else:
        dirs = common.fibonacci(n)[rng.permutation(n)]
    matrix, offset = _mems_truth()
    raw = common.raw_from_field(common.FIELD * dirs, matrix, offset)
    raw = raw + 50e-9 * rng.standard_normal(raw.shape)       # 1000 ppm of F per axis
    train_mask = np.arange(n) % 2 == 0
    if kind == 'outliers':
        train = raw[train_mask]
        raw[train_mask] = common.add_outliers(train, rng, 0.02, 5e-6)
    return {'raw': raw, 'field': common.FIELD, 'units': 'T', 'truth_offset': offset,
            'train': train_mask, 'noise_ppm': 1e6 * 50e-9 / common.FIELD}


def _fluxgate(kind: str, rng: np.random.Generator) -> dict[str, Any]:
    """Return the tests' 200-direction fluxgate design (1 nT noise), optionally 2 % outliers."""
    matrix, offset = common.linear_truth()
    raw = common.raw_from_field(common.FIELD * common.sphere_directions(), matrix, offset)
    raw = raw + common.NOISE * rng.standard_normal(raw.shape)
    train_mask = np.arange(len(raw)) % 2 == 0
    if kind == 'outliers':
        raw[train_mask] = common.add_outliers(raw[train_mask], rng)
    return {'raw': raw, 'field': common.FIELD, 'units': 'T', 'truth_offset': offset,
            'train': train_mask, 'noise_ppm': 1e6 * common.NOISE / common.FIELD}


def datasets() -> dict[str, dict[str, Any]]:
    """Return every data set of the comparison, synthetic first, then the real ones."""
    rng = np.random.default_rng(4)
    sets = {'synthetic MEMS clean (1000)': _synthetic('clean', rng),
            'synthetic MEMS 2% outliers (1000)': _synthetic('outliers', rng),
            'synthetic MEMS half sphere (1000)': _synthetic('half sphere', rng),
            'synthetic fluxgate clean (200, tests)': _fluxgate('clean', rng),
            'synthetic fluxgate 2% outliers (200, tests)': _fluxgate('outliers', rng)}
    for name in ('filtered', 'noisy'):
        path = common.REALDATA / 'qmc5883l_handheld' / f'{name}.csv'
        if path.is_file():
            data = load_samples(path, 'counts')
            sets[f'QMC5883L {name} ({data.n_samples}, counts)'] = {
                'raw': data.raw, 'field': common.FIELD, 'units': 'counts',
                'truth_offset': None, 'train': np.arange(data.n_samples) % 2 == 0}
    for path in sorted(glob.glob(str(common.REALDATA / 'cave_survey_24shot' / '*.csv'))):
        data = load_samples(path, 'uT')
        sets[f'cave 24-shot {os.path.basename(path)[:-4]}'] = {
            'raw': data.raw, 'field': common.FIELD, 'units': 'T', 'truth_offset': None,
            'train': None}
    return sets


def _peer_input(raw: np.ndarray, units: str) -> tuple[np.ndarray, float]:
    """Return readings as the peers take them (uT for tesla, counts as they are)."""
    scale = 1e6 if units == 'T' else 1.0
    return raw * scale, scale


def _score(method: Callable, raw, field, units, train_idx, test_idx) -> tuple[float, Any]:
    """Fit on raw[train_idx]; return (held-out residuals / F, offset) with the common scale."""
    inputs, scale = (raw, 1.0) if method is _ours else _peer_input(raw, units)
    calibrate, offset = method(inputs[train_idx], field, units)
    moduli_train = np.linalg.norm(calibrate(inputs[train_idx]), axis=1)
    factor = field / np.median(moduli_train)
    moduli = factor * np.linalg.norm(calibrate(inputs[test_idx]), axis=1)
    return (moduli - field) / field, np.asarray(offset) / scale


def run(quick: bool = False) -> dict[str, Any]:
    """Return the comparison table: per data set and method, ppm, offset error, time."""
    installed = ensure_peers()
    rows = []
    for set_name, spec in datasets().items():
        raw, field, units = spec['raw'], spec['field'], spec['units']
        n = len(raw)
        for label, method in METHODS.items():
            row: dict[str, Any] = {'dataset': set_name, 'method': label, 'n': n}
            try:
                if spec['train'] is None:         # leave-one-out
                    residuals, failed = [], []
                    for k in range(n):
                        train = np.arange(n) != k
                        try:
                            r, _ = _score(method, raw, field, units, train, ~train)
                        except Exception as err:  # noqa: BLE001 - a failed fold is a result
                            failed.append(f'fold {k}: {type(err).__name__}: {err}')
                            continue
                        residuals.append(r[0])
                    residuals = np.array(residuals)
                    row['folds_failed'] = failed
                    train_idx = np.ones(n, dtype=bool)
                else:
                    train_idx = spec['train']
                    residuals, _ = _score(method, raw, field, units, train_idx, ~train_idx)
                inputs, scale = (raw, 1.0) if method is _ours else _peer_input(raw, units)
                median, times, out = common.median_time(
                    lambda: method(inputs[train_idx], field, units),
                    repeats=3 if quick else 5, min_total=0.2)
                row['held_out_ppm'] = float(1e6 * np.sqrt(np.mean(residuals ** 2)))
                row['time_median_s'] = median
                if spec['truth_offset'] is not None:
                    offset = np.asarray(out[1]) / scale
                    error = offset - spec['truth_offset']
                    row['offset_error_nT'] = float(1e9 * np.linalg.norm(error))
            except Exception as err:  # noqa: BLE001 - a failing peer is a result
                row['error'] = f'{type(err).__name__}: {err}'
            rows.append(row)
        group = rows[-len(METHODS):]
        best_peer = min(r.get('held_out_ppm', np.inf) for r in group[1:])
        ours = group[0].get('held_out_ppm', np.inf)
        group[0]['ratio_best_peer_over_ours'] = best_peer / ours
        print(f'  peers {set_name:44s} ours {ours:9.1f} ppm  best peer {best_peer:9.1f} ppm',
              flush=True)
    return {'rows': rows, 'peers_installed': installed, 'methods': list(METHODS)}
