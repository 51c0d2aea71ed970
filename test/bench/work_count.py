"""The work a fit does, counted beside the fastest peer's, on section 4's training sets (issue 30).

Not run by ``make bench``: it explains section 4's time ratio rather than measuring it. Usage
(from ``test/``, the environment of ``tools/env.sh``, after a ``make bench`` installed the
peers into build/bench-peers)::

    python -m bench.work_count

For each data set it prints, for our default fit (``fit(CalibrationData(train), field=50uT)``)
and for circuitpython-mag-cal's ``fit_ellipsoid``:

* the passes over the data that the estimate itself needs: our quadric starts (the algebraic
  fit that is the whole of the peer's estimate) and our evaluations of the model's residual
  and Jacobian (Gauss-Newton's, Huber's and the inliers' refit), counted by wrapping the
  functions that compute them;
* the Python-level calls of one fit (functions and C functions, counted with
  ``sys.setprofile``), ours and the peer's, and their ratio: where the data are small, each
  call costs about the same whoever makes it, so the ratio of the calls is about the ratio of
  the times that section 4 measures.
"""

from __future__ import annotations

import sys
from typing import Callable

import numpy as np

from . import peers


def _calls(func: Callable[[], object]) -> int:
    """Return the Python-level calls (Python and C functions) that one ``func()`` makes."""
    count = 0

    def profile(frame, event, arg) -> None:
        nonlocal count
        if event in ('call', 'c_call'):
            count += 1

    sys.setprofile(profile)
    try:
        func()
    finally:
        sys.setprofile(None)
    return count


def _passes(train: np.ndarray, units: str) -> tuple[int, int]:
    """Return (quadric starts, model evaluations) of our fit of ``train``."""
    from magcal_node.calibration import CalibrationData, fit
    from magcal_node.calibration.estimators import scalar

    counted = {'ellipsoid_start': 0, 'scalar_linear_residual': 0, 'scalar_linear_normal': 0}
    originals = {name: getattr(scalar, name) for name in counted}

    def counting(name: str) -> Callable:
        def wrapper(*args, **kwargs):
            counted[name] += 1
            return originals[name](*args, **kwargs)
        return wrapper

    for name in counted:
        setattr(scalar, name, counting(name))
    try:
        fit(CalibrationData(train, units=units), field=50e-6)
    finally:
        for name, original in originals.items():
            setattr(scalar, name, original)
    return (counted['ellipsoid_start'],
            counted['scalar_linear_residual'] + counted['scalar_linear_normal'])


def main() -> None:
    """Print the table of every section 4 training set."""
    sys.path.insert(0, peers.ensure_peers())
    from mag_cal import Sensor

    from magcal_node.calibration import CalibrationData, fit

    print(f"{'data set':44s} {'N':>6s} {'quadric':>7s} {'evals':>5s} {'ours calls':>10s} "
          f"{'peer calls':>10s} {'ratio':>5s}")
    for name, spec in peers.datasets().items():
        raw, mask = spec['raw'], spec['train']
        train = raw[mask] if mask is not None else raw[1:]   # 24-shot: a leave-one-out fold
        units = spec['units']
        quadric, evaluations = _passes(train, units)
        ours = _calls(lambda: fit(CalibrationData(train, units=units), field=50e-6))
        peer_input, _ = peers._peer_input(train, units)
        peer = _calls(lambda: Sensor('+X+Y+Z').fit_ellipsoid(peer_input.copy()))
        print(f'{name:44s} {len(train):6d} {quadric:7d} {evaluations:5d} {ours:10d} '
              f'{peer:10d} {ours / peer:5.2f}')


if __name__ == '__main__':
    main()
