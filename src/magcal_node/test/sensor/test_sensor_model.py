"""The simulated magnetometer: forward model (seed eq. 3-7), truth, configs, resampling."""

from __future__ import annotations

import pathlib

from magcal_node.calibration.errors import MagcalError
from magcal_node.sensor.model import (calibration_truth, DEFAULT_CONFIG, load_sensor_config,
                                      SampleGrid, SensorConfig, SensorConfigError,
                                      SensorModel)
import numpy as np
from numpy.testing import assert_allclose
import pytest

CONFIG_DIR = pathlib.Path(__file__).resolve().parents[2] / 'config'

#: A sensor without noise, non-linearity or quantization, with every static error set.
STATIC = SensorConfig(offset_T=(200e-9, -100e-9, 50e-9), sensitivity=(1.01, 0.98, 1.002),
                      nonorthogonality_rad=(0.01, -0.02, 0.015),
                      misalignment_rad=(0.03, -0.01, 0.02)).ideal()


def _p(u1: float, u2: float, u3: float) -> np.ndarray:
    return np.array([[1, 0, 0], [-np.sin(u1), np.cos(u1), 0],
                     [np.sin(u2), np.sin(u3), np.sqrt(1 - np.sin(u2) ** 2 - np.sin(u3) ** 2)]])


