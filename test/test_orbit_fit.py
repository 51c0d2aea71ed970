"""The in-flight calibration on the orbit scenario's readings, without ROS (seeded).

The spacecraft of ``helmholtz_sim`` (the node's own pure model) makes the readings; the fits
of ``magcal_node.calibration.operation.orbit`` must recover the sensor config's truth: every
parameter within 4 sigma, sigma within 1.5 times its Cramér-Rao bound (the scalar fit's for
the Overhauser and fluxgate noise; the angles' for the spectrum of the error the scenario put
into the vector fit's reference), the scalar residual at the noise floor and the vector
residual at the model-error floor. A quarter of a day here (fast); the one-day session is
``test_orbit_session.py``.
"""

from __future__ import annotations

import dataclasses

from helmholtz_sim.orbit_scenario import build_spacecraft, defaults
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration.errors import InputDataError
from magcal_node.calibration.models.geometry import rotation_matrix_zyx
from magcal_node.calibration.models.orsted import ORSTED_NAMES
from magcal_node.calibration.operation.orbit import fit_orbit_window, OrbitData
from magcal_node.calibration.operation.windows import compare_windows, split_windows, trend
from magcal_node.sensor.model import calibration_truth

CHANNELS = ('mtq_x', 'mtq_y', 'mtq_z')


def readings(**overrides):
    """Return (spacecraft, its readings, their OrbitData) for the scenario ``overrides``."""
    craft = build_spacecraft(defaults(**overrides))
    r = craft.readings_between(0, craft.readings)
    data = OrbitData(r.time, r.raw, r.scalar, r.attitude, r.field_model, r.temperature_sensor,
                     r.temperature_electronics, r.current, CHANNELS)
    return craft, r, data


def truth_of(craft, reference_time_unix: float) -> np.ndarray:
    """Return every parameter's true value, b0 and S0 at ``reference_time_unix``."""
    truth = calibration_truth(craft.sensor)
    return np.concatenate([
        truth.parameters_at(ORSTED_NAMES, reference_time_unix - craft.start_unix_s),
        craft.craft.coupling.T.ravel(), craft.sensor.misalignment_rad])


def vector_error(craft, r) -> np.ndarray:
    """Return the error the scenario put into the vector fit's reference (N, 3) [T].

    The field model turned by the measured attitude, minus the true field turned by the true
    attitude, in the sensor's orthonormal frame: the model-error floor (crustal, external,
    camera noise).
    """
    model = Rotation.from_quat(r.attitude).inv().apply(r.field_model)
    true = Rotation.from_quat(r.attitude_true).inv().apply(r.field_true)
    return (model - true) @ rotation_matrix_zyx(craft.sensor.misalignment_rad).T


def scalar_noise(craft) -> float:
    """Return the scalar residual's noise floor [T]: fluxgate plus Overhauser."""
    s = craft.sensor
    return float(np.sqrt(s.noise_T ** 2 + s.quantization_T ** 2 / 12.0
                         + craft.craft.scalar_noise_T ** 2))


@pytest.mark.parametrize('seed', [1, 2])
def test_quarter_day_recovers_every_parameter_at_its_bound(seed):
    craft, r, data = readings(days=0.25, rng_seed=seed)
    fit = fit_orbit_window(data)
    assert fit.scalar.converged
    truth = truth_of(craft, fit.scalar.reference_time)
    z = (fit.values - truth) / fit.std
    assert np.all(np.abs(z) < 4.0), dict(zip(fit.names, np.round(z, 2)))
    error = vector_error(craft, r)
    bound = np.concatenate([fit.scalar.bound_std(scalar_noise(craft)),
                            fit.vector.bound_std(error)])
    ratio = fit.std / bound
    assert np.all(ratio < 1.5) and np.all(ratio > 0.5), dict(zip(fit.names, ratio.round(2)))
    noise = scalar_noise(craft)
    assert abs(fit.scalar.residual_rms_T / noise - 1.0) < 0.03
    floor = np.sqrt(np.mean(error ** 2, axis=0))
    assert np.all(np.abs(fit.vector.residual_rms_T / floor - 1.0) < 0.03)
    # what the floor is: a few nT of crustal and external field, not the 0.1 nT noise
    assert np.all(floor > 1.5e-9)


def test_without_the_coupling_columns_the_scalar_residual_is_far_above_the_noise():
    """The magnetorquers' stray field is what the interference columns take out."""
    from magcal_node.calibration.operation.orbit import fit_orbit_scalar

    craft, _, data = readings(days=0.1, rng_seed=3)
    bare = OrbitData(data.time, data.raw, data.scalar, data.attitude, data.field_model,
                     data.temperature_sensor, data.temperature_electronics,
                     np.zeros((len(data.time), 0)), ())
    with_terms = fit_orbit_scalar(data)
    without = fit_orbit_scalar(bare)
    assert with_terms.residual_rms_T < 1.05 * scalar_noise(craft)
    assert without.residual_rms_T > 5.0 * scalar_noise(craft)


