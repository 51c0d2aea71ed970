"""Is the budget honest? Seeded Monte Carlo coverage of the k=2 expanded uncertainty.

Each draw takes a sensor from the envelope of the README (offsets up to 3x the field, gains
0.2 to 5, non-orthogonality up to 5 degrees, any rotation) and a reference drawn from its
certificate's distribution (a coil whose residual drifts through a sequence ordered along
one axis, so that the drift reaches ``M`` too), fits it with the library's ``fit()`` and
builds the budget from the same certificate. The true sensor quantity (offset, scale and
non-orthogonality of each axis, as the summary prints them, and the diagonal of ``M``) must
lie inside the k=2 expanded uncertainty in 95.45 % of the cases, within three binomial
standard errors. The Ørsted case (method ``orsted``, all 24 terms of seed eq. 3-8 against a
scalar reference) checks every group of terms the same way.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial.transform import Rotation

from magcal_node.calibration import CalibrationData, fit
from magcal_node.calibration.metrology.budget import build_budget, coil_matrix
from magcal_node.calibration.metrology.certificate import certificate_from_mapping
from magcal_node.calibration.models.geometry import nonorthogonality_matrix
from magcal_node.calibration.models.linear12 import LINEAR12_NAMES, linear_parameters
from magcal_node.calibration.models.orsted import (ORSTED_NAMES, orsted_sensitivity_offset,
                                                   OrstedInputs)
from magcal_node.calibration.presentation.summary import derived_budget
from magcal_node.calibration.presentation.summary import derived_function

FIELD = 50e-6
DRAWS = 400
STEPS = 200
STEP_S = 0.7
#: Noise of one step's mean reading, per raw axis [T].
NOISE = 0.1e-9
#: The normal probability of |z| <= 2.
INSIDE_K2 = math.erf(2.0 / math.sqrt(2.0))

COIL = {'kind': 'coil', 'coil_constant_std_ppm': [100.0, 60.0, 150.0],
        'nonorthogonality_std_rad': [2e-4, 1e-4, 3e-4],
        'residual_field_std_T': [4e-9, 2e-9, 6e-9],
        'residual_drift_std_T_per_s': [2e-11, 2e-11, 2e-11], 'field_noise_T': 2e-11}
SCALAR = {'kind': 'scalar', 'accuracy_std_T': 0.5e-9, 'gradient_std_T': 1.0e-9,
          'noise_T': 0.1e-9}
GROUPS = {'offsets': slice(0, 3), 'scales': slice(3, 6), 'angles': slice(6, 9)}


def _directions(rng) -> np.ndarray:
    """Return a coil sequence of STEPS directions whose order follows one axis, as a coil's.

    A Fibonacci lattice stepped from one pole to the other, turned at random: a drifting
    residual then correlates with one direction of the field and reaches ``M``.
    """
    i = np.arange(STEPS) + 0.5
    z = 1.0 - 2.0 * i / STEPS
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(1.0 - z * z)
    lattice = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return lattice @ Rotation.random(random_state=rng).as_matrix().T


def _sensor(rng) -> tuple[np.ndarray, np.ndarray]:
    """Return (A, b): raw = A B + b, a sensor drawn from the README's envelope [T]."""
    gains = np.exp(rng.uniform(np.log(0.2), np.log(5.0), 3))
    angles = np.radians(rng.uniform(-5.0, 5.0, 3))
    rotation = Rotation.random(random_state=rng).as_matrix()
    forward = np.diag(gains) @ nonorthogonality_matrix(angles) @ rotation
    return forward, rng.uniform(-3.0, 3.0, 3) * FIELD


def _covered(errors: np.ndarray, expanded: np.ndarray) -> dict[str, float]:
    """Return the fraction of |error| <= expanded per group of derived quantities."""
    inside = np.abs(errors) <= expanded
    return {group: float(np.mean(inside[:, cols])) for group, cols in GROUPS.items()}


def _assert_coverage(fractions: dict[str, float], n_per_group: int) -> None:
    tolerance = 3.0 * math.sqrt(INSIDE_K2 * (1.0 - INSIDE_K2) / n_per_group)
    for group, fraction in fractions.items():
        assert abs(fraction - INSIDE_K2) <= tolerance, (group, fraction, fractions)


def _truth(result, forward, offset) -> np.ndarray:
    """Return the derived quantities (as the summary prints them) of the true sensor.

    They are those of the sensor's own axes (the rows of ``M^-1``), the same in the scalar
    fit's gauge; computed from the full 12 parameters of the true ``(M, b)``.
    """
    full = dataclasses.replace(result, parameter_names=list(LINEAR12_NAMES))
    return derived_function(full)(linear_parameters(np.linalg.inv(forward), offset))


def test_coil_budget_covers_the_truth_at_k2():
    rng = np.random.default_rng(20261216)
    certificate = certificate_from_mapping(COIL)
    t = STEP_S * np.arange(STEPS)
    errors, expanded, diagonal = [], [], []
    for _ in range(DRAWS):
        forward, offset = _sensor(rng)
        constants = rng.normal(0.0, certificate.coil_constant_std)
        angles = rng.normal(0.0, certificate.nonorthogonality_std_rad)
        residual = rng.normal(0.0, certificate.residual_field_std_T)
        drift = rng.normal(0.0, certificate.residual_drift_std_T_per_s)
        command = FIELD * _directions(rng)
        produced = command @ coil_matrix(constants, angles).T + residual + t[:, None] * drift
        raw = produced @ forward.T + offset + NOISE * rng.standard_normal((STEPS, 3))
        data = CalibrationData(raw, reference_vector=command, time=t,
                               raw_std=np.full(STEPS, NOISE))
        result = fit(data, method='vector')
        assert result.success, result.message
        budget = build_budget(result, certificate, data=data)
        values, lines = derived_budget(result, budget)
        combined = np.sqrt(sum(std ** 2 for std in lines.values()))
        errors.append(values - _truth(result, forward, offset))
        expanded.append(budget.coverage_factor * combined)
        true_m = np.diag(np.linalg.inv(forward))
        diagonal.append(np.abs(np.diag(result.matrix) - true_m)
                        <= budget.expanded_uncertainty[[0, 4, 8]])
    fractions = _covered(np.array(errors), np.array(expanded))
    fractions['M diagonal'] = float(np.mean(diagonal))
    _assert_coverage(fractions, 3 * DRAWS)