def _r(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    r_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    r_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    r_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return r_z @ r_y @ r_x


def test_known_config_maps_a_known_field_to_the_expected_raw():
    field = np.array([30e-6, -20e-6, 33.166247903554e-6])
    expected = (np.diag([1.01, 0.98, 1.002]) @ _p(0.01, -0.02, 0.015) @ _r(0.03, -0.01, 0.02)
                @ field + np.array([200e-9, -100e-9, 50e-9]))
    assert_allclose(SensorModel(STATIC).raw(field, 0.0), expected, rtol=1e-14)


def test_ideal_yaml_sensor_reads_the_field_exactly():
    model = SensorModel(load_sensor_config(CONFIG_DIR / 'sensor_ideal.yaml'))
    field = np.array([1e-5, -4e-5, 2.5e-5])
    assert_allclose(model.raw(field, 12.5), field, rtol=0, atol=0)
    assert model.field_variance_T2 == 0.0


def test_truth_inverts_the_forward_model():
    truth = calibration_truth(STATIC)
    model = SensorModel(STATIC)
    rng = np.random.default_rng(11)
    fields = rng.normal(size=(100, 3))
    fields *= 50e-6 / np.linalg.norm(fields, axis=1, keepdims=True)
    raw = np.array([model.raw(b, 0.0) for b in fields])
    recovered = (truth.matrix @ (raw - truth.offset).T).T
    assert np.max(np.abs(recovered - fields)) < 1e-12 * 50e-6
    # The intrinsic matrix gives the field in the sensor's frame: same modulus.
    intrinsic = (truth.matrix_intrinsic @ (raw - truth.offset).T).T
    assert_allclose(np.linalg.norm(intrinsic, axis=1), 50e-6, rtol=1e-12)
    assert_allclose(intrinsic, (truth.rotation @ fields.T).T, rtol=0, atol=1e-12 * 50e-6)
    assert truth.parameters['b0_2'] == -100e-9 and truth.parameters['u_3'] == 0.015
    assert len(truth.parameters) == 24


def test_temperature_and_time_terms_follow_eq_7():
    config = SensorConfig(
        offset_T=(1e-7, 2e-7, 3e-7), sensitivity=(1.0, 1.1, 0.9),
        nonorthogonality_rad=(0.0, 0.0, 0.0), misalignment_rad=(0.0, 0.0, 0.0),
        offset_tempco_T_per_C=(1e-9, 2e-9, 3e-9), offset_drift_T_per_s=(1e-10, 0.0, -1e-10),
        sensitivity_tempco_per_C=(1e-4, 2e-4, 3e-4),
        sensitivity_tempco_electronics_per_C=(-1e-4, 1e-4, 0.0),
        sensitivity_drift_per_s=(1e-6, -1e-6, 2e-6), reference_temperature_C=20.0,
        temperature_C=10.0, temperature_drift_C_per_s=0.5, electronics_temperature_C=30.0,
        ambient_temperature_C=25.0, electronics_temperature_time_constant_s=40.0).ideal()
    model = SensorModel(config)
    t = 20.0
    t_s = 10.0 + 0.5 * t
    t_a = 25.0 + 5.0 * np.exp(-t / 40.0)
    temps = model.true_temperatures(t)
    assert_allclose([temps.sensor_C, temps.electronics_C], [t_s, t_a], rtol=1e-15)
    s = (np.array([1.0, 1.1, 0.9]) + np.array([-1e-4, 1e-4, 0.0]) * (t_a - 20)
         + np.array([1e-4, 2e-4, 3e-4]) * (t_s - 20) + np.array([1e-6, -1e-6, 2e-6]) * t)
    b = np.array([1e-7, 2e-7, 3e-7]) + np.array([1e-9, 2e-9, 3e-9]) * (t_a - 20) + np.array(
        [1e-10, 0.0, -1e-10]) * t
    assert_allclose(model.sensitivity(t), s, rtol=1e-15)
    assert_allclose(model.offset(t), b, rtol=1e-15)
    field = np.array([2e-5, -3e-5, 1e-5])
    assert_allclose(model.raw(field, t), s * field + b, rtol=1e-14)
    matrix, offset = model.effective_calibration(t)
    assert_allclose(matrix @ (model.raw(field, t) - offset), field, rtol=1e-12)
    # At the reference conditions the terms vanish: the truth is the static part.
    at_ref = SensorModel(SensorConfig(**{**config.__dict__, 'temperature_drift_C_per_s': 0.0,
                                         'temperature_C': 20.0,
                                         'electronics_temperature_C': 20.0}))
    assert_allclose(at_ref.raw(field, 0.0), np.array([1.0, 1.1, 0.9]) * field + [1e-7, 2e-7, 3e-7],
                    rtol=1e-14)


def test_thermal_config_makes_the_eq_7_terms_separable():
    model = SensorModel(load_sensor_config(CONFIG_DIR / 'sensor_thermal.yaml'))
    t = np.linspace(0.0, 140.0, 141)
    temps = [model.true_temperatures(x) for x in t]
    regressors = np.column_stack([np.ones_like(t), [x.sensor_C - 20 for x in temps],
                                  [x.electronics_C - 20 for x in temps], t])
    singular = np.linalg.svd(regressors / np.linalg.norm(regressors, axis=0),
                             compute_uv=False)
    assert singular[-1] / singular[0] > 5e-3


def test_noise_quantization_and_nonlinearity():
    noisy = SensorModel(STATIC.__class__(**{**STATIC.__dict__, 'noise_T': 1e-9, 'rng_seed': 3}))
    field = np.array([1e-5, 2e-5, -3e-5])
    clean = SensorModel(STATIC).raw(field, 0.0)
    times = 0.01 * np.arange(20000)
    samples = np.array([noisy.raw(field, t) for t in times])
    assert_allclose(samples.std(axis=0), 1e-9, rtol=0.03)
    assert_allclose(samples.mean(axis=0), clean, rtol=0, atol=4.0 * 1e-9 / np.sqrt(20000))
    # The noise is a function of the rng_seed and the time: a reading read again, by another model
    # of the same seed and in another order, is the same; another seed's is not.
    again = SensorModel(STATIC.__class__(**{**STATIC.__dict__, 'noise_T': 1e-9, 'rng_seed': 3}))
    assert_allclose(again.raw(field, times[7]), samples[7], rtol=0, atol=0)
    assert_allclose(noisy.raw(field, times[0]), samples[0], rtol=0, atol=0)
    other = SensorModel(STATIC.__class__(**{**STATIC.__dict__, 'noise_T': 1e-9, 'rng_seed': 4}))
    assert not np.allclose(other.raw(field, times[7]), samples[7], rtol=0, atol=1e-12)

    quantized = SensorModel(SensorConfig(**{**STATIC.__dict__, 'quantization_T': 1e-9}))
    raw = quantized.raw(field, 0.0)
    assert_allclose(raw / 1e-9, np.round(clean / 1e-9), rtol=0, atol=1e-9)
    assert quantized.field_variance_T2 == pytest.approx(1e-18 / 12)

    ideal = SensorConfig().ideal()
    cubic = SensorModel(SensorConfig(**{**ideal.__dict__, 'nonlinearity_T': 2e-9,
                                        'full_scale_T': 65e-6}))
    linear = SensorModel(ideal)
    full = np.array([65e-6, 0.0, 0.0])
    y = linear.raw(full, 0.0) - linear.offset(0.0)
    assert_allclose(cubic.raw(full, 0.0) - linear.raw(full, 0.0),
                    2e-9 * (y / 65e-6) ** 3, rtol=1e-6, atol=1e-21)


def test_temperature_readings_have_the_stated_noise():
    model = SensorModel(SensorConfig(temperature_noise_C=0.5, rng_seed=2))
    readings = np.array([[r.sensor_C, r.electronics_C]
                         for r in (model.temperatures(0.01 * k) for k in range(20000))])
    assert_allclose(readings.mean(axis=0), 20.0, atol=0.02)
    assert_allclose(readings.std(axis=0), 0.5, rtol=0.03)
    assert model.temperature_variance_C2 == 0.25


def test_defaults_are_the_lemi011b_file_and_a_realistic_fluxgate():
    assert load_sensor_config(CONFIG_DIR / 'sensor_lemi011b.yaml') == DEFAULT_CONFIG
    assert load_sensor_config('') == DEFAULT_CONFIG
    assert load_sensor_config(None) == DEFAULT_CONFIG
    c = DEFAULT_CONFIG
    assert 0.05e-9 <= c.noise_T <= 1e-9
    assert max(abs(v) for v in c.offset_T) <= 500e-9
    assert max(abs(s - 1) for s in c.sensitivity) <= 5e-3
    assert 0 < max(abs(u) for u in c.nonorthogonality_rad) <= 5e-3


def test_every_key_is_optional():
    assert SensorConfig.from_mapping({}) == DEFAULT_CONFIG
    assert SensorConfig.from_mapping({'noise_T': 0.5e-9}).noise_T == 0.5e-9


@pytest.mark.parametrize('text, fragment', [
    ('offset_T: [1, 2, 3]\nnoise_Tesla: 1e-9\n', "unknown key 'noise_Tesla'"),
    ('sensitivity: [1.0, 1.0]\n', 'sensitivity must have 3 values'),
    ('misalignment_rad: 0.1\n', 'misalignment_rad must be a list of 3 numbers'),
    ('noise_T: fast\n', 'noise_T must be a number'),
    ('offset_T: [0, x, 0]\n', 'offset_T[1] must be a number'),
    ('noise_T: -1.0e-9\n', 'noise_T must not be negative'),
    ('rng_seed: 1.5\n', 'rng_seed must be an integer'),
    ('sensitivity: [1.0, 0.0, 1.0]\n', 'blind'),
    ('nonorthogonality_rad: [0.0, 1.0, 1.0]\n', 'no room'),
    ('- 1\n- 2\n', 'expected a mapping'),
    ('offset_T: [1, 2\n', 'not valid YAML'),
])
def test_bad_configs_raise_clear_errors(tmp_path, text, fragment):
    path = tmp_path / 'sensor.yaml'
    path.write_text(text)
    with pytest.raises(SensorConfigError, match=None) as info:
        load_sensor_config(path)
    assert fragment in str(info.value)
    assert str(path) in str(info.value)
    assert isinstance(info.value, MagcalError)


def test_missing_config_file_raises(tmp_path):
    with pytest.raises(SensorConfigError, match='cannot read sensor config'):
        load_sensor_config(tmp_path / 'absent.yaml')


def test_empty_yaml_file_gives_the_defaults(tmp_path):
    path = tmp_path / 'empty.yaml'
    path.write_text('# nothing\n')
    assert load_sensor_config(path) == DEFAULT_CONFIG


def test_sample_grid_decimates_on_sim_time():
    grid = SampleGrid(period_ns=20)
    out = [grid.push(stamp, stamp * 10) for stamp in range(0, 100, 10)]
    assert out == [[(0, 0)], [], [(20, 200)], [], [(40, 400)], [], [(60, 600)], [],
                   [(80, 800)], []]


def test_sample_grid_holds_the_last_value_between_slower_inputs():
    grid = SampleGrid(period_ns=10)
    assert grid.push(5, 'a') == []
    assert grid.push(35, 'b') == [(10, 'a'), (20, 'a'), (30, 'a')]
    assert grid.push(65, 'c') == [(40, 'b'), (50, 'b'), (60, 'b')]
    assert grid.dropped == 0


def test_sample_grid_drops_samples_over_lost_inputs_instead_of_holding_stale_values():
    grid = SampleGrid(period_ns=10)
    for stamp in (0, 10, 20):
        grid.push(stamp, stamp)
    # The inputs of 30..60 were lost: 70 arrives after a gap of 5 input periods.
    assert grid.push(70, 70) == [(70, 70)]
    assert grid.dropped == 4
    assert grid.push(80, 80) == [(80, 80)]


def test_sample_grid_restarts_when_time_goes_back():
    grid = SampleGrid(period_ns=10)
    grid.push(100, 'a')
    assert grid.push(50, 'b') == [(50, 'b')]
    assert grid.restarts == 1
    assert grid.push(60, 'c') == [(60, 'c')]


def test_chamber_program_drives_each_zone_with_its_own_time_constant():
    config = SensorConfig(temperature_C=20.0, electronics_temperature_C=22.0,
                          ambient_temperature_C=20.0, temperature_time_constant_s=30.0,
                          electronics_temperature_time_constant_s=10.0,
                          electronics_temperature_drift_C_per_s=0.01)
    model = SensorModel(config)
    # without a program: the config's closed form (approach to the ambient)
    before = model.true_temperatures(5.0)
    assert before.electronics_C == pytest.approx(20.0 + 2.0 * np.exp(-0.5) + 0.05)
    model.set_chamber('electronics', 100.0, 40.0)   # out of order on purpose
    model.set_chamber('sensor', 10.0, 10.0)
    model.set_chamber('electronics', 10.0, 30.0)
    model.set_chamber('sensor', 100.0, 40.0)
    assert model.true_temperatures(5.0) == before    # the program starts at 10 s
    t = model.true_temperatures(60.0)
    assert t.sensor_C == pytest.approx(10.0 + 10.0 * np.exp(-50.0 / 30.0))
    start_a = 20.0 + 2.0 * np.exp(-1.0)
    assert t.electronics_C == pytest.approx(30.0 + (start_a - 30.0) * np.exp(-5.0) + 0.6)
    s100 = 10.0 + 10.0 * np.exp(-90.0 / 30.0)
    later = model.true_temperatures(130.0)
    assert later.sensor_C == pytest.approx(40.0 + (s100 - 40.0) * np.exp(-1.0))
    # the eq. 7 terms follow the chamber-driven temperatures
    ref = config.reference_temperature_C
    assert_allclose(model.sensitivity(130.0), np.array(config.sensitivity)
                    + np.array(config.sensitivity_tempco_per_C) * (later.sensor_C - ref)
                    + np.array(config.sensitivity_tempco_electronics_per_C)
                    * (later.electronics_C - ref))
    # a setpoint at a known stamp replaces it; a zone of time constant 0 stays decoupled
    model.set_chamber('sensor', 100.0, 10.0)
    assert model.true_temperatures(130.0).sensor_C == pytest.approx(
        10.0 + (s100 - 10.0) * np.exp(-1.0))
    frozen = SensorModel(SensorConfig(temperature_C=15.0))
    frozen.set_chamber('sensor', 0.0, 40.0)
    assert frozen.true_temperatures(50.0).sensor_C == 15.0
    with pytest.raises(ValueError):
        model.set_chamber('lid', 0.0, 1.0)
