"""The counting shortcuts of robust.py decide exactly as the MAD and median they stand for."""

import numpy as np
import pytest

from magcal_node.calibration.numerics.robust import (inside_cut, MAD_TO_STD, median, REJECT_K,
                                                     rejection_cut, robust_scale_abs)


def _exact(a, factor, floor):
    """Return the judgement inside_cut stands for: every value within the cut of the MAD."""
    return bool(a.max() <= factor * max(robust_scale_abs(a.copy()), floor))


@pytest.mark.parametrize('n', [1, 2, 3, 24, 25, 200, 1001])
def test_inside_cut_agrees_with_the_mad_wherever_it_decides(n):
    """Clean, outlying and tied residuals: every decision it makes is the MAD's."""
    rng = np.random.default_rng(n)
    decided = 0
    for trial in range(300):
        a = np.abs(rng.standard_normal(n))
        if trial % 3 == 1:
            a[rng.integers(n)] += rng.uniform(0.0, 20.0)      # an outlier, maybe past the cut
        if trial % 5 == 2:
            a = np.round(a, 1)                                # ties
        factor = [REJECT_K, rejection_cut(n), 2.0][trial % 3]
        floor = [0.0, 1e-12, 0.5 * float(a.max())][trial % 4 % 3]
        verdict = inside_cut(a, factor, floor)
        if verdict is not None:
            decided += 1
            assert verdict == _exact(a, factor, floor), (n, trial)
    if n >= 24:
        assert decided >= 250                                 # it decides almost always


def test_inside_cut_at_the_threshold_is_left_to_the_mad():
    """Residuals whose largest sits exactly at the cut are not decided by counting."""
    a = np.full(11, 1.0)
    a[-1] = REJECT_K * MAD_TO_STD * 1.0
    assert inside_cut(a, REJECT_K, 0.0) is None
    assert _exact(a, REJECT_K, 0.0)


def test_inside_cut_leaves_non_finite_and_empty_residuals_to_the_mad():
    """NaN, infinity and no residuals are not decided (the caller's exact path handles them)."""
    assert inside_cut(np.array([1.0, np.nan, 2.0]), REJECT_K, 0.0) is None
    assert inside_cut(np.array([1.0, np.inf]), REJECT_K, 0.0) is None
    assert inside_cut(np.array([]), REJECT_K, 0.0) is None


@pytest.mark.parametrize('n', [1, 2, 7, 48, 201])
def test_median_is_numpys(n):
    """The partition median equals np.median bit for bit (odd and even sizes)."""
    rng = np.random.default_rng(7 + n)
    values = rng.standard_normal(n) * 10.0 ** rng.integers(-9, 9)
    kept = values.copy()
    assert median(values) == float(np.median(values))
    np.testing.assert_array_equal(values, kept)               # the input is not reordered
    assert median(values.copy(), overwrite=True) == float(np.median(values))


def test_a_noise_floor_is_computed_only_when_it_can_bind():
    """A noise floor gives the maximum with its value, computed only below its bound."""
    from magcal_node.calibration.numerics.solver import NoiseFloor

    calls = []

    def compute():
        calls.append(1)
        return 2.0

    floor = NoiseFloor(compute, upper=3.0)
    assert floor.max(5.0) == 5.0 and floor.max_over(4.0, 1.0) == 4.0
    assert not floor.covers(7.0, 2.0)
    assert calls == []                                        # above the bound: not needed
    assert floor.max(1.0) == 2.0 and floor.max(2.5) == 2.5
    assert floor.max_over(0.5, 2.0) == 1.0 and floor.covers(4.0, 2.0)
    assert calls == [1]                                       # computed once
    known = NoiseFloor.known(1e-17)
    assert known.max(0.0) == 1e-17 and known.max(1e-9) == 1e-9