def test_a_drift_injected_in_the_second_window_is_flagged_and_its_trend_recovered():
    """Two 6 h windows; from the second on the offset x drifts by 4 nT per 6 h more."""
    rate = 4e-9 / 21600.0
    craft, _, data = readings(days=0.5, rng_seed=4, drift_start_s=21600.0,
                              drift_offset_T_per_s=[rate, 0.0, 0.0])
    fits = [fit_orbit_window(data.take(slice(a, b)))
            for a, b in split_windows(data.time, 21600.0)]
    assert len(fits) == 2
    names = fits[0].names
    values = np.array([f.values for f in fits])
    std = np.array([f.std for f in fits])
    boundary = 0.5 * (fits[0].stop + fits[1].start)
    (v0, s0), (v1, s1) = fits[0].at_epoch(boundary), fits[1].at_epoch(boundary)
    flagged = {d.name for d in compare_windows(names, v0[None], s0[None], v1[None], s1[None])}
    # only the drift rate of x changed: the offset itself is continuous at the boundary
    assert flagged == {'bt_1'}
    j = names.index('bt_1')
    base = craft.sensor.offset_drift_T_per_s[0]
    assert abs(values[0, j] - base) < 4 * std[0, j]
    assert abs(values[1, j] - (base + rate)) < 4 * std[1, j]
    # the trend of b0_1 over the windows is the offset's mean drift between their mid times
    k = names.index('b0_1')
    mids = np.array([f.mid for f in fits])
    line = trend('b0_1', mids, values[:, k], std[:, k])
    t = mids - craft.start_unix_s
    true_b0 = (craft.sensor.offset_T[0] + base * t
               + rate * np.maximum(t - 21600.0, 0.0))
    expected = (true_b0[1] - true_b0[0]) / (mids[1] - mids[0])
    assert abs(line.slope - expected) < 4 * line.slope_std
    assert abs(line.slope - base) > 4 * line.slope_std     # the drift is seen in the trend


def test_the_in_operation_fit_finds_the_same_camera_angles_on_the_scalar_calibrated_field():
    """Issue 28's attitude-referenced fit (fit_operation) on B_s = P^-1 S^-1 (E - b - C I).

    Its full matrix ``M = R_m K`` against the same camera attitude and field model gives the
    mounting ``R_m = R^T`` (sensor to camera) and ``K`` ~ identity: the same angles as the
    orbit's three-angle vector fit, within that fit's (correlation-aware) sigma.
    """
    from magcal_node.calibration.operation.fit import fit_operation, OperationData

    craft, r, data = readings(days=0.25, rng_seed=5)
    fit = fit_orbit_window(data)
    calibrated = fit.scalar.calibrate(data)
    result = fit_operation(OperationData(calibrated, data.time, data.attitude,
                                         data.field_model, attitude_std_rad=3.0 * 4.85e-6,
                                         field_model_std_T=3.5e-9),
                           robust=False, estimate_delays=False, interference=False, blocks=0)
    assert result.success, result.message
    mounting = np.asarray(result.mounting['rotation'])
    angles = Rotation.from_matrix(mounting.T).as_euler('ZYX')[::-1]
    assert np.all(np.abs(angles - fit.vector.angles) < 4 * fit.vector.std)
    assert np.all(np.abs(angles - craft.sensor.misalignment_rad) < 4 * fit.vector.std)


@pytest.fixture(scope='module')
def short_window():
    """Return the OrbitData of a short seeded session (about an hour of readings)."""
    return readings(days=0.05, rng_seed=3)[2]


def _frozen(data):
    return np.tile(data.raw[0], (len(data.time), 1))


# Each once fitted silently (a frozen sensor, a zero or negative reference, times reversed) or
# ended in an exception from numpy or scipy instead of the one line that names the column.
@pytest.mark.parametrize('change, message', [
    (lambda d: {'raw': _frozen(d)}, 'raw readings are the same vector'),
    (lambda d: {'raw': d.raw * 1e80}, 'outside the range of any sensor'),
    (lambda d: {'scalar': np.zeros_like(d.scalar)}, 'must be positive'),
    (lambda d: {'scalar': -d.scalar}, 'must be positive'),
    (lambda d: {'attitude': np.zeros_like(d.attitude)}, 'is not a unit quaternion'),
    (lambda d: {'field_model': np.zeros_like(d.field_model)}, 'field_model is zero'),
    (lambda d: {'temperature_sensor': np.full_like(d.time, 1e200)}, 'outside -273.15 to 1000'),
    (lambda d: {'regressors': d.regressors * 1e200}, 'regressors hold values beyond'),
    (lambda d: {'time': d.time[::-1].copy()}, 'not in increasing order'),
])
def test_bad_orbit_data_is_refused_naming_the_column(short_window, change, message):
    with pytest.raises(InputDataError, match=message):
        fit_orbit_window(dataclasses.replace(short_window, **change(short_window)))


def test_a_constant_regressor_channel_is_refused_as_undetermined(short_window):
    # collinear with the offsets: the normal equations are singular (was a LinAlgError)
    constant = np.ones_like(short_window.regressors)
    with pytest.raises(InputDataError, match='do not determine the orbit fit'):
        fit_orbit_window(dataclasses.replace(short_window, regressors=constant))
