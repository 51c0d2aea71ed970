"""Advice after a fit: a static fit of temperature-dependent data names ``--model orsted``.

The advice adds one warning (``model_suggested``) when the residual is far above the noise
and the Ørsted terms of the varying quantities explain it; it never changes the fit's numbers.
"""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_array_equal

from magcal_node.calibration import CalibrationData, fit, format_summary
from magcal_node.calibration.presentation.advice import advise, model_advice

FIELD = 50e-6
NOISE = 0.05e-9
N = 240


def scalar_session(offset_per_degc: float, cubic_T: float = 0.0, temperature_span: float = 15.0,
                   rng_seed: int = 5) -> CalibrationData:
    """Return a modulus session whose electronics temperature ramps by ``temperature_span``.

    The offset moves by ``offset_per_degc`` [T/degC] per axis (an Ørsted ``bA`` term);
    ``cubic_T`` adds a cubic non-linearity [T at full field] no Ørsted term describes.
    """
    rng = np.random.default_rng(rng_seed)
    directions = rng.standard_normal((N, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    time = np.arange(N, dtype=float)
    temperature = 15.0 + temperature_span * time / time[-1]
    offset = np.array([150e-9, -90e-9, 60e-9])
    tempco = offset_per_degc * np.array([1.0, -0.6, 0.8])
    field = FIELD * directions
    raw = (1.001 * field + offset + np.outer(temperature - 20.0, tempco)
           + cubic_T * directions ** 3 + NOISE * rng.standard_normal((N, 3)))
    return CalibrationData(raw=raw, reference_scalar=np.full(N, FIELD), time=time,
                           temperature_sensor=temperature, temperature_electronics=temperature,
                           raw_std=np.full(N, NOISE))


def test_a_temperature_dependent_offset_names_the_orsted_model():
    data = scalar_session(0.5e-9)
    plain = fit(data, method='scalar')
    result = advise(data, fit(data, method='scalar'))
    assert result.residual_rms > 10 * result.noise_floor
    assert result.warning_codes[-1] == 'model_suggested'
    text = result.warnings[-1]
    assert '--model orsted' in text and 'electronics temperature' in text
    assert f'warning: {text}' in format_summary(result)
    out = result.to_json_dict()
    assert out['warning_codes'][-1] == 'model_suggested' and out['warnings'][-1] == text
    # Only a warning is added: the fit's numbers are those of the fit without advice.
    assert_array_equal(result.parameters, plain.parameters)
    assert_array_equal(result.covariance, plain.covariance)
    assert result.residual_rms == plain.residual_rms
    # And the model it names does describe the data.
    orsted = fit(data, model='orsted', method='scalar')
    assert orsted.residual_rms < 2 * orsted.noise_floor
    assert model_advice(data, orsted) is None


def test_no_advice_when_the_residual_is_at_the_noise():
    data = scalar_session(0.0)
    result = fit(data, method='scalar')
    assert result.residual_rms < 2 * result.noise_floor
    assert model_advice(data, result) is None


def test_no_advice_when_the_temperatures_do_not_explain_the_residual():
    # A cubic non-linearity: far above the noise, but no Ørsted term describes it.
    data = scalar_session(0.0, cubic_T=3e-9)
    result = fit(data, method='scalar')
    assert result.residual_rms > 10 * result.noise_floor
    assert model_advice(data, result) is None


def test_an_offset_drifting_in_time_names_the_time_terms():
    # No temperatures: the ramp is the session's time, and bt, St describe it.
    data = scalar_session(0.5e-9)
    data.temperature_sensor = data.temperature_electronics = None
    result = fit(data, method='scalar')
    item = model_advice(data, result)
    assert item is not None and item.code == 'model_suggested'
    assert 'follows the time,' in item.text and 'temperature' not in item.text


def test_a_large_set_is_judged_on_evenly_strided_samples(monkeypatch):
    from magcal_node.calibration.presentation import advice

    data = scalar_session(0.5e-9)
    result = fit(data, method='scalar')
    whole = advice.explained_share(data, result, advice._varying(data))
    monkeypatch.setattr(advice, 'MAX_SAMPLES', 120)
    strided = advice.explained_share(data, result, advice._varying(data))
    assert whole[0] > advice.MIN_EXPLAINED and strided[0] > advice.MIN_EXPLAINED
    assert abs(strided[1] - whole[1]) < 0.3 * whole[1]
    assert model_advice(data, result).code == 'model_suggested'
