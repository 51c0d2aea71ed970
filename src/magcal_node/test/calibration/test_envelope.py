"""The stated envelope, property-based: every estimator calibrates every sensor inside it.

The envelope (README, "Which sensors calibrate"): offsets up to 3x the field modulus, per-axis
gains 0.2 to 5 (different on each axis), non-orthogonality up to 5 deg, any mounting (a
rotation anywhere on SO(3), axes permuted, an axis wired reversed) and readings in tesla or
in counts. For each drawn sensor the fit must succeed, the truth must lie within 4 sigma of
every parameter, and the reported sigma must be within 1.5x the Cramér-Rao bound; the
thin-shell bisection (which minimizes eq. 2, not the likelihood) must land within 3x the
scalar CRLB (in the rms over its parameters).

Hypothesis runs derandomized (the same draws on every run, CI or not), so the test is
seeded: ``derandomize=True`` derives the examples from the test's own source.
"""

from __future__ import annotations

import itertools
import os

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
from scipy.spatial.transform import Rotation

from magcal_node.calibration.fitting import cramer_rao_bound, fit
from magcal_node.calibration.inputs.data import CalibrationData
from magcal_node.calibration.models.geometry import nonorthogonality_matrix
from magcal_node.calibration.models.linear12 import (LINEAR12_NAMES, linear_parameters,
                                                     SCALAR_LINEAR_NAMES)
from magcal_node.calibration.models.orsted import orsted_from_matrix

FIELD = 50e-6
N_SAMPLES = 200
PERMUTATIONS = list(itertools.permutations(range(3)))

#: Examples per estimator: 12 in ``make test``; ``make soak`` sets MAGCAL_ENVELOPE_EXAMPLES.
EXAMPLES = int(os.environ.get('MAGCAL_ENVELOPE_EXAMPLES', '12'))
ENVELOPE = settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


@st.composite
def sensors(draw):
    """Draw (forward G, offset b [raw units], noise [raw units], units) inside the envelope."""
    offset_f = draw(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
    log_gain = draw(st.lists(st.floats(np.log(0.2), np.log(5.0)), min_size=3, max_size=3))
    angles = draw(st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3))
    quaternion = draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
        lambda q: np.linalg.norm(q) > 0.1))
    permutation = draw(st.sampled_from(PERMUTATIONS))
    reversed_axis = draw(st.sampled_from([None, 0, 1, 2]))
    counts = draw(st.booleans())
    noise_f = 10.0 ** draw(st.floats(-6.0, -3.5))
    rng_seed = draw(st.integers(0, 2 ** 31 - 1))
    mounting = np.eye(3)[list(permutation)] @ Rotation.from_quat(quaternion).as_matrix()
    if reversed_axis is not None:
        mounting[reversed_axis] *= -1.0
    forward = (np.diag(np.exp(log_gain)) @ nonorthogonality_matrix(np.radians(angles))
               @ mounting)
    offset = np.array(offset_f) * FIELD
    noise = noise_f * FIELD
    per_count = 1.0
    if counts:
        per_count = 10.0 ** draw(st.floats(-9.0, -6.0))    # tesla per count
    return forward / per_count, offset / per_count, noise / per_count, counts, rng_seed


def _samples(sensor):
    forward, offset, noise, counts, rng_seed = sensor
    rng = np.random.default_rng(rng_seed)
    ref = rng.normal(size=(N_SAMPLES, 3))
    ref *= FIELD / np.linalg.norm(ref, axis=1)[:, None]
    raw = ref @ forward.T + offset + rng.normal(scale=noise, size=ref.shape)
    data = CalibrationData(raw, reference_vector=ref, units='counts' if counts else 'T')
    return data, np.linalg.inv(forward), offset, noise


def _within(result, truth, crlb):
    error = np.abs(result.parameters - truth)
    assert result.success, result.message
    assert np.all(error <= 4.0 * result.std), (error / result.std, result.parameter_names)
    ratio = result.std / crlb
    assert np.all((ratio < 1.5) & (ratio > 1.0 / 1.5)), (ratio, result.parameter_names)


def _upper(matrix):
    """Return the scalar fit's gauge of M: upper triangular, positive diagonal, same M^T M."""
    return np.linalg.cholesky(matrix.T @ matrix).T


@ENVELOPE
@given(sensors())
def test_vector_fit_calibrates_every_sensor_of_the_envelope(sensor):
    data, matrix, offset, noise = _samples(sensor)
    result = fit(data, method='vector')
    truth = linear_parameters(matrix, offset)
    _within(result, truth, cramer_rao_bound(data, 'linear12', 'vector', truth, noise))
    assert result.parameter_names == list(LINEAR12_NAMES)


@ENVELOPE
@given(sensors())
def test_scalar_fit_calibrates_every_sensor_of_the_envelope(sensor):
    data, matrix, offset, noise = _samples(sensor)
    result = fit(data, method='scalar')
    truth = linear_parameters(_upper(matrix), offset, SCALAR_LINEAR_NAMES)
    _within(result, truth, cramer_rao_bound(data, 'linear12', 'scalar', truth, noise))


@ENVELOPE
@given(sensors())
def test_orsted_fit_calibrates_every_sensor_of_the_envelope(sensor):
    data, matrix, offset, noise = _samples(sensor)
    result = fit(data, method='orsted')
    static = orsted_from_matrix(_upper(matrix), offset)
    assert result.model == 'orsted9', result.model
    truth = static[:len(result.parameter_names)]
    crlb = cramer_rao_bound(data, 'linear12', 'orsted', truth, noise,
                            parameter_names=result.parameter_names)
    _within(result, truth, crlb)


@ENVELOPE
@given(sensors())
def test_thin_shell_lands_within_three_scalar_bounds_on_every_sensor(sensor):
    data, matrix, offset, noise = _samples(sensor)
    result = fit(data, method='thin_shell_bisection')
    assert result.success, result.message
    truth = linear_parameters(_upper(matrix), offset, SCALAR_LINEAR_NAMES)
    found = linear_parameters(_upper(result.matrix), result.offset, SCALAR_LINEAR_NAMES)
    crlb = cramer_rao_bound(data, 'linear12', 'scalar', truth, noise)
    normalized = (found - truth) / crlb
    assert np.sqrt(np.mean(normalized ** 2)) <= 3.0, normalized