def test_scalar_budget_covers_the_truth_at_k2():
    rng = np.random.default_rng(15)
    certificate = certificate_from_mapping(SCALAR)
    errors, expanded = [], []
    for _ in range(DRAWS):
        forward, offset = _sensor(rng)
        field = FIELD * _directions(rng)
        raw = field @ forward.T + offset + NOISE * rng.standard_normal((STEPS, 3))
        # the reference reads the modulus with its absolute error and the gradient's
        reading = FIELD + rng.normal(0.0, certificate.accuracy_std_T) + rng.normal(
            0.0, certificate.gradient_std_T)
        data = CalibrationData(raw, reference_scalar=np.full(STEPS, reading),
                               raw_std=np.full(STEPS, NOISE))
        result = fit(data, method='scalar')
        assert result.success, result.message
        budget = build_budget(result, certificate)
        values, lines = derived_budget(result, budget)
        combined = np.sqrt(sum(std ** 2 for std in lines.values()))
        errors.append(values - _truth(result, forward, offset))
        expanded.append(budget.coverage_factor * combined)
    _assert_coverage(_covered(np.array(errors), np.array(expanded)), 3 * DRAWS)


#: Seconds between the Ørsted case's steps, and its temperatures' cycles [s] and swing [degC].
ORSTED_STEP_S = 10.0
THERMAL_PERIODS_S = (1500.0, 950.0)
THERMAL_SWING = 15.0


def _orsted_sensor(rng) -> np.ndarray:
    """Return the 24 Ørsted parameters (seed eq. 7) of a sensor whose output is in tesla.

    The README's envelope: sensitivities 0.2 to 5 (where the reference's noise and the
    sensor's weigh very differently in a modulus residual), offsets up to 3x the field and
    angles up to 5 degrees; temperature and time coefficients of a few times a real one's.
    """
    sens = np.exp(rng.uniform(np.log(0.2), np.log(5.0), 3))
    return np.concatenate([
        rng.uniform(-3.0, 3.0, 3) * FIELD, sens, np.radians(rng.uniform(-5.0, 5.0, 3)),
        rng.uniform(-1.0, 1.0, 3) * 0.5e-9,          # bA [T/degC]
        rng.uniform(-1.0, 1.0, 3) * 2e-12,           # bt [T/s]
        rng.uniform(-1.0, 1.0, (3, 3)).ravel() * np.repeat([30e-6, 30e-6, 2e-9], 3)])


def test_orsted_budget_covers_the_truth_at_k2():
    """The 24-term Ørsted fit against a noisy scalar reference drawn from its certificate.

    The directions come in a random order and the two temperatures cycle with periods of
    their own, so that no term is confounded with another (each draw must fit all 24). The
    reference reads the modulus with its drawn absolute error and gradient, plus its noise
    of ``noise_T`` per step, which the data carry as ``reference_std`` (as a session does).
    """
    rng = np.random.default_rng(24)
    certificate = certificate_from_mapping(SCALAR)
    t = ORSTED_STEP_S * np.arange(STEPS)
    errors, expanded = [], []
    for _ in range(DRAWS):
        truth = _orsted_sensor(rng)
        phases = rng.uniform(0.0, 2.0 * np.pi, 2)
        electronics, sensor = (20.0 + THERMAL_SWING * np.sin(2.0 * np.pi * t / period + phase)
                               for period, phase in zip(THERMAL_PERIODS_S, phases))
        inputs = OrstedInputs.from_columns(electronics, sensor, t, 20.0, 20.0, 0.0)
        sens, offset = orsted_sensitivity_offset(truth, inputs)
        field = FIELD * rng.permutation(_directions(rng))
        raw = sens * (field @ nonorthogonality_matrix(truth[6:9]).T) + offset
        raw = raw + NOISE * rng.standard_normal((STEPS, 3))
        reading = (FIELD + rng.normal(0.0, certificate.accuracy_std_T)
                   + rng.normal(0.0, certificate.gradient_std_T)
                   + certificate.noise_T * rng.standard_normal(STEPS))
        data = CalibrationData(raw, reference_scalar=reading, time=t,
                               temperature_electronics=electronics, temperature_sensor=sensor,
                               raw_std=np.full(STEPS, NOISE),
                               reference_std=np.full(STEPS, certificate.noise_T))
        result = fit(data, method='orsted')
        assert result.success, result.message
        assert result.parameter_names == list(ORSTED_NAMES), result.unobservable
        budget = build_budget(result, certificate)
        values, lines = derived_budget(result, budget)
        combined = np.sqrt(sum(std ** 2 for std in lines.values()))
        errors.append(values - derived_function(result)(truth))
        expanded.append(budget.coverage_factor * combined)
    inside = np.abs(np.array(errors)) <= np.array(expanded)
    groups = [name[:-2] for name in ORSTED_NAMES[::3]]
    fractions = {group: float(np.mean(inside[:, 3 * g:3 * g + 3]))
                 for g, group in enumerate(groups)}
    _assert_coverage(fractions, 3 * DRAWS)
