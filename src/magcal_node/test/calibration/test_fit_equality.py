"""Every figure of a fit equals the one the code gave before the speed-ups of issue 30.

``fit_equality.json`` (beside this file) holds the results of the cases below as the code
of commit 3270949 (before issue 30) computed them, every field of the
:class:`CalibrationResult` and its ``to_json_dict()``. Each case is fit again and compared
to 1e-12 relative (numbers of an array against the largest of that array, a covariance
entry against ``sqrt(C_ii C_jj)``);
texts, counts and flags must be equal. ``test/bench/equality.py`` makes the same check on
every data set of the benchmark and the bags. Regenerate the fixture only from the code
before a change: ``python test_fit_equality.py --save fit_equality.json`` run with that
code first on ``sys.path``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import sys
from typing import Any, Callable, Iterator

import numpy as np
import pytest

from magcal_node.calibration import CalibrationData, fit
from magcal_node.calibration.models.geometry import nonorthogonality_matrix
from magcal_node.calibration.models.orsted import orsted_sensitivity_offset, OrstedInputs

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from sphere_lattice import fibonacci  # noqa: E402 - the test tree's, beside conftest.py

FIXTURE = pathlib.Path(__file__).with_name('fit_equality.json')
RTOL = 1e-12
FIELD = 50e-6
NOISE = 1e-9
ORSTED_TRUTH = np.concatenate([
    [300e-9, -200e-9, 150e-9], [1 + 1e-3, 1 - 2e-3, 1 + 0.5e-3], [1e-3, -2e-3, 1.5e-3],
    [0.5e-9, -0.3e-9, 0.2e-9], [1e-12, -2e-12, 0.5e-12], [20e-6, -10e-6, 15e-6],
    [30e-6, 25e-6, -20e-6], [1e-9, -1e-9, 2e-9]])


def _cases() -> Iterator[tuple[str, Callable[[], Any]]]:
    """Yield (name, fit) of representative fits: every estimator, robust and plain."""
    matrix = np.array([[1.0 + 1.2e-3, 0.8e-3, -0.5e-3], [-1.1e-3, 1.0 - 0.9e-3, 1.3e-3],
                       [0.6e-3, -0.7e-3, 1.0 + 0.4e-3]])
    offset = np.array([320e-9, -180e-9, 95e-9])
    dirs = fibonacci(200)[np.random.default_rng(2024).permutation(200)]
    ref = FIELD * dirs
    clean = (ref @ np.linalg.inv(matrix).T) + offset
    rng = np.random.default_rng(30)
    raw = clean + NOISE * rng.standard_normal(clean.shape)
    bad = raw.copy()
    kick = rng.standard_normal((4, 3))
    bad[:4] += 200e-9 * kick / np.linalg.norm(kick, axis=1)[:, None]
    std = NOISE * rng.uniform(0.5, 2.0, len(raw))
    noisy = clean + std[:, None] * rng.standard_normal(clean.shape)
    modulus = FIELD + 0.2e-9 * rng.standard_normal(len(raw))
    half = fibonacci(400)
    half = half[half[:, 2] > 0][:200]
    half_raw = FIELD * half @ np.linalg.inv(matrix).T + offset
    half_raw = half_raw + NOISE * rng.standard_normal(half_raw.shape)
    mems = np.array([[1.05, 0.02, -0.015], [0.0, 0.97, 0.025], [0.0, 0.0, 1.02]]) / 1e-7
    counts = (FIELD * fibonacci(500)) @ np.linalg.inv(mems).T + np.array([120., -70., 40.])
    counts = counts + 0.5 * rng.standard_normal(counts.shape)
    yield 'scalar robust', lambda: fit(CalibrationData(raw), field=FIELD)
    yield 'scalar plain', lambda: fit(CalibrationData(raw), field=FIELD, robust=False)
    yield 'scalar given noise', lambda: fit(CalibrationData(raw), field=FIELD, noise_std=NOISE)
    yield 'scalar outliers', lambda: fit(CalibrationData(bad), field=FIELD)
    yield 'scalar half sphere', lambda: fit(CalibrationData(half_raw), field=FIELD)
    yield 'scalar counts', lambda: fit(CalibrationData(counts, units='counts'), field=FIELD)
    yield 'scalar prior', lambda: fit(CalibrationData(raw), field=FIELD,
                                      prior={'b_x': (320e-9, 10e-9)})
    yield 'scalar raw_std reference_std', lambda: fit(CalibrationData(
        noisy, raw_std=std, reference_scalar=modulus, reference_std=np.full(len(raw), 0.2e-9)))
    big = np.random.default_rng(32).standard_normal((40_000, 3))
    big = FIELD * big / np.linalg.norm(big, axis=1)[:, None]
    big_std = NOISE * np.random.default_rng(33).uniform(0.5, 2.0, len(big))
    big_raw = big @ np.linalg.inv(matrix).T + offset
    big_raw = big_raw + big_std[:, None] * np.random.default_rng(34).standard_normal(big.shape)
    yield 'scalar raw_std beyond the stored Jacobian', lambda: fit(
        CalibrationData(big_raw, raw_std=big_std), field=FIELD)
    yield 'vector robust', lambda: fit(CalibrationData(raw, reference_vector=ref))
    yield 'vector outliers', lambda: fit(CalibrationData(bad, reference_vector=ref))
    yield 'vector raw_std', lambda: fit(CalibrationData(noisy, reference_vector=ref,
                                                        raw_std=std))
    yield 'thin shell', lambda: fit(CalibrationData(raw), field=FIELD,
                                    method='thin_shell_bisection')
    columns = dict(temperature_electronics=20 + 15 * rng.uniform(-1, 1, 200),
                   temperature_sensor=20 + 15 * rng.uniform(-1, 1, 200),
                   time=np.sort(rng.uniform(0, 3600, 200)))
    inputs = OrstedInputs.from_columns(columns['temperature_electronics'],
                                       columns['temperature_sensor'], columns['time'],
                                       20.0, 20.0, columns['time'][0])
    sens, off = orsted_sensitivity_offset(ORSTED_TRUTH, inputs)
    o_raw = sens * (ref @ nonorthogonality_matrix(ORSTED_TRUTH[6:9]).T) + off
    o_raw = o_raw + NOISE * rng.standard_normal(o_raw.shape)
    yield 'orsted scalar', lambda: fit(CalibrationData(o_raw, **columns), model='orsted',
                                       field=FIELD)
    yield 'orsted vector', lambda: fit(CalibrationData(o_raw, reference_vector=ref, **columns),
                                       model='orsted')


def _record(result) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(result):
        if f.name == 'created':
            continue
        value = getattr(result, f.name)
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif isinstance(value, (np.floating, np.integer, np.bool_)):
            value = value.item()
        elif isinstance(value, tuple):
            value = list(value)
        elif f.name == 'interference':
            value = [term.to_dict() for term in value]
        out[f.name] = value
    out['json'] = result.to_json_dict()
    return json.loads(json.dumps(out))


def _leaves(value, path=()) -> Iterator[tuple[tuple, Any]]:
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _leaves(item, path + (key,))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _leaves(item, path + (i,))
    else:
        yield path, value


def _differences(ref: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Return what differs: any text, count or flag, or a number beyond RTOL."""
    scale: dict[tuple, float] = {}
    for path, value in _leaves(ref):
        if isinstance(value, float) and math.isfinite(value):
            key = path[:-1] if path and isinstance(path[-1], int) else path
            key = key[:-1] if key and isinstance(key[-1], int) else key
            scale[key] = max(scale.get(key, 0.0), abs(value))
    flat_new = dict(_leaves(new))
    cov = ref.get('covariance')
    out = []
    if set(dict(_leaves(ref))) != set(flat_new):
        return ['the fields differ']
    for path, a in _leaves(ref):
        b = flat_new[path]
        if not (isinstance(a, float) and isinstance(b, float)):
            if a != b:
                out.append(f'{path}: {a!r} != {b!r}')
            continue
        if not (math.isfinite(a) and math.isfinite(b)):
            if not (a == b or (math.isnan(a) and math.isnan(b))):
                out.append(f'{path}: {a!r} != {b!r}')
            continue
        key = path[:-1] if path and isinstance(path[-1], int) else path
        key = key[:-1] if key and isinstance(key[-1], int) else key
        size = max(abs(a), abs(b))
        if path[0] != 'parameters' and path[:2] not in (('json', 'parameters'),):
            size = max(size, scale.get(key, 0.0))
        if path[0] == 'covariance' and cov is not None:
            size = max(size, math.sqrt(abs(cov[path[1]][path[1]] * cov[path[2]][path[2]])))
        if size and abs(a - b) > RTOL * size:
            out.append(f'{path}: {a!r} != {b!r}')
    return out


def _reference() -> dict[str, Any]:
    return json.loads(FIXTURE.read_text())


@pytest.mark.parametrize('name', [name for name, _ in _cases()])
def test_fit_equals_the_result_before_the_speed_ups(name):
    """Every number of the result is within 1e-12 of the saved one; the rest is equal."""
    call = dict(_cases())[name]
    reference = _reference()[name]
    assert _differences(reference, _record(call())) == []


def test_a_changed_figure_is_found():
    """The comparison itself finds a change at 1e-11 of a figure (it is not vacuous)."""
    reference = _reference()['scalar robust']
    changed = json.loads(json.dumps(reference))
    changed['json']['crlb']['b_x'] *= 1.0 + 1e-11
    assert _differences(reference, changed)
    assert _differences(reference, reference) == []


if __name__ == '__main__':
    if len(sys.argv) == 3 and sys.argv[1] == '--save':
        records = {name: _record(call()) for name, call in _cases()}
        pathlib.Path(sys.argv[2]).write_text(json.dumps(records, indent=0) + '\n')
