"""Coil physics: an ideal coil makes the command; coil errors make the expected field."""

from __future__ import annotations

from helmholtz_sim.coil_model import CoilErrors, CoilModel
import numpy as np
from numpy.testing import assert_allclose
import pytest

COMMAND = np.array([30e-6, -25e-6, 28e-6])


def test_ideal_coil_produces_the_command_exactly():
    coil = CoilModel(CoilErrors.ideal(), tick_s=0.01, rng_seed=1)
    for n in range(5):
        assert_allclose(coil.step(COMMAND * (n + 1), 0.01 * n), COMMAND * (n + 1),
                        rtol=0, atol=0)


def test_coil_constant_errors_scale_each_axis():
    errors = CoilErrors(coil_constant_error_ppm=(100.0, -200.0, 300.0),
                        **_zero(exclude='coil_constant_error_ppm'))
    coil = CoilModel(errors, 0.01)
    assert_allclose(coil.step(COMMAND, 0.0),
                    COMMAND * np.array([1.0001, 0.9998, 1.0003]), rtol=1e-15)


def test_coil_nonorthogonality_tilts_the_y_and_z_axes():
    u1, u2, u3 = 1e-3, 2e-3, -3e-3
    errors = CoilErrors(coil_nonorthogonality_rad=(u1, u2, u3),
                        **_zero(exclude='coil_nonorthogonality_rad'))
    coil = CoilModel(errors, 0.01)
    # Axis y points along (-sin u1, cos u1, 0); axis z along (sin u2, sin u3, ...).
    assert_allclose(coil.step([0, 1e-5, 0], 0.0), 1e-5 * np.array([-np.sin(u1), np.cos(u1), 0]))
    z = np.sqrt(1 - np.sin(u2) ** 2 - np.sin(u3) ** 2)
    assert_allclose(coil.step([0, 0, 1e-5], 0.0),
                    1e-5 * np.array([np.sin(u2), np.sin(u3), z]), rtol=1e-15)
    assert_allclose(coil.step([1e-5, 0, 0], 0.0), [1e-5, 0, 0])


def test_residual_field_adds_its_offset_and_sinusoid():
    errors = CoilErrors(residual_field_T=(1e-9, 2e-9, 3e-9),
                        residual_drift_amplitude_T=(4e-9, 5e-9, 6e-9),
                        residual_drift_period_s=100.0,
                        **_zero(exclude=('residual_field_T', 'residual_drift_amplitude_T',
                                         'residual_drift_period_s')))
    coil = CoilModel(errors, 0.01)
    t = 25.0  # a quarter period: sin(pi/2 + phase)
    phases = np.array([0.0, 2.0, 4.0]) * np.pi / 3
    expected = COMMAND + np.array([1e-9, 2e-9, 3e-9]) + np.array([4e-9, 5e-9, 6e-9]) * np.sin(
        np.pi / 2 + phases)
    assert_allclose(coil.step(COMMAND, t), expected, rtol=1e-15)


def test_current_loop_lags_a_new_command_exponentially():
    errors = CoilErrors(time_constant_s=0.05, **_zero(exclude='time_constant_s'))
    coil = CoilModel(errors, tick_s=0.01)
    fields = np.array([coil.step(COMMAND, 0.01 * n) for n in range(1, 41)])
    n = np.arange(1, 41)[:, None]
    assert_allclose(fields, COMMAND * (1 - np.exp(-0.01 * n / 0.05)), rtol=1e-12)


def test_noise_and_random_walk_are_seeded_and_of_the_stated_size():
    errors = CoilErrors(field_noise_T=1e-9, residual_random_walk_T_per_sqrt_s=0.0,
                        **_zero(exclude=('field_noise_T', 'residual_random_walk_T_per_sqrt_s')))
    a = [CoilModel(errors, 0.01, rng_seed=4).step(COMMAND, 0.0) for _ in range(2)]
    assert_allclose(a[0], a[1], rtol=0, atol=0)
    coil = CoilModel(errors, 0.01, rng_seed=4)
    noise = np.array([coil.step(COMMAND, 0.0) for _ in range(20000)]) - COMMAND
    assert_allclose(noise.std(axis=0), 1e-9, rtol=0.03)
    assert_allclose(noise.mean(axis=0), 0.0, atol=3e-11)

    walk = CoilErrors(residual_random_walk_T_per_sqrt_s=1e-9,
                      **_zero(exclude='residual_random_walk_T_per_sqrt_s'))
    # After 100 s the walk has spread by 1e-9 * sqrt(100) = 1e-8 T: check over many rng_seeds.
    ends = np.array([_walk_end(walk, rng_seed) for rng_seed in range(300)])
    assert_allclose(ends.std(axis=0), 1e-8, rtol=0.15)


def test_default_errors_are_small_but_not_zero():
    errors = CoilErrors()
    coil = CoilModel(errors, 0.01)
    deviation = coil.static_field(COMMAND) - COMMAND
    assert 0 < np.max(np.abs(deviation)) < 1e-8
    assert 0 < np.max(np.abs(coil.residual_deterministic(0.0))) < 1e-8


@pytest.mark.parametrize('kwargs', [{'field_noise_T': -1.0},
                                    {'coil_constant_error_ppm': (1.0, 2.0)},
                                    {'residual_drift_period_s': 0.0}])
def test_bad_coil_errors_raise(kwargs):
    with pytest.raises(ValueError):
        CoilErrors(**kwargs)


def _walk_end(errors: CoilErrors, rng_seed: int) -> np.ndarray:
    coil = CoilModel(errors, tick_s=1.0, rng_seed=rng_seed)
    for n in range(99):
        coil.step(np.zeros(3), float(n))
    return coil.step(np.zeros(3), 99.0)


def _zero(exclude: str | tuple[str, ...]) -> dict:
    ideal = CoilErrors.ideal()
    names = (exclude,) if isinstance(exclude, str) else exclude
    return {k: getattr(ideal, k) for k in ideal.__dataclass_fields__ if k not in names}
