#!/usr/bin/env python3
"""Every figure of a fit, saved from one version of the code and compared with another.

The speed-ups of issue 30 must leave every result as it was to 1e-12 relative. This script
fits the shipped bags (``bags/*/``, in process as ``magcal fit BAG`` does, and through the
CLI's ``--json``), the real data sets the benchmark uses (the QMC5883L logs and the nine
24-shot instruments, whole and every leave-one-out fold) and the benchmark's synthetic data
sets (sections 1-4), and records every field of each :class:`CalibrationResult` together
with its ``to_json_dict()`` (covariance, std and CRLB included).

Usage (from the repository root, the environment of ``tools/env.sh``)::

    python test/bench/equality.py --save /tmp/reference.json [--code SRC] [--large]
    python test/bench/equality.py --check /tmp/reference.json [--large]

``--code SRC`` imports ``magcal_node`` from another tree (e.g. a ``git worktree`` of the
code before a change, ``/tmp/perf-base/src/magcal_node``). ``--large`` adds the 10^6-sample
fit of section 3. ``--check`` prints the largest relative difference per case and exits 1
when any number differs by more than ``--rtol`` (default 1e-12) or any text, count or flag
differs at all.

Relative difference: ``|a - b| / max(|a|, |b|)`` per number, except that a number of an
array (parameters, matrix, offset, covariance, std, CRLB, the JSON's vectors) is compared
with the largest magnitude of the same array in the same unit group as its scale where it is
itself far smaller (e.g. an off-diagonal entry that is rounding of zero); the covariance
against ``sqrt(C_ii C_jj)``.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import math
import os
import pathlib
import subprocess
import sys
from typing import Any, Callable, Iterator

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _setup_path(code: str | None) -> None:
    if code:
        sys.path.insert(0, str(pathlib.Path(code).resolve()))
    sys.path.insert(0, str(ROOT / 'test'))


def _record(result) -> dict[str, Any]:
    """Return every field of a result and its JSON dict as plain Python values."""
    import numpy as np

    out: dict[str, Any] = {}
    for f in dataclasses.fields(result):
        value = getattr(result, f.name)
        if f.name == 'created':
            continue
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
    return out


def cases(large: bool) -> Iterator[tuple[str, Callable[[], Any]]]:
    """Yield (name, fit) for every case: fit() returns a CalibrationResult or a JSON dict."""
    import numpy as np

    from bench import common, peers, scaling
    from magcal_node.calibration import CalibrationData, fit
    from magcal_node.cli.fit import load_and_fit
    from magcal_node.ingest import load_samples

    bag_variants = {
        'helmholtz_default': [{}, dict(method='scalar'), dict(robust=False),
                              dict(model='orsted9'), dict(method='thin_shell_bisection')],
        'outliers_drift': [{}, dict(method='scalar'), dict(robust=False)],
        'orsted_scalar': [{}, dict(model='orsted'), dict(model='orsted9'),
                          dict(robust=False)],
        'handheld_qmc5883l': [dict(units='counts', field='50uT'),
                              dict(units='counts', field='50uT', robust=False)],
    }
    for bag, variants in bag_variants.items():
        path = ROOT / 'bags' / bag
        for kwargs in variants:
            label = ','.join(f'{k}={v}' for k, v in kwargs.items()) or 'default'
            yield (f'bag {bag} [{label}]',
                   lambda path=path, kwargs=kwargs: load_and_fit(str(path), **kwargs)[1])
        yield f'cli magcal fit {bag} --json', lambda bag=bag, variants=variants: _cli(
            bag, variants[0])
    # real data of section 4: the QMC5883L logs (whole and the training half) and the
    # 24-shot instruments (whole and every leave-one-out fold)
    qmc = common.REALDATA / 'qmc5883l_handheld'
    for name in ('filtered', 'noisy'):
        data = load_samples(qmc / f'{name}.csv', 'counts')
        half = data.subset(np.arange(data.n_samples) % 2 == 0)
        yield f'qmc {name} whole', lambda data=data: fit(data, field=common.FIELD)
        yield f'qmc {name} train', lambda half=half: fit(half, field=common.FIELD)
        yield f'qmc {name} plain', lambda half=half: fit(half, field=common.FIELD,
                                                         robust=False)
    for path in sorted(glob.glob(str(common.REALDATA / 'cave_survey_24shot' / '*.csv'))):
        data = load_samples(path, 'uT')
        set_name = os.path.basename(path)[:-4]
        yield f'cave {set_name} whole', lambda data=data: fit(data, field=common.FIELD)
        for k in range(data.n_samples):
            train = data.subset(np.arange(data.n_samples) != k)
            yield f'cave {set_name} fold {k}', lambda train=train: fit(train,
                                                                       field=common.FIELD)
    # section 4's synthetic sets (training halves, as timed)
    for set_name, spec in peers.datasets().items():
        if spec['train'] is None or set_name.startswith('QMC'):
            continue
        train = CalibrationData(spec['raw'][spec['train']], units=spec['units'])
        yield f'peers {set_name}', lambda train=train: fit(train, field=common.FIELD)
        yield f'peers {set_name} plain', lambda train=train: fit(train, field=common.FIELD,
                                                                 robust=False)
    # section 2's data with its three methods
    matrix, offset = common.linear_truth()
    clean = common.raw_from_field(common.FIELD * common.sphere_directions(), matrix, offset)
    rng = np.random.default_rng(7)
    seed_data = CalibrationData(clean + common.NOISE * rng.standard_normal(clean.shape))
    for kwargs in (dict(method='thin_shell_bisection'), dict(method='scalar', robust=True),
                   dict(method='scalar', robust=False), dict(method='scalar',
                                                             noise_std=common.NOISE)):
        yield (f'seed data {kwargs}',
               lambda kwargs=kwargs: fit(seed_data, field=common.FIELD, **kwargs))
    # section 3's data
    for n in scaling.SIZES:
        if n >= 1_000_000 and not large:
            continue
        yield f'scaling N={n}', lambda n=n: fit(scaling._data(n), field=common.FIELD)
    # section 1's problems: three seeded draws of every estimator and scenario
    estimators = ('vector linear12', 'scalar linear12', 'orsted (scalar, 24 terms)',
                  'thin_shell_bisection')
    scenarios = ('clean', '2% outliers', 'half sphere', 'hard-iron MEMS')
    from bench import accuracy
    for estimator in estimators:
        for scenario in scenarios:
            if estimator.startswith('orsted') and scenario == 'hard-iron MEMS':
                continue
            make, _, _, kwargs, _, _ = accuracy._problem(estimator, scenario)
            rng = np.random.default_rng(11)
            draws = 1 if estimator == 'thin_shell_bisection' else 3
            for k in range(draws):
                data = make(rng)
                yield (f'accuracy {estimator} {scenario} draw {k}',
                       lambda data=data, kwargs=kwargs: fit(data, **kwargs))
    # per-sample noise, references with their own noise, priors, vector Ørsted
    yield from _more_cases()


def _more_cases() -> Iterator[tuple[str, Callable[[], Any]]]:
    import numpy as np

    from bench import common
    from magcal_node.calibration import CalibrationData, fit

    matrix, offset = common.linear_truth()
    dirs = common.sphere_directions()
    ref = common.FIELD * dirs
    clean = common.raw_from_field(ref, matrix, offset)
    rng = np.random.default_rng(31)
    std = common.NOISE * rng.uniform(0.5, 2.0, len(clean))
    raw = clean + std[:, None] * rng.standard_normal(clean.shape)
    modulus = np.linalg.norm(ref, axis=1) + 0.2e-9 * rng.standard_normal(len(ref))
    yield 'raw_std vector', lambda: fit(CalibrationData(raw, reference_vector=ref,
                                                        raw_std=std))
    yield 'raw_std scalar', lambda: fit(CalibrationData(raw, raw_std=std), field=common.FIELD)
    yield 'raw_std reference_scalar reference_std', lambda: fit(CalibrationData(
        raw, raw_std=std, reference_scalar=modulus, reference_std=np.full(len(raw), 0.2e-9)))
    yield 'reference_scalar', lambda: fit(CalibrationData(raw, reference_scalar=modulus))
    yield 'prior scalar', lambda: fit(CalibrationData(raw), field=common.FIELD,
                                      prior={'b_x': (300e-9, 10e-9)})
    case = common.orsted_case()
    o_clean, o_field, columns = case()._setup(dirs)
    o_raw = o_clean + common.NOISE * rng.standard_normal(o_clean.shape)
    yield 'orsted vector', lambda: fit(CalibrationData(o_raw, reference_vector=o_field,
                                                       **columns), model='orsted')
    yield 'orsted9 scalar', lambda: fit(CalibrationData(o_raw, **columns), model='orsted9',
                                        field=common.FIELD)
    planar = dirs.copy()
    planar[:, 2] = 0.0
    planar /= np.linalg.norm(planar, axis=1)[:, None]
    p_raw = common.raw_from_field(common.FIELD * planar, matrix, offset)
    p_raw = p_raw + common.NOISE * rng.standard_normal(p_raw.shape)
    yield 'planar scalar (undetermined)', lambda: fit(CalibrationData(p_raw),
                                                      field=common.FIELD)
    # beyond 32768 samples (the Jacobian is not stored): per-sample noise, references
    big = np.random.default_rng(32).standard_normal((40_000, 3))
    big = common.FIELD * big / np.linalg.norm(big, axis=1)[:, None]
    big_std = common.NOISE * np.random.default_rng(33).uniform(0.5, 2.0, len(big))
    big_raw = common.raw_from_field(big, matrix, offset)
    big_raw = big_raw + big_std[:, None] * np.random.default_rng(34).standard_normal(big.shape)
    big_mod = common.FIELD + 0.2e-9 * np.random.default_rng(35).standard_normal(len(big))
    yield 'raw_std scalar N=40000', lambda: fit(CalibrationData(big_raw, raw_std=big_std),
                                                field=common.FIELD)
    yield 'raw_std reference_std N=40000', lambda: fit(CalibrationData(
        big_raw, raw_std=big_std, reference_scalar=big_mod,
        reference_std=np.full(len(big), 0.2e-9)))
    yield 'raw_std vector N=40000', lambda: fit(CalibrationData(big_raw, reference_vector=big,
                                                                raw_std=big_std))
    heavy = clean + common.NOISE * rng.standard_normal(clean.shape)
    heavy[:30] += 5e-6
    yield 'scalar 15% outliers', lambda: fit(CalibrationData(heavy), field=common.FIELD)
    yield 'vector 15% outliers', lambda: fit(CalibrationData(heavy, reference_vector=ref))


def _cli(bag: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    args = [sys.executable, '-m', 'magcal_node.cli', 'fit', str(ROOT / 'bags' / bag), '--json']
    if 'units' in kwargs:
        args += ['--units', kwargs['units']]
    if 'field' in kwargs:
        args += ['--field', kwargs['field']]
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in sys.path if p)
    out = subprocess.run(args, capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    return {'json': json.loads(out.stdout), 'returncode': out.returncode}


def run_cases(large: bool, only: str = '') -> dict[str, Any]:
    """Fit every case (whose name holds ``only``); return {name: record} (or an error's text)."""
    records: dict[str, Any] = {}
    found = _more_cases() if only.startswith('more:') else cases(large)
    for name, call in found:
        if only.removeprefix('more:') not in name:
            continue
        try:
            result = call()
            records[name] = result if isinstance(result, dict) else _record(result)
        except Exception as err:  # noqa: BLE001 - a refusal is a result to compare
            records[name] = {'error': f'{type(err).__name__}: {err}'}
    return records


#: Fields whose numbers are compared against the largest of their own array.
_ARRAYS = ('parameters', 'std', 'crlb_std', 'matrix', 'offset', 'offset_T', 'soft_iron',
           'rotation', 'rotation_quaternion_xyzw', 'rotation_rpy_rad', 'std', 'crlb')


def _flatten(value, prefix='') -> Iterator[tuple[str, Any]]:
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _flatten(item, f'{prefix}.{key}' if prefix else str(key))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _flatten(item, f'{prefix}[{i}]')
    else:
        yield prefix, value


def _scale_groups(record: dict[str, Any]) -> dict[str, float]:
    """Return the largest magnitude of each array field (per unit group for parameters)."""
    scales: dict[str, float] = {}
    for path, value in _flatten(record):
        if not isinstance(value, (int, float)) or isinstance(value, bool) or value is None:
            continue
        key = _group(path, record)
        if key is not None and math.isfinite(value):
            scales[key] = max(scales.get(key, 0.0), abs(value))
    return scales


def _group(path: str, record: dict[str, Any]) -> str | None:
    """Return the scale group of a number's path, or None for a number compared alone."""
    head = path.split('.')[-1].split('[')[0] if '.' in path else path.split('[')[0]
    parts = path.split('.')
    if parts[0] == 'json' and len(parts) >= 3 and parts[1] in ('parameters', 'std', 'crlb'):
        return f'json.{parts[1]}:{_unit_group(parts[2])}'
    if head in _ARRAYS:
        base = path.split('[')[0]
        if base in ('parameters', 'std', 'crlb_std'):
            i = int(path.split('[')[1].rstrip(']'))
            names = record.get('parameter_names') or []
            return f'{base}:{_unit_group(names[i]) if i < len(names) else ""}'
        return base
    return None


def _unit_group(name: str) -> str:
    """Group the parameters whose magnitudes compare (offsets with offsets, etc.)."""
    return name.split('_')[0]


def compare(ref: dict[str, Any], new: dict[str, Any]) -> tuple[float, list[str]]:
    """Return (largest relative difference, exact mismatches) of two records."""
    if set(ref) != set(new):
        return math.inf, [f'keys differ: {sorted(set(ref) ^ set(new))}']
    worst = 0.0
    exact: list[str] = []
    scales = _scale_groups(ref)
    flat_new = dict(_flatten(new))
    cov = ref.get('covariance')
    for path, a in _flatten(ref):
        if path not in flat_new:
            exact.append(f'{path} missing')
            continue
        b = flat_new[path]
        if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, str) or a is None \
                or b is None or isinstance(a, int) and isinstance(b, int):
            if a != b:
                exact.append(f'{path}: {a!r} != {b!r}')
            continue
        a, b = float(a), float(b)
        if math.isnan(a) or math.isnan(b) or math.isinf(a) or math.isinf(b):
            if not (a == b or (math.isnan(a) and math.isnan(b))):
                exact.append(f'{path}: {a!r} != {b!r}')
            continue
        size = max(abs(a), abs(b))
        key = _group(path, ref)
        if key is not None:
            size = max(size, scales.get(key, 0.0))
        if path.startswith('covariance[') and cov is not None:
            i, j = (int(t) for t in path[len('covariance['):-1].split(']['))
            size = max(size, math.sqrt(abs(cov[i][i] * cov[j][j])))
        if size == 0.0:
            continue
        worst = max(worst, abs(a - b) / size)
    return worst, exact


