"""The summary points out a residual far above the noise floor (errors the model lacks)."""

from __future__ import annotations

import numpy as np

from magcal_node.calibration import CalibrationData, fit, format_summary


def coil_data(nonlinearity_T: float, rng_seed: int = 0) -> CalibrationData:
    rng = np.random.default_rng(rng_seed)
    directions = rng.standard_normal((200, 3))
    reference = 50e-6 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    noise = 0.05e-9
    raw = 1.001 * reference + 100e-9 + noise * rng.standard_normal((200, 3))
    raw += nonlinearity_T * (reference / 50e-6) ** 3   # a cubic term linear12 does not have
    return CalibrationData(raw=raw, reference_vector=reference, raw_std=np.full(200, noise))


def test_no_note_when_the_residual_is_at_the_noise_floor():
    result = fit(coil_data(0.0), method='vector')
    assert result.success
    assert 'note: the residual is' not in format_summary(result)


def test_a_note_when_unmodelled_errors_dominate():
    result = fit(coil_data(2e-9), method='vector', robust=False)
    assert result.success
    assert result.residual_rms > 5 * result.noise_floor
    assert 'note: the residual is' in format_summary(result)
