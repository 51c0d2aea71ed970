"""Fit in operation, robust: spikes in the readings and attitude glitches are rejected."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration.operation.fit import fit_operation
from magcal_node.calibration.operation.sim import simulate_operation


@pytest.fixture(scope='module')
def spoiled():
    data, truth = simulate_operation(6000, rng_seed=31)
    rng = np.random.default_rng(1)
    raw = data.raw.copy()
    spikes = rng.choice(6000, 60, replace=False)
    raw[spikes] += rng.normal(0.0, 5e-6, (60, 3))
    attitude = data.attitude.copy()
    glitches = rng.choice(np.setdiff1d(np.arange(6000), spikes), 30, replace=False)
    attitude[glitches] = (Rotation.from_quat(attitude[glitches])
                          * Rotation.from_rotvec([0.0, 0.0, 0.3])).as_quat()
    return data, dataclasses.replace(data, raw=raw, attitude=attitude), truth


def _truth(truth):
    return np.concatenate([truth.linear12, truth.coupling, [truth.delay_s]])


def test_robust_fit_rejects_the_spikes_and_glitches(spoiled):
    _, data, truth = spoiled
    result = fit_operation(data)
    # 90 spoiled readings; a spike drawn small may stay within the noise
    assert 80 <= result.n_rejected <= 95
    z = (result.parameters - _truth(truth)) / result.std
    assert np.all(np.abs(z) < 4.0)
    assert result.residual_rms < 1.5 * result.noise_floor


def test_plain_fit_is_spoiled_by_them(spoiled):
    _, data, truth = spoiled
    robust = fit_operation(data)
    plain = fit_operation(data, robust=False)
    assert plain.n_rejected == 0
    assert plain.residual_rms > 4 * robust.residual_rms
    assert np.all(plain.std[:12] > 3 * robust.std[:12])


def test_on_clean_data_the_robust_fit_is_the_plain_fit(spoiled):
    clean, _, _ = spoiled
    robust = fit_operation(clean, blocks=0)
    plain = fit_operation(clean, robust=False, blocks=0)
    assert robust.n_rejected == 0
    assert np.array_equal(robust.parameters, plain.parameters)
