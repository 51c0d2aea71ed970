"""Fit in operation with the reference's correlated errors estimated as nuisance parameters.

A flight's field model lacks the site's crustal field (a constant world-frame error) and its
AHRS has a slow bias (a Gauss-Markov process, world frame): the simulation draws both from
the priors it states in the data, so a Bayesian estimator's 1-sigma are at their bound and
cover the truth. Seeded Monte Carlo.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from magcal_node.calibration.errors import InputDataError
from magcal_node.calibration.operation.fit import fit_operation
from magcal_node.calibration.operation.sim import simulate_operation

#: A drone-like flight: 60 s at 100 Hz, a MEMS compass's noise, an AHRS's white noise and
#: slow bias (tilt 0.1 deg, heading 0.2 deg rms, 30 s), a crustal field of 150 nT rms.
FLIGHT = dict(n=6000, rate_hz=100.0, noise_std=100e-9, attitude_std_rad=math.radians(0.04),
              field_error_std_T=150e-9, gauss_markov_bias_rad=np.radians([0.1, 0.1, 0.2]),
              gauss_markov_time_s=30.0)
SEEDS = range(8)


def _truth(truth) -> np.ndarray:
    return np.concatenate([truth.linear12, truth.coupling, [truth.delay_s]])


@pytest.fixture(scope='module')
def flights():
    """Return (data, truth) of each seed's flight."""
    return [simulate_operation(rng_seed=seed, **FLIGHT) for seed in SEEDS]


def test_the_16_terms_lie_within_4_sigma_with_their_sigma_at_the_bound(flights):
    z = []
    for data, truth in flights:
        result = fit_operation(data)
        assert result.success, result.message
        # the nuisance model leaves residuals that are independent in time
        assert 'correlated_residual' not in result.warning_codes
        assert result.operation['correlation_ratio'] < 1.5
        assert np.all(np.abs(result.std / result.crlb_std - 1.0) < 0.5)
        z.append((result.parameters - _truth(truth)) / result.std)
    z = np.array(z)
    assert np.all(np.abs(z) < 4.0), np.round(z, 1)
    # an efficient estimator's scatter is its sigma: the pooled rms of the z scores near 1
    assert 0.75 < math.sqrt(float(np.mean(z ** 2))) < 1.25


def test_without_the_nuisance_model_the_same_flights_miss_the_bound(flights):
    worst_z, worst_ratio = 0.0, 0.0
    for data, truth in flights[:3]:
        # the attitude error stated whole (white and bias), the field model's white
        told = dict(vars(data))
        told['attitude_std_rad'] = math.radians(math.sqrt(
            (3 * 0.04 ** 2 + 0.1 ** 2 + 0.1 ** 2 + 0.2 ** 2) / 3))
        result = fit_operation(type(data)(**told), estimate_reference_errors=False)
        assert 'correlated_residual' in result.warning_codes
        worst_z = max(worst_z, float(np.max(np.abs(
            (result.parameters - _truth(truth)) / result.std))))
        worst_ratio = max(worst_ratio, float(np.max(result.std / result.crlb_std)))
    # the white weights' bound is far below what the data determine, and the blocks'
    # widened sigma still miss the truth by more than 4 of them
    assert worst_ratio > 10.0 and worst_z > 4.0


def test_the_field_error_along_the_field_is_only_bounded_by_its_prior(flights):
    data, _ = flights[0]
    narrow = fit_operation(data, blocks=0)
    data_wide = type(data)(**{**vars(data), 'field_model_std_T': 2 * data.field_model_std_T})
    wide = fit_operation(data_wide, blocks=0)
    # the gains scale with the field model's modulus: their sigma double with the prior
    diagonal = [0, 4, 8]
    ratio = wide.std[diagonal] / narrow.std[diagonal]
    assert np.all((ratio > 1.7) & (ratio < 2.1)), ratio
    # the field error across the field turns the reference with the attitudes: the data
    # determine it, and the offsets hardly depend on the prior
    assert np.all(wide.std[9:12] < 1.2 * narrow.std[9:12])
    along = narrow.operation['field_model_error_along_std_T']
    across = narrow.operation['field_model_error_across_std_T']
    assert along > 0.9 * data.field_model_std_T and across < 0.5 * data.field_model_std_T


def test_a_constant_world_frame_bias_is_one_knot_and_estimated():
    data, truth = simulate_operation(rng_seed=21, **{**FLIGHT, 'gauss_markov_time_s': 1e6,
                                                     'field_error_std_T': 0.0})
    data.attitude_bias_time_s = math.inf
    result = fit_operation(data)
    assert result.operation['attitude_bias_knots'] == 1
    assert np.all(np.abs((result.parameters - _truth(truth)) / result.std) < 4.0)
    assert np.all(np.abs(result.std / result.crlb_std - 1.0) < 0.5)


def test_an_overstated_white_attitude_error_is_named_and_the_residual_s_taken(flights):
    data, truth = flights[1]
    told = type(data)(**{**vars(data), 'attitude_std_rad': math.radians(0.3)})
    result = fit_operation(told)
    assert result.success and 'reference_std_exceeds_residual' in result.warning_codes
    # the white share the fit took is the residual's (0.04 deg and what the knots miss),
    # not the 0.3 deg stated, and the 16 terms stay at their bound
    white = result.operation['attitude_share_T'] / (
        np.linalg.norm(data.field_world[0]) * math.sqrt(2.0 / 3.0))
    assert math.radians(0.03) < white < math.radians(0.08)
    assert np.all(np.abs((result.parameters - _truth(truth)) / result.std) < 4.0)
    assert np.all(np.abs(result.std / result.crlb_std - 1.0) < 0.5)


@pytest.mark.parametrize('field, value, words', [
    ('attitude_bias_std_rad', [0.1, 0.2], 'one or three finite numbers'),
    ('attitude_bias_std_rad', -0.1, 'one or three finite numbers'),
    ('attitude_bias_time_s', 0.0, 'attitude_bias_time_s must be positive'),
    ('attitude_bias_frame', 'sensor', "attitude_bias_frame must be 'world' or 'body'"),
])
def test_a_bad_bias_statement_is_one_error(field, value, words):
    data, _ = simulate_operation(2000, rng_seed=1)
    setattr(data, field, value)
    with pytest.raises(InputDataError, match=words):
        fit_operation(data)
