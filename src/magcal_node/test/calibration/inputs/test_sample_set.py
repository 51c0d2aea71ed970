"""The free-mode sample set: bounded, spread over the sphere, slow readings, noise, CRLB.

Seeded simulations of a sensor turned by hand in a constant field (turns about random axes
with pauses), or of uniformly random attitudes with stamps far apart.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.spatial.transform import Rotation

from magcal_node.calibration import cramer_rao_bound, fit
from magcal_node.calibration.errors import InputDataError
from magcal_node.calibration.inputs.sample_set import SampleSet
from magcal_node.calibration.models.linear12 import UPPER_INDEX

FIELD = 50e-6
#: The Earth's field at a mid-northern site, in the world frame (north, east, down) [T].
EARTH = FIELD * np.array([np.cos(np.radians(65.0)), 0.0, np.sin(np.radians(65.0))])
#: A hard-iron sensor with a little soft iron: calibrated = M (raw - b).
MATRIX = np.array([[1.03, 0.01, -0.02], [0.0, 0.98, 0.012], [0.0, 0.0, 1.01]])
OFFSET = np.array([18e-6, -11e-6, 7e-6])
NOISE = 100e-9


def _raw(field_sensor, rng=None, noise=NOISE):
    raw = np.linalg.solve(MATRIX, field_sensor.T).T + OFFSET
    if rng is not None:
        raw = raw + noise * rng.standard_normal(raw.shape)
    return raw


def hand_turning(rng, seconds: float, rate_hz: float = 100.0, fast_every: int = 0):
    """Return (stamps [s], field in the sensor frame (n, 3) [T], fast-turn intervals).

    Turns of 1-3 s at 0.3-1.2 rad/s about random body axes, each followed by a pause of
    0.3-1 s; with ``fast_every``, every that many turns is a 0.6 s flip at 6 rad/s.
    """
    dt = 1.0 / rate_hz
    attitude = Rotation.random(random_state=rng.integers(2**31))
    times, fields, fast = [], [], []
    t, turn = 0.0, 0
    while t < seconds:
        turn += 1
        is_fast = bool(fast_every) and turn % fast_every == 0
        duration, omega = (0.6, 6.0) if is_fast else (rng.uniform(1, 3), rng.uniform(0.3, 1.2))
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        for length, w in ((duration, omega), (rng.uniform(0.3, 1.0), 0.0)):
            tau = np.arange(int(round(length * rate_hz))) * dt
            if not len(tau):
                continue
            step = attitude * Rotation.from_rotvec(np.outer(tau, axis * w))
            times.append(t + tau)
            fields.append(step.inv().apply(EARTH))
            if w == 6.0:
                fast.append((t, t + length))
            attitude = attitude * Rotation.from_rotvec(axis * w * length)
            t += length
    stamps = np.concatenate(times)
    keep = stamps < seconds
    return stamps[keep], np.concatenate(fields)[keep], fast


def _uniform(rng, n):
    return Rotation.random(n, random_state=rng.integers(2**31)).apply(EARTH)


def _scalar_truth():
    return np.concatenate([MATRIX.ravel()[list(UPPER_INDEX)], OFFSET])


def test_memory_stays_at_the_cap_for_a_million_readings_in_batches():
    rng = np.random.default_rng(1)
    samples = SampleSet()
    nbytes = samples.nbytes
    batch = 10_000
    tracemalloc.start()
    try:
        for k in range(100):
            stamps = 5.0 * (k * batch + np.arange(batch))   # far apart: never "fast"
            samples.add_batch(_raw(_uniform(rng, batch), rng), stamps)
            if k == 9:
                after_ten = tracemalloc.get_traced_memory()[0]
        after_hundred = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert samples.counts['seen'] == 1_000_000
    assert 0.98 * samples.capacity <= len(samples) <= samples.capacity == 800
    assert samples.nbytes == nbytes
    assert abs(after_hundred - after_ten) < 64_000, (after_ten, after_hundred)


def test_uniform_random_rotations_give_coverage_one():
    rng = np.random.default_rng(2)
    samples = SampleSet()
    raw = _raw(_uniform(rng, 3000), rng)
    stamps = 5.0 * np.arange(3000)
    samples.add_batch(raw[:30], stamps[:30])
    early = samples.coverage()
    samples.add_batch(raw[30:], stamps[30:])
    cells = samples.coverage_cells()
    assert early < 0.7
    assert samples.coverage() == 1.0 and np.all(cells > 0) and cells.sum() == len(samples)
    assert samples.missing_directions() == []
    # The running centre is the hard iron (to a small fraction of the field).
    assert np.linalg.norm(samples.centre - OFFSET) < 0.02 * FIELD


def test_a_half_sphere_names_the_missing_half():
    rng = np.random.default_rng(3)
    field = _uniform(rng, 20000)
    field = field[field[:, 2] >= 0.0][:4000]   # the field never along the sensor's -z half
    samples = SampleSet()
    samples.add_batch(_raw(field, rng), 5.0 * np.arange(len(field)))
    missing = samples.missing_directions()
    labels = {m.label for m in missing}
    # The corners (+-x+-y-z) are 35 deg from the equator's samples: not missing at 40 deg.
    assert labels == {'-z', '+x-z', '-x-z', '+y-z', '-y-z'}
    first = missing[0]
    assert first.label == '-z' and 80.0 < first.nearest_deg <= 95.0
    angle = f'{first.nearest_deg:.0f}'
    # Field pointing down (northern site): the field along -z means +z up.
    assert samples.missing_directions(inclination_deg=65.0)[0].text == (
        f"point the sensor's +z axis up (no samples within {angle}° of the field along -z)")
    assert samples.missing_directions(inclination_deg=-65.0)[0].text.startswith(
        "point the sensor's -z axis up")
    assert first.text.startswith("point the sensor's -z axis along the field")
    assert 0.4 < samples.coverage() < 0.6


def test_fast_turning_readings_are_left_out():
    rng = np.random.default_rng(4)
    stamps, field, fast = hand_turning(rng, 120.0, fast_every=3)
    samples = SampleSet()
    samples.add_batch(_raw(field, rng), stamps)
    kept = samples.to_calibration_data().time
    window = samples.window
    inside = [(lo + window, hi) for lo, hi in fast]
    in_fast = sum(int(np.count_nonzero((stamps >= lo) & (stamps < hi))) for lo, hi in inside)
    assert in_fast > 300
    assert not any(np.any((kept >= lo) & (kept < hi)) for lo, hi in inside)
    assert samples.counts['fast'] >= in_fast
    assert np.all(samples.rate[samples.stamp > 0] <= samples.max_rate)


def test_noise_is_estimated_from_the_pauses():
    rng = np.random.default_rng(5)
    stamps, field, _ = hand_turning(rng, 120.0)
    for noise in (100e-9, 2e-9):
        samples = SampleSet()
        samples.add_batch(_raw(field, rng, noise), stamps)
        assert samples.noise_std() == pytest.approx(noise, rel=0.05)
        data = samples.to_calibration_data()
        assert_allclose(data.raw_std, samples.noise_std())
    # Quantized readings whose noise is below one step: no zero from the median.
    samples = SampleSet()
    step = 50e-9
    samples.add_batch(np.round(_raw(field, rng, 20e-9) / step) * step, stamps)
    assert 5e-9 < samples.noise_std() < 50e-9


def test_one_reading_at_a_time_keeps_what_batches_keep():
    rng = np.random.default_rng(6)
    stamps, field, _ = hand_turning(rng, 40.0, fast_every=4)
    raw = _raw(field, rng)
    raw[100] = np.nan                      # dropped, counted
    stamps = stamps.copy()
    stamps[200] = stamps[199]              # not after the previous one: dropped, counted
    one, batched = SampleSet(), SampleSet()
    kept = sum(one.add(r, t) for r, t in zip(raw, stamps))
    for lo in range(0, len(stamps), 777):
        batched.add_batch(raw[lo:lo + 777], stamps[lo:lo + 777])
    a, b = one.to_calibration_data(), batched.to_calibration_data()
    assert_allclose(a.time, b.time, rtol=0, atol=0)
    assert_allclose(a.raw, b.raw, rtol=0, atol=0)
    assert one.counts == batched.counts
    assert one.counts['non_finite'] == 1 and one.counts['out_of_order'] == 1
    assert one.noise_std() == batched.noise_std()
    assert kept >= len(one)


def test_a_fit_of_the_kept_samples_is_at_the_crlb_for_those_samples():
    truth = _scalar_truth()
    runs = 40
    z, ratios = [], []
    for rng_seed in range(runs):
        rng = np.random.default_rng(100 + rng_seed)
        stamps, field, _ = hand_turning(rng, 90.0, rate_hz=50.0)
        clean = _raw(field)
        samples = SampleSet()
        samples.add_batch(clean + NOISE * rng.standard_normal(clean.shape), stamps)
        data = samples.to_calibration_data()
        result = fit(data, model='linear12', method='scalar', field=FIELD, robust=False)
        assert result.success, result.message
        kept = np.searchsorted(stamps, data.time)
        assert_allclose(stamps[kept], data.time, rtol=0, atol=0)
        bound_data = samples.to_calibration_data()
        bound_data.raw = clean[kept]
        crlb = cramer_rao_bound(bound_data, 'linear12', 'scalar', truth, NOISE, field=FIELD)
        z.append((result.parameters - truth) / crlb)
        ratios.append(result.std / crlb)
    z, ratios = np.array(z), np.array(ratios)
    rms = np.sqrt(np.mean(z ** 2, axis=0))
    assert np.all(rms < 1.4) and 0.8 < np.sqrt(np.mean(z ** 2)) < 1.2, rms
    # The reported sigma (with the estimated noise) is the bound.
    assert np.all(np.abs(ratios - 1.0) < 0.1), ratios.min(axis=0)


def test_bad_arguments_are_refused():
    with pytest.raises(InputDataError, match='bands'):
        SampleSet(bands=2)
    with pytest.raises(InputDataError, match='max_rate'):
        SampleSet(max_rate_rad_s=0.05)
    samples = SampleSet()
    with pytest.raises(InputDataError, match='no samples'):
        samples.to_calibration_data()
    with pytest.raises(InputDataError, match='3 readings but 2 stamps'):
        samples.add_batch(np.zeros((3, 3)), [0.0, 1.0])
