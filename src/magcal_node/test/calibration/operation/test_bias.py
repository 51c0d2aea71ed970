"""Fit in operation with a biased attitude: what the fit can see, and what only the budget can."""

from __future__ import annotations

import numpy as np

from magcal_node.calibration.operation.fit import fit_operation
from magcal_node.calibration.operation.sim import simulate_operation

BIAS = np.radians(0.3)


def _z(result, truth):
    expected = np.concatenate([truth.linear12, truth.coupling, [truth.delay_s]])
    return (result.parameters - expected) / result.std


def test_a_drifting_attitude_bias_is_found_and_widens_the_sigma():
    data, truth = simulate_operation(30000, rng_seed=3, attitude_bias_rad=BIAS,
                                     bias_period_s=60.0)
    result = fit_operation(data)
    assert 'correlated_residual' in result.warning_codes
    assert result.operation['correlation_ratio'] > 10.0
    # the 1-sigma from the blocks cover the truth; the white-noise bound would not
    assert np.all(np.abs(_z(result, truth)) < 4.0)
    assert np.all(result.std[:12] > 3.0 * result.crlb_std[:12])


def test_independent_errors_are_not_called_correlated():
    data, truth = simulate_operation(30000, rng_seed=3)
    result = fit_operation(data)
    assert 'correlated_residual' not in result.warning_codes
    assert abs(result.operation['correlation_ratio'] - 1.0) < 0.3
    assert np.all(result.std / result.crlb_std < 1.1)


def test_a_constant_bias_turns_the_mounting_and_only_the_budget_can_say_so():
    data, truth = simulate_operation(30000, rng_seed=3, attitude_bias_rad=BIAS)
    blind = fit_operation(data, blocks=0)
    # invisible in the residual: the fit takes the bias for the mounting
    assert 'correlated_residual' not in blind.warning_codes
    assert blind.residual_rms < 1.05 * blind.noise_floor
    assert np.max(np.abs(_z(blind, truth)[:9])) > 50.0
    # the simulator's constant bias is body-frame: so stated, it is the budget's
    data.attitude_bias_std_rad, data.attitude_bias_frame = BIAS, 'body'
    told = fit_operation(data, blocks=0)
    assert np.all(np.abs(_z(told, truth)) < 4.0)
    assert np.array_equal(told.parameters, blind.parameters)
    # the matrix's sigma widen (those a small rotation moves: here all but M_zz, the body z
    # row's own sensor axis); the offsets, couplings and delay keep theirs
    assert np.all(told.std[:9] >= blind.std[:9])
    assert np.count_nonzero(told.std[:9] > 10 * blind.std[:9]) == 8
    assert np.array_equal(told.std[9:], blind.std[9:])
    assert np.array_equal(told.crlb_std, blind.crlb_std)


def test_an_overstated_attitude_std_is_named():
    data, _ = simulate_operation(6000, rng_seed=12, attitude_std_rad=0.002)
    data.attitude_std_rad = 0.02
    result = fit_operation(data, blocks=0)
    assert 'reference_std_exceeds_residual' in result.warning_codes
    right = fit_operation(simulate_operation(6000, rng_seed=12, attitude_std_rad=0.002)[0],
                          blocks=0)
    assert 'reference_std_exceeds_residual' not in right.warning_codes


def test_an_understated_attitude_std_is_taken_from_the_residual():
    data, truth = simulate_operation(20000, rng_seed=13, attitude_std_rad=0.003)
    data.attitude_std_rad = 0.0005
    result = fit_operation(data, blocks=0)
    assert 'attitude_std_estimated' in result.warning_codes
    assert abs(result.operation['attitude_share_T']
               / (0.003 * np.sqrt(2.0 / 3.0) * np.linalg.norm(data.field_world[0])) - 1) < 0.1
    assert np.all(np.abs(_z(result, truth)) < 4.0)
    kept = fit_operation(data, blocks=0, estimate_attitude_std=False)
    assert 'attitude_std_estimated' not in kept.warning_codes
