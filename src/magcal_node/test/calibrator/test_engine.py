"""The calibration node's engine without ROS: inputs, autofit, get, reset, save, the journal."""

from __future__ import annotations

import dataclasses
import logging
import subprocess
import sys

import numpy as np
import pytest

from magcal_node.calibration import load_calibration
from magcal_node.calibrator.engine import (CalibrationEngine, FIT_STARTED,
                                           WAIT_FOR_SIDE_CHANNELS)
from magcal_node.calibrator.free_mode import free_reference, FreeSamples
from magcal_node.calibrator.settings import SaveRefused
from magcal_node.ingest.accumulator import FieldCommandEvent

SETTLE, DWELL, RATE = 0.2, 0.5, 50.0
#: A sensor with soft and hard iron: raw = A B + b [T].
A = np.array([[1.05, 0.02, -0.01], [0.0, 0.97, 0.03], [0.0, 0.0, 1.02]])
B_OFFSET = np.array([2e-6, -1.5e-6, 0.8e-6])
NOISE_T = 5e-9


def directions(n=26, rng_seed=3):
    """Return ``n`` seeded unit directions spread over the sphere."""
    v = np.random.default_rng(rng_seed).standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def coil_session(fields, rng_seed=0, t0=1.0):
    """Return the coil's announcements and the sensor's (stamps, raw) of a sequence."""
    n = len(fields)
    events = []
    for k, field in enumerate(fields):
        start = t0 + k * (SETTLE + DWELL)
        events.append(FieldCommandEvent(start, k, n, tuple(field), False, 1))
        events.append(FieldCommandEvent(start + SETTLE, k, n, tuple(field), True, 1))
    events.append(FieldCommandEvent(t0 + n * (SETTLE + DWELL), n, n, (0.0, 0.0, 0.0), True, 1))
    stamps = np.arange(t0, t0 + n * (SETTLE + DWELL) + 0.1, 1.0 / RATE) + 1e-4
    step = np.minimum(((stamps - t0) // (SETTLE + DWELL)).astype(int), n)
    field = np.vstack([fields, np.zeros((1, 3))])[step]
    raw = field @ A.T + B_OFFSET
    raw += NOISE_T * np.random.default_rng(rng_seed).standard_normal(raw.shape)
    return events, stamps, raw


@pytest.fixture
def session():
    return coil_session(50e-6 * directions())


def feed(engine, events, stamps, raw):
    """Give the engine the coil's announcements, then the readings in batches of 50."""
    for event in events:
        engine.add_command(event)
    out = []
    for i in range(0, len(stamps), 50):
        out.append(engine.add_readings(stamps[i:i + 50], raw[i:i + 50],
                                       ['mag'] * len(stamps[i:i + 50])))
    return out


def test_the_engine_imports_no_rclpy():
    code = ('import sys, magcal_node.calibrator.engine; '
            "sys.exit(1 if any(m.split('.')[0] == 'rclpy' for m in sys.modules) else 0)")
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0


def test_a_completed_sequence_fits_a_candidate_that_get_puts_in_use(session):
    results = []
    engine = CalibrationEngine(on_result=lambda result, message: results.append(result))
    feed(engine, *session)
    assert engine.status().steps_seen == 26
    assert engine.autofit() == FIT_STARTED
    assert engine.autofit() is None                 # once per sequence
    ok, _ = engine.wait(engine.start_fit())         # the running fit, not a second one
    assert ok and results and engine.candidate is results[0]
    assert engine.in_use is None and engine.correction is None   # a candidate only
    answer = engine.get()
    assert answer.success and answer.result is engine.candidate is engine.in_use
    result = engine.in_use
    # M = A^-1 and b within 5 sigma of the truth
    truth = np.concatenate([np.linalg.inv(A)[np.triu_indices(3)], B_OFFSET])
    names = list(result.parameter_names)
    fitted = np.array([result.parameters[names.index(n)] for n in
                       ('M_xx', 'M_xy', 'M_xz', 'M_yy', 'M_yz', 'M_zz', 'b_x', 'b_y', 'b_z')])
    std = np.array([result.std[names.index(n)] for n in
                    ('M_xx', 'M_xy', 'M_xz', 'M_yy', 'M_yz', 'M_zz', 'b_x', 'b_y', 'b_z')])
    assert result.method == 'vector' and np.all(np.abs(fitted - truth) < 5 * std)
    # the next readings come back with the correction in use and which of them it applies to
    _, stamps, raw = session
    correction, keep = engine.add_readings(stamps[:3], raw[:3], ['mag', 'other', 'mag'])
    assert correction is engine.correction and keep.tolist() == [True, False, True]
    status = engine.status()
    assert status.state == 'done' and status.running_residual == result.residual_rms


def test_a_fit_without_readings_says_what_is_missing_and_stays_waiting():
    engine = CalibrationEngine(topics={'magnetic_field': '/ns/magnetic_field'})
    answer = engine.get()
    assert not answer.success and answer.result is None
    assert answer.text == 'no magnetometer readings received yet on /ns/magnetic_field'
    assert engine.state == ('waiting', answer.text)


def test_the_fit_waits_for_side_channels_the_readings_passed(session):
    events, stamps, raw = session
    engine = CalibrationEngine()
    end = events[-1].stamp
    # a temperature channel that was alive just before the end, and has not passed it
    engine.add_temperatures('sensor', [(end - 2.0, 21.0), (end - 1.0, 21.0)])
    feed(engine, events, stamps, raw)
    assert engine.autofit() == WAIT_FOR_SIDE_CHANNELS
    assert engine.autofit(waited=True) == FIT_STARTED
    assert engine.autofit(waited=True) is None


def test_reset_forgets_the_samples_the_candidate_and_the_calibration_in_use(session):
    engine = CalibrationEngine()
    feed(engine, *session)
    assert engine.get().success
    engine.reset()
    status = engine.status()
    assert (engine.candidate, engine.in_use, engine.correction) == (None, None, None)
    assert (status.state, status.steps_seen, status.samples) == ('waiting', 0, 0)


def test_save_refuses_before_a_calibration_is_in_use_then_writes_it(session, tmp_path):
    engine = CalibrationEngine()
    feed(engine, *session)
    with pytest.raises(SaveRefused, match='no calibration in use'):
        engine.save(tmp_path, 'cal.yaml')
    with pytest.raises(SaveRefused, match='not a plain file name'):
        engine.save(tmp_path, '../cal.yaml')
    assert engine.get().success
    (tmp_path / 'link.yaml').symlink_to(tmp_path / 'elsewhere.yaml')
    with pytest.raises(SaveRefused, match='symbolic link'):
        engine.save(tmp_path, 'link.yaml')
    assert not (tmp_path / 'elsewhere.yaml').exists()
    path, saved = engine.save(tmp_path, 'cal.yaml')
    assert path == (tmp_path / 'cal.yaml').resolve() and saved is engine.in_use
    np.testing.assert_array_equal(load_calibration(path).matrix, saved.matrix)


def test_a_new_engine_resumes_from_the_journal_with_every_count(session, tmp_path):
    journal = str(tmp_path / 'node.journal')
    first = CalibrationEngine()
    first.open_journal(journal, '/calibration_node')
    events, stamps, raw = session
    half = len(stamps) // 2
    feed(first, events, stamps[:half], raw[:half])
    first.add_temperatures('sensor', [(1.5, 21.0), (2.5, 21.5)])
    before = first.status()          # flushes the journal first
    first.close()

    second = CalibrationEngine()
    second.open_journal(journal, '/calibration_node')
    after = second.status()
    assert after.samples > 0 and after.temperature_readings == 2
    assert after.message.startswith('resumed from the journal (')
    counts = before.message[before.message.index('('):]
    assert after == dataclasses.replace(before, message=f'resumed from the journal {counts}')
    second.close()


def test_the_engine_logs_through_the_logger_it_is_given(session, caplog):
    engine = CalibrationEngine(log=logging.getLogger('engine'))
    with caplog.at_level(logging.INFO, logger='engine'):
        feed(engine, *session)
        engine.fit()
    assert any(r.message.startswith('fit linear12/vector: ') for r in caplog.records)


def test_free_mode_fits_hand_turned_readings_against_the_modulus():
    # a sensor turned slowly along a spiral over the sphere, 50 Hz for 200 s
    n = 10_000
    z = np.linspace(-0.98, 0.98, n)
    phi = np.linspace(0.0, 30 * np.pi, n)
    unit = np.column_stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi),
                            z])
    raw = 50e-6 * unit @ A.T + B_OFFSET
    raw += NOISE_T * np.random.default_rng(5).standard_normal(raw.shape)
    stamps = 1.0 + np.arange(n) / RATE
    free = FreeSamples(free_reference('field', 50e-6, np.nan, np.nan, 0.0, '', np.nan))
    engine = CalibrationEngine(free=free)
    assert engine.mode == 'free'
    events, _, _ = coil_session(50e-6 * directions(6))
    for event in events:           # a coil's announcements are no samples in free mode
        engine.add_command(event)
    for i in range(0, n, 100):
        engine.add_readings(stamps[i:i + 100], raw[i:i + 100], ['mag'] * len(stamps[i:i + 100]))
    status = engine.status()
    assert status.steps_seen == 0 and status.samples == len(free.samples) > 0
    assert len(status.coverage_cells) == 48 and status.coverage > 0.9
    answer = engine.get()
    assert answer.success and answer.result.method == 'scalar'
    # the modulus fit determines M up to a rotation: |M (raw - b)| is the modulus again
    corrected = answer.result.calibrate(raw)
    assert abs(np.median(np.linalg.norm(corrected, axis=1)) / 50e-6 - 1.0) < 1e-4
    np.testing.assert_allclose(answer.result.offset, B_OFFSET, atol=5e-8)