def main(argv: list[str] | None = None) -> int:
    """Save or check the records of every case."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument('--save', metavar='FILE')
    group.add_argument('--check', metavar='FILE')
    parser.add_argument('--code', help='the magcal_node source tree to import (default: this)')
    parser.add_argument('--large', action='store_true', help='add the 10^6-sample fit')
    parser.add_argument('--rtol', type=float, default=1e-12)
    parser.add_argument('--only', default='', help='only the cases whose name holds this text '
                        '(more:TEXT: among the per-sample-noise and prior cases only)')
    parser.add_argument('--merge', metavar='FILE',
                        help='with --save: add the cases saved to those already in FILE')
    args = parser.parse_args(argv)
    _setup_path(args.code)
    import magcal_node
    print(f'magcal_node from {pathlib.Path(magcal_node.__file__).parent}', flush=True)
    records = run_cases(args.large, args.only)
    if args.save:
        if args.merge:
            records = {**json.loads(pathlib.Path(args.merge).read_text()), **records}
        pathlib.Path(args.save).write_text(json.dumps(records, indent=0, allow_nan=True))
        print(f'saved {len(records)} cases to {args.save}')
        return 0
    reference = json.loads(pathlib.Path(args.check).read_text())
    failures = 0
    overall = 0.0
    for name, ref in reference.items():
        if name not in records:
            if (not args.large and name.startswith('scaling N=1000000')) or (
                    args.only.removeprefix('more:') not in name):
                continue
            print(f'MISSING {name}')
            failures += 1
            continue
        worst, exact = compare(ref, records[name])
        overall = max(overall, worst)
        bad = worst > args.rtol or exact
        failures += bool(bad)
        if bad:
            print(f'DIFF {name}: max rel {worst:.3g}; ' + '; '.join(exact[:5]))
    print(f'{len(records)} cases, {failures} differ beyond {args.rtol:g} '
          f'(largest relative difference {overall:.3g})')
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
