"""The correction of a fit in operation: its interference terms applied, their covariance carried.

The field is checked against the model written out (``M (raw - b - c u(t - tau))``) and
against ``CalibrationResult.calibrate(regressors=)``; the covariance against seeded Monte
Carlo runs that draw every parameter (the coefficients and the delay too), the readings'
noise and, for a missing channel, its value about the reference value; the channel's
values against :mod:`magcal_node.deploy.regressors`' rules.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.testing import assert_allclose
import pytest

from magcal_node.calibration.models.frames import polar_split
from magcal_node.deploy.correction import correct_stream, Correction, CorrectionError, \
    LatestTemperatures
from magcal_node.deploy.regressors import (field_value, LatestRegressors, parse_source,
                                           regressor_values, RegressorSourceError)

DRAWS = 20000
SIGMA_T2 = 4e-18


def _rotations(matrices: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(matrices)
    return u @ vt


def _sample_cov(y: np.ndarray) -> np.ndarray:
    d = y - y.mean(axis=0)
    return d.T @ d / (len(y) - 1)


def assert_cov_close(predicted: np.ndarray, sampled: np.ndarray, rtol: float = 0.1):
    """Each variance within rtol, and the whole matrix within rtol of its largest variance."""
    assert_allclose(np.diag(predicted), np.diag(sampled), rtol=rtol)
    assert np.max(np.abs(predicted - sampled)) <= rtol * np.max(np.diag(sampled))


def current_samples():
    """Return a battery current at 10 Hz [s], [A], swinging between 2 and 38 A."""
    t = 100.0 + 0.1 * np.arange(200)
    return t, 20.0 + 18.0 * np.sin(0.7 * (t - 100.0))


def written_out(params, raw, u, frame):
    """Return y of each parameter draw (rows of ``params``): ``M (raw - b - c u)``.

    ``u`` (draws,) the channel at each draw's delay; in the sensor frame y = R^T of that
    draw's polar split times the field.
    """
    matrices = params[:, :9].reshape(-1, 3, 3)
    shifted = raw - params[:, 9:12] - params[:, 12:15] * u[:, None]
    out = np.einsum('nab,nb->na', matrices, shifted)
    if frame == 'sensor':
        out = np.einsum('nba,nb->na', _rotations(matrices), out)
    return out


@pytest.mark.parametrize('frame', ['sensor', 'reference'])
def test_the_field_is_the_model_with_the_stray_field_subtracted(
        interference_calibration, frame):
    result = interference_calibration
    (term,) = result.interference
    raw = np.array([[31e-6, -22e-6, 29e-6], [-12e-6, 40e-6, 3e-6]])
    u = np.array([[25.0], [3.5]])
    got = Correction(result, frame).correct(raw, regressors=u).field
    field = (raw - result.offset - u * term.coefficient) @ np.asarray(result.matrix).T
    if frame == 'sensor':
        field = field @ polar_split(result.matrix).rotation
    assert_allclose(got, field, rtol=0, atol=1e-18)
    library = result.calibrate(raw, regressors=u)
    if frame == 'sensor':
        library = library @ polar_split(result.matrix).rotation
    assert_allclose(got, library, rtol=0, atol=1e-18)
    # The stray field matters: without it the answer is microteslas off.
    without = Correction(result, frame).correct(raw, regressors=[[0.0], [0.0]]).field
    assert np.min(np.linalg.norm(without - got, axis=1)) > 1e-6


@pytest.mark.parametrize('frame', ['sensor', 'reference'])
def test_covariance_matches_a_monte_carlo_of_every_parameter_the_delay_and_the_noise(
        interference_calibration, frame):
    result = interference_calibration
    (term,) = result.interference
    time, current = current_samples()
    stamp = 105.0 + term.delay_s + 0.05   # t - tau halfway between two current samples
    value, slope = regressor_values(time, current, [stamp - term.delay_s], 1.0)
    raw = np.array([[31e-6, -22e-6, 29e-6]])
    sigma = np.diag([4.0, 9.0, 1.0]) * 1e-18
    got = Correction(result, frame).correct(raw, sigma, regressors=value[:, None],
                                            regressor_slopes=slope[:, None])
    rng = np.random.default_rng(29)
    draws = rng.multivariate_normal(result.parameters, result.covariance, size=DRAWS)
    noisy = rng.multivariate_normal(raw[0], sigma, size=DRAWS)
    u = np.interp(stamp - draws[:, 15], time, current)
    assert_cov_close(got.covariance[0], _sample_cov(written_out(draws, noisy, u, frame)))
    # The delay's share is there: with the channel's rate set to 0 the covariance is less.
    still = Correction(result, frame).correct(raw, sigma, regressors=value[:, None])
    assert np.trace(got.covariance[0]) > 1.2 * np.trace(still.covariance[0])


def test_a_missing_channel_takes_the_reference_value_and_its_spread(interference_calibration):
    result = interference_calibration
    (term,) = result.interference
    raw = np.array([[31e-6, -22e-6, 29e-6]])
    correction = Correction(result, 'reference')
    missing = correction.correct(raw, regressors=[[np.nan]])
    assert missing.regressor_substituted.tolist() == [[True]]
    assert_allclose(missing.field, correction.correct(raw, regressors=[[12.0]]).field,
                    rtol=0, atol=0)
    assert_allclose(correction.correct(raw).field, missing.field, rtol=0, atol=0)
    assert_allclose(result.calibrate(raw, regressors=[[np.nan]]), missing.field, rtol=0,
                    atol=1e-18)
    rng = np.random.default_rng(31)
    draws = rng.multivariate_normal(result.parameters, result.covariance, size=DRAWS)
    u = term.reference_value + term.value_std * rng.normal(size=DRAWS)
    sampled = _sample_cov(written_out(draws, raw[0], u, 'reference'))
    assert_cov_close(missing.covariance[0], sampled)
    fresh = correction.correct(raw, regressors=[[12.0]])
    assert np.trace(missing.covariance[0]) > 10.0 * np.trace(fresh.covariance[0])


def test_a_term_without_parameters_is_refused(interference_calibration):
    result = interference_calibration
    names = list(result.parameter_names)
    names[12] = 'c_other_x'
    with pytest.raises(CorrectionError, match="term 'battery_state_current' has no para"):
        Correction(dataclasses.replace(result, parameter_names=names))
    with pytest.raises(CorrectionError, match=r'regressors must have shape \(2, 1\)'):
        Correction(result).correct(np.zeros((2, 3)), regressors=np.zeros((3, 1)))


def test_a_fit_in_operation_measures_the_mounting(interference_calibration):
    result = interference_calibration
    reference = Correction(result, 'reference')
    assert reference.frame_id == 'base_link'


def test_channel_values_interpolate_hold_and_go_stale():
    t = np.array([10.0, 10.1, 10.2, 12.0])
    u = np.array([1.0, 3.0, 2.0, 8.0])
    at = [9.9, 10.05, 10.2, 10.7, 11.4, 12.0, 12.5, 13.1]
    value, slope = regressor_values(t, u, at, timeout_s=1.0)
    # before the first sample: missing; between two: linear; after the last: held until stale
    expected = [np.nan, 2.0, 2.0, 2.0 + 0.5 * 6.0 / 1.8 * 1.0, np.nan, 8.0, 8.0, np.nan]
    assert_allclose(value, expected, rtol=1e-12, equal_nan=True)
    assert_allclose(slope, [np.nan, 20.0, 6.0 / 1.8, 6.0 / 1.8, np.nan, 0.0, 0.0, np.nan],
                    rtol=1e-12, equal_nan=True)
    assert np.isnan(regressor_values([], [], [1.0], 1.0)[0]).all()


def test_the_buffer_sorts_trims_and_ages():
    buffer = LatestRegressors(['a'], delays_s=[0.2], timeout_s=0.5)
    for stamp in (1.0, 0.5, 1.5, 2.0):     # one out of order
        buffer.update('a', stamp, stamp * 10.0)
    buffer.update('a', float('nan'), 3.0)
    t, u = buffer.samples('a')
    assert t.tolist() == [0.5, 1.0, 1.5, 2.0] and u.tolist() == [5.0, 10.0, 15.0, 20.0]
    assert buffer.age_s('a', 2.3) == pytest.approx(0.3) and buffer.age_s('a', 0.1) is None
    values, _ = buffer.values([1.45, 2.9], ['a', 'b'], [0.2, 0.0])
    assert_allclose(values, [[12.5, np.nan], [np.nan, np.nan]], equal_nan=True)
    for stamp in np.arange(3.0, 100.0, 0.1):
        buffer.update('a', stamp, 1.0)
    t, _ = buffer.samples('a')
    assert t[0] >= t[-1] - 2.0 * buffer.horizon_s and t[-1] == pytest.approx(99.9)


def test_a_stream_batch_takes_each_channel_at_stamp_minus_tau(interference_calibration):
    result = interference_calibration
    (term,) = result.interference
    correction = Correction(result, 'sensor')
    time, current = current_samples()
    buffer = LatestRegressors([term.name], [term.delay_s], timeout_s=0.5)
    for s, c in zip(time[:100], current[:100]):
        buffer.update(term.name, s, c)
    # the third wants 10 ms after the last sample (held), the last 1.05 s after it (stale)
    stamps = np.array([103.33, 107.0, 109.96, 111.0])
    rng = np.random.default_rng(3)
    raw = rng.uniform(-40e-6, 40e-6, (4, 3))
    covariance = np.broadcast_to(np.eye(3) * SIGMA_T2, (4, 3, 3))
    out, _ = correct_stream(correction, raw, covariance, stamps, LatestTemperatures(), buffer)
    value, slope = regressor_values(time[:100], current[:100], stamps - term.delay_s, 0.5)
    one = correction.correct(raw, covariance, regressors=value[:, None],
                             regressor_slopes=slope[:, None])
    assert_allclose(out.field, one.field, rtol=0, atol=0)
    assert_allclose(out.covariance, one.covariance, rtol=0, atol=0)
    assert out.regressor_substituted[:, 0].tolist() == [False, False, False, True]
    assert_allclose(value[:2], np.interp(stamps[:2] - term.delay_s, time, current),
                    rtol=1e-12)
    assert value[2] == current[99] and slope[2] == 0.0


def test_sources_and_fields():
    assert parse_source('/battery_state') == ('/battery_state', 'current')
    assert parse_source('/esc/status:motors[2].current') == ('/esc/status',
                                                             'motors[2].current')
    for bad in ('battery_status.current_a', '/a b', '/x:1abc'):
        with pytest.raises(RegressorSourceError):
            parse_source(bad)

    @dataclasses.dataclass
    class Motor:
        current: float

    @dataclasses.dataclass
    class Status:
        motors: list
        name: str = 'esc'

    msg = Status([Motor(1.0), Motor(2.5), Motor(4.0)])
    assert field_value(msg, 'motors[1].current') == 2.5
    for field, fragment in (('motors[5].current', 'out of range'), ('speed', 'no field'),
                            ('name', 'is no number')):
        with pytest.raises(RegressorSourceError, match=fragment):
            field_value(msg, field)


def test_an_orsted_model_takes_the_stray_field_out_of_the_raw_reading(
        orsted_calibration, interference_calibration):
    (term,) = interference_calibration.interference
    base = orsted_calibration
    p = len(base.parameter_names)
    cov = np.zeros((p + 4, p + 4))
    cov[:p, :p] = base.covariance
    cov[p:, p:] = interference_calibration.covariance[12:, 12:]
    result = dataclasses.replace(
        base, parameter_names=list(base.parameter_names)
        + interference_calibration.parameter_names[12:],
        parameters=np.concatenate([base.parameters, interference_calibration.parameters[12:]]),
        covariance=cov, interference=[term])
    raw = np.array([[20e-6, -35e-6, 30e-6], [-40e-6, 10e-6, 25e-6]])
    time, t_s, t_a = np.array([4000.0, 9000.0]), np.array([31.0, 5.0]), np.array([40.0, 12.0])
    u = np.array([[22.0], [np.nan]])
    correction = Correction(result, 'sensor')
    got = correction.correct(raw, time_s=time, temperature_sensor_C=t_s,
                             temperature_electronics_C=t_a, regressors=u)
    rotation = polar_split(result.matrix).rotation
    want = result.calibrate(raw, time, t_s, t_a, regressors=u) @ rotation
    assert_allclose(got.field, want, rtol=0, atol=1e-18)
    # the term's own covariance adds to the model's: more than without the term
    alone = Correction(base, 'sensor').correct(
        raw - np.where(np.isnan(u), term.reference_value, u) * term.coefficient, time_s=time,
        temperature_sensor_C=t_s, temperature_electronics_C=t_a)
    assert_allclose(alone.field, got.field, rtol=0, atol=1e-18)
    assert np.all(np.trace(got.covariance, axis1=1, axis2=2)
                  > np.trace(alone.covariance, axis1=1, axis2=2))


def test_the_estimators_fit_through_its_file_corrects_as_the_library(tmp_path):
    from magcal_node.calibration import load_calibration, save_calibration
    from magcal_node.calibration.operation.fit import fit_operation
    from magcal_node.calibration.operation.sim import simulate_operation

    data, _ = simulate_operation(3000, rate_hz=50.0, rng_seed=5, noise_std=100e-9,
                                 attitude_std_rad=0.003, mounting_name='YAW_135')
    path = tmp_path / 'cal.yaml'
    save_calibration(path, fit_operation(data))
    result = load_calibration(path)
    (term,) = result.interference
    (channel,) = data.regressors
    value, slope = regressor_values(channel.time, channel.value, data.time - term.delay_s, 1.0)
    for frame in ('sensor', 'reference'):
        got = Correction(result, frame).correct(data.raw, regressors=value[:, None],
                                                regressor_slopes=slope[:, None])
        want = result.calibrate(data.raw, regressors=value[:, None])
        if frame == 'sensor':
            want = want @ polar_split(result.matrix).rotation
        assert_allclose(got.field, want, rtol=0, atol=1e-18)
        assert np.all(np.isfinite(got.covariance))
