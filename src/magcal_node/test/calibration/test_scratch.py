"""Scratch kept between fits: reused memory, per thread, never a result's array.

The fit's large temporaries come from :mod:`magcal_node.calibration.scratch` so that the next
fit writes into the pages the last one used (issue 30). These tests hold what that must not
change: a fit in a warm pool gives the values of a fit in a fresh one, a later fit leaves an
earlier result's arrays as they were, threads do not share scratch, and the memory kept is
bounded.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np

from magcal_node.calibration import CalibrationData, fit
from magcal_node.calibration import scratch as pool

FIELD = 50e-6


def _raw(n: int, seed: int) -> np.ndarray:
    """Return n readings [T] of random directions at 50 uT, offset and scaled, 1 nT noise."""
    rng = np.random.default_rng(seed)
    dirs = rng.standard_normal((n, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    matrix = np.array([[1.02, 0.01, -0.004], [0.0, 0.985, 0.012], [0.0, 0.0, 1.007]])
    raw = np.linalg.solve(matrix, (FIELD * dirs).T).T + np.array([3e-7, -2e-7, 1e-7])
    return raw + 1e-9 * rng.standard_normal((n, 3))


def _arrays(result) -> dict[str, np.ndarray]:
    return {f.name: np.array(getattr(result, f.name), copy=True)
            for f in dataclasses.fields(result)
            if isinstance(getattr(result, f.name), np.ndarray)}


def _fresh_pool() -> None:
    pool._LOCAL.pool = {}


def test_scratch_reuses_the_memory_of_the_same_name():
    _fresh_pool()
    first = pool.scratch('test a', (9, 5000))
    again = pool.scratch('test a', (9, 4000))      # smaller: the same memory
    other = pool.scratch('test b', (9, 4000))
    assert np.shares_memory(first, again)
    assert not np.shares_memory(first, other)
    assert again.shape == (9, 4000) and again.flags.c_contiguous
    larger = pool.scratch('test a', (9, 6000))     # larger: fresh, and kept from now on
    assert not np.shares_memory(first, larger)
    assert np.shares_memory(larger, pool.scratch('test a', (9, 6000)))


def test_small_scratch_is_made_afresh_and_not_kept():
    _fresh_pool()
    n = pool.KEEP_MIN // 8 - 1
    small = pool.scratch('test small', (n,))
    assert small.shape == (n,)
    assert pool.kept_bytes() == 0
    assert not np.shares_memory(small, pool.scratch('test small', (n,)))


def test_scratch_like_keeps_the_layout_of_a_transposed_array():
    _fresh_pool()
    jac = np.empty((9, 3000)).T                    # (3000, 9), as the scalar fit holds J
    out = pool.scratch_like('test t', jac)
    assert out.shape == jac.shape and out.strides == jac.strides
    assert np.shares_memory(out, pool.scratch_like('test t', jac))
    strided = np.empty((3000, 18))[:, ::2]
    assert pool.scratch_like('test s', strided).shape == strided.shape


def test_scratch_beyond_the_limit_is_not_kept():
    _fresh_pool()
    n = pool.KEEP_MAX // 8 + 1
    big = pool.scratch('test big', (n,))
    assert big.size == n
    assert pool.kept_bytes() == 0
    assert not np.shares_memory(big, pool.scratch('test big', (n,)))


def test_a_fit_in_a_warm_pool_equals_a_fit_in_a_fresh_one():
    raw = _raw(3000, 1)
    _fresh_pool()
    cold = fit(CalibrationData(raw), field=FIELD)
    for n, seed in ((5000, 2), (40, 3), (3000, 4)):  # larger, smaller and equal fits between
        fit(CalibrationData(_raw(n, seed)), field=FIELD)
    assert pool.kept_bytes() > 0
    warm = fit(CalibrationData(raw), field=FIELD)
    for name, value in _arrays(cold).items():
        np.testing.assert_array_equal(getattr(warm, name), value, err_msg=name)
    assert (warm.residual_rms, warm.sigma_eq2, warm.iterations) == (
        cold.residual_rms, cold.sigma_eq2, cold.iterations)


def test_a_later_fit_leaves_an_earlier_result_as_it_was():
    first = fit(CalibrationData(_raw(2000, 5)), field=FIELD)
    before = _arrays(first)
    fit(CalibrationData(_raw(2000, 6)), field=FIELD)  # same size: the same scratch
    for name, value in before.items():
        np.testing.assert_array_equal(getattr(first, name), value, err_msg=name)


def test_threads_fit_with_scratch_of_their_own():
    raws = [_raw(2500, 10 + k) for k in range(4)]
    alone = [fit(CalibrationData(raw), field=FIELD).parameters for raw in raws]
    together: list = [None] * len(raws)

    def work(k: int) -> None:
        for _ in range(3):
            together[k] = fit(CalibrationData(raws[k]), field=FIELD).parameters

    threads = [threading.Thread(target=work, args=(k,)) for k in range(len(raws))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(len(raws)):
        np.testing.assert_array_equal(together[k], alone[k])
