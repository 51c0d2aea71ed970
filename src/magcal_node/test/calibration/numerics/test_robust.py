"""The robust weighting (calibration/numerics/robust.py): scale, Huber weights, balance."""

from __future__ import annotations

import numpy as np
import pytest

from magcal_node.calibration.numerics.robust import (BALANCE_CAP, balance_weights, CELL_BLOCK,
                                                     coverage, direction_cells, HUBER_K,
                                                     huber_weights, MAD_TO_STD, REJECT_K,
                                                     robust_scale)

#: Asymptotic variance of the MAD-based scale of Gaussian data, in sigma^2 / n (37 % efficiency).
MAD_VARIANCE = 1.3605


def test_robust_scale_of_a_gaussian_sample_is_its_sigma_within_sampling_error():
    rng = np.random.default_rng(17)
    n, sigma = 20_000, 3.0e-9
    scale = robust_scale(sigma * rng.standard_normal(n))
    standard_error = sigma * np.sqrt(MAD_VARIANCE / n)
    assert abs(scale - sigma) < 4.0 * standard_error


def test_robust_scale_is_unbiased_and_as_noisy_as_theory_over_many_samples():
    rng = np.random.default_rng(29)
    n = 401
    scales = np.array([robust_scale(rng.standard_normal(n)) for _ in range(2000)])
    # The mean sits at 1 within its own error; the spread is the MAD's asymptotic one.
    assert abs(scales.mean() - 1.0) < 4.0 * scales.std() / np.sqrt(scales.size)
    assert scales.std() == pytest.approx(np.sqrt(MAD_VARIANCE / n), rel=0.1)


def test_robust_scale_ignores_a_tenth_of_gross_outliers():
    rng = np.random.default_rng(5)
    z = rng.standard_normal(10_000)
    z[::10] = 1e3 * rng.standard_normal(1000)
    # The standard deviation is ruined (~300); the robust scale moves by the contamination's
    # effect on the median only (~1.13 for 10 %), not by the outliers' size.
    assert np.std(z) > 100.0
    assert 1.0 < robust_scale(z) < 1.25


def test_robust_scale_is_the_median_absolute_value_for_odd_and_even_sizes():
    assert robust_scale(np.array([1.0, -2.0, 3.0])) == pytest.approx(2.0 * MAD_TO_STD)
    assert robust_scale(np.array([1.0, -2.0, 3.0, -4.0])) == pytest.approx(2.5 * MAD_TO_STD)
    assert robust_scale(np.array([-7.0])) == pytest.approx(7.0 * MAD_TO_STD)
    assert robust_scale(np.array([])) == 0.0


def test_robust_scale_leaves_its_input_unchanged():
    z = np.array([[5.0, -1.0], [3.0, -4.0], [2.0, 0.5]])
    before = z.copy()
    robust_scale(z)
    assert np.array_equal(z, before)


def test_huber_weights_one_inside_huber_decaying_beyond_zero_past_the_cut():
    scale = 2.0
    z = scale * np.array([0.0, 1.0, -HUBER_K, 3.0, -4.0, REJECT_K, 5.001, -6.0, 1e6])
    w = huber_weights(z, scale)
    expected = [1.0, 1.0, 1.0, HUBER_K / 3.0, HUBER_K / 4.0, HUBER_K / REJECT_K, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(w, expected, rtol=1e-15, atol=0)


def test_huber_weights_are_symmetric_and_never_increase_with_the_residual():
    a = np.linspace(0.0, 8.0, 801)
    w = huber_weights(a, 1.0)
    np.testing.assert_array_equal(w, huber_weights(-a, 1.0))
    assert np.all(np.diff(w) <= 0.0)
    # Below the cut the weighted residual w |z| is capped at HUBER_K (Huber's psi).
    inside = a <= REJECT_K
    assert np.max(w[inside] * a[inside]) == pytest.approx(HUBER_K)


@pytest.mark.parametrize('scale', [0.0, -1.0, float('nan')])
def test_huber_weights_without_a_usable_scale_are_all_one(scale):
    z = np.array([0.0, 10.0, -1e9])
    np.testing.assert_array_equal(huber_weights(z, scale), np.ones(3))


def test_direction_cells_have_equal_area(fibonacci):
    # Uniform directions fill the 48 cells equally (within the lattice's granularity).
    counts = np.bincount(direction_cells(fibonacci(48_000)), minlength=48)
    assert counts.size == 48
    np.testing.assert_allclose(counts, 1000, rtol=0.01)


def test_direction_cells_do_not_depend_on_the_field_size_or_the_block_split(fibonacci):
    d = fibonacci(CELL_BLOCK + 1000)
    cells = direction_cells(d)
    np.testing.assert_array_equal(cells, direction_cells(50e-6 * d))
    np.testing.assert_array_equal(cells[-1000:], direction_cells(d[-1000:]))


def test_coverage_counts_the_occupied_cells(fibonacci):
    d = fibonacci(4800)
    assert coverage(d) == 1.0
    assert coverage(d[d[:, 2] > 0]) == 0.5          # one hemisphere: 3 of 6 bands
    assert coverage(np.array([[0.0, 0.0, 1.0]] * 10)) == 1.0 / 48.0
    assert coverage(np.empty((0, 3))) == 0.0


def test_balance_weights_are_one_on_well_spread_data(fibonacci):
    np.testing.assert_array_equal(balance_weights(fibonacci(960)), np.ones(960))


def test_balance_weights_cap_a_densely_sampled_direction(fibonacci):
    spread = fibonacci(960)                      # 20 per cell
    dense = np.tile([[0.6, 0.0, 0.8]], (500, 1))  # one cell, 25x the others
    d = np.vstack([spread, dense])
    w = balance_weights(d)
    cells = direction_cells(d)
    dense_cell = cells[-1]
    counts = np.bincount(cells, minlength=48)
    cap = BALANCE_CAP * np.median(counts[counts > 0])
    # The dense cell's total weight is the cap; every other sample keeps weight one.
    assert np.sum(w[cells == dense_cell]) == pytest.approx(cap)
    np.testing.assert_array_equal(w[cells != dense_cell], 1.0)
