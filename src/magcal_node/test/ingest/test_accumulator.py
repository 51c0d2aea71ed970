"""The step accumulator pairs readings with coil steps by stamp and reduces each step robustly."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from magcal_node.ingest.accumulator import (FieldCommandEvent, left_out_warnings,
                                            robust_mean, StepAccumulator)

SETTLE = 0.2
DWELL = 0.5
RATE = 100.0


def coil_events(fields, sequence_id=1, t0=1.0):
    """Return the announcements of a coil running ``fields``, then its end marker."""
    events = []
    n = len(fields)
    for k, field in enumerate(fields):
        start = t0 + k * (SETTLE + DWELL)
        events.append(FieldCommandEvent(start, k, n, tuple(field), False, sequence_id))
        events.append(FieldCommandEvent(start + SETTLE, k, n, tuple(field), True, sequence_id))
    events.append(FieldCommandEvent(t0 + n * (SETTLE + DWELL), n, n, (0.0, 0.0, 0.0), True,
                                    sequence_id))
    return events


def readings(fields, gain=2.0, noise=0.0, rng_seed=0, t0=1.0):
    """Return readings at RATE of a sensor with raw = gain * field (+ noise), and stamps."""
    rng = np.random.default_rng(rng_seed)
    # The sensor runs on a little after the end of the sequence, as a real one does.
    stamps = np.arange(t0, t0 + len(fields) * (SETTLE + DWELL) + 0.1, 1.0 / RATE) + 1e-4
    step = ((stamps - t0) // (SETTLE + DWELL)).astype(int)
    values = gain * np.asarray(fields + [(0.0, 0.0, 0.0)], dtype=float)[step]
    values += noise * rng.standard_normal((len(stamps), 3))
    settled = ((stamps - t0 - step * (SETTLE + DWELL)) >= SETTLE) & (step < len(fields))
    return stamps, values, step, settled


FIELDS = [(50e-6, 0, 0), (0, 50e-6, 0), (0, 0, 50e-6), (-50e-6, 0, 0)]


def session(stamps, values, fields=FIELDS, sequence_id=1, side=None, **options):
    """Return a StepAccumulator given the coil's announcements, ``side``, then the readings.

    ``side(acc)`` (if given) adds side-channel values (temperatures, scalar readings) before
    the readings; ``options`` configure the accumulator.
    """
    acc = StepAccumulator(**options)
    for event in coil_events(fields, sequence_id):
        acc.add_command(event)
    if side is not None:
        side(acc)
    for stamp, value in zip(stamps, values):
        acc.add_reading(stamp, value)
    return acc


class TestPairingByStamp:
    def test_each_step_is_the_mean_of_its_settled_readings(self):
        stamps, values, step, settled = readings(FIELDS, noise=1e-9)
        acc = session(stamps, values)
        assert acc.complete and acc.steps_seen == len(FIELDS)
        acc.finish()
        for k, sample in enumerate(acc.samples):
            expected = values[(step == k) & settled].mean(axis=0)
            assert_allclose(sample.raw_mean, expected, rtol=0, atol=1e-18)
            assert_allclose(sample.reference, FIELDS[k])
        assert acc.counts.settling == int(np.count_nonzero(~settled))
        assert acc.counts.used == int(np.count_nonzero(settled))

    def test_arrival_order_does_not_matter(self):
        stamps, values, _, _ = readings(FIELDS, noise=1e-9, rng_seed=3)
        ordered = session(stamps, values)
        # Readings first, commands after, readings shuffled: the same samples.
        shuffled = StepAccumulator()
        order = np.random.default_rng(1).permutation(len(stamps))
        for i in order:
            shuffled.add_reading(stamps[i], values[i])
        for event in coil_events(FIELDS):
            shuffled.add_command(event)
        assert shuffled.steps_seen == ordered.steps_seen == len(FIELDS)
        for a, b in zip(ordered.samples, shuffled.samples):
            assert_allclose(a.raw_mean, b.raw_mean, rtol=1e-15, atol=0)
            assert a.n_used == b.n_used

    def test_readings_before_the_first_command_are_not_used(self):
        acc = StepAccumulator()
        acc.add_reading(0.5, (1.0, 2.0, 3.0))
        for event in coil_events(FIELDS):
            acc.add_command(event)
        acc.finish()
        assert acc.counts.before_sequence == 1 and acc.steps_seen == 0

    def test_a_step_whose_readings_were_lost_is_listed_short(self):
        stamps, values, step, _ = readings(FIELDS)
        kept = (step != 1) & (step != 2)
        acc = session(stamps[kept], values[kept])
        assert acc.complete
        assert [s.step_index for s in acc.samples] == [0, 3]
        assert acc.steps_short == [1, 2]
        found = left_out_warnings(acc.counts, acc.first_time_jump, acc.steps_short,
                                  acc.steps_without_scalar, acc.min_readings_per_step, 'mag',
                                  scalar_reference=False)
        assert [w.code for w in found] == ['short_steps']
        assert '2 settled steps had fewer than 3 readings (first: step 1)' in found[0].text


class TestRobustReduction:
    def test_an_outlier_in_a_step_is_rejected_and_counted(self):
        stamps, values, step, settled = readings(FIELDS, noise=1e-9, rng_seed=5)
        spike = np.flatnonzero((step == 1) & settled)[3]
        values[spike] += 1e-6
        acc = session(stamps, values)
        assert acc.counts.outliers == 1
        clean = values[(step == 1) & settled]
        clean = np.delete(clean, 3, axis=0)
        assert_allclose(acc.samples[1].raw_mean, clean.mean(axis=0), rtol=0, atol=1e-18)

    def test_standard_error_of_the_mean(self):
        rng = np.random.default_rng(11)
        samples = 2e-9 * rng.standard_normal((40_000, 3))
        mean, sem, kept = robust_mean(samples)
        # A 4.5-sigma cut on three axes rejects ~2e-5 of normal samples.
        assert 40_000 - 10 <= kept <= 40_000
        assert_allclose(sem, 2e-9 / np.sqrt(40_000), rtol=0.02)
        assert_allclose(mean, 0.0, atol=5 * 2e-9 / np.sqrt(40_000))

    def test_non_finite_readings_are_counted_not_used(self):
        acc = StepAccumulator()
        assert not acc.add_reading(1.0, (np.nan, 0.0, 0.0))
        assert not acc.add_reading(np.inf, (0.0, 0.0, 0.0))
        assert acc.counts.nonfinite == 2


class TestCompletion:
    def test_complete_only_once_the_readings_pass_the_end_marker(self):
        stamps, values, _, _ = readings(FIELDS)
        acc = StepAccumulator()
        for event in coil_events(FIELDS):
            acc.add_command(event)
        end = coil_events(FIELDS)[-1].stamp
        for stamp, value in zip(stamps, values):
            if stamp >= end:
                break
            acc.add_reading(stamp, value)
        # The marker is known but readings of the last step may still be in flight.
        assert not acc.complete and acc.steps_seen == len(FIELDS) - 1
        acc.add_reading(end + 0.01, values[-1])
        assert acc.complete and acc.steps_seen == len(FIELDS)

    def test_lagging_readings_still_make_whole_steps(self):
        # Every command arrives before any reading (readings lag by the whole sequence).
        stamps, values, step, settled = readings(FIELDS, noise=1e-9, rng_seed=4)
        acc = session(stamps, values)
        assert acc.steps_seen == len(FIELDS)
        assert [s.n_used for s in acc.samples] == [
            int(np.count_nonzero((step == k) & settled)) for k in range(len(FIELDS))]
        assert acc.counts.stale == 0

    def test_late_readings_of_a_closed_step_are_stale(self):
        stamps, values, _, _ = readings(FIELDS)
        acc = session(stamps, values)
        before = acc.samples[0].raw_mean.copy()
        assert not acc.add_reading(1.5, (9.0, 9.0, 9.0))
        assert acc.counts.stale == 1
        assert_allclose(acc.samples[0].raw_mean, before)


class TestSequenceLifecycle:
    def test_a_restarted_sequence_starts_from_nothing(self):
        stamps, values, _, _ = readings(FIELDS)
        acc = session(stamps, values)
        assert acc.steps_seen == 4
        acc.add_command(FieldCommandEvent(100.0, 0, 4, FIELDS[0], False, 2))
        assert acc.steps_seen == 0 and not acc.complete and acc.sequence_id == 2

    def test_memory_is_one_step_of_readings(self):
        fields = [tuple(50e-6 * v) for v in np.eye(3)] * 100
        stamps, values, _, _ = readings(fields)
        acc = StepAccumulator()
        events = coil_events(fields)
        e = 0
        most_pending = 0
        for stamp, value in zip(stamps, values):
            while e < len(events) and events[e].stamp <= stamp:
                acc.add_command(events[e])
                e += 1
            acc.add_reading(stamp, value)
            most_pending = max(most_pending, acc.open_readings)
        for event in events[e:]:
            acc.add_command(event)
        assert acc.steps_seen == 300
        assert most_pending <= RATE * DWELL + 1

    def test_other_sensor_frames_are_rejected(self):
        acc = StepAccumulator(frame_id='mag_a')
        assert acc.add_reading(1.0, (1.0, 0.0, 0.0), 'mag_a')
        assert not acc.add_reading(1.0, (1.0, 0.0, 0.0), 'mag_b')
        assert acc.counts.other_frame == 1

    def test_to_calibration_data_carries_references_and_errors(self):
        stamps, values, _, _ = readings(FIELDS, noise=1e-9, rng_seed=2)
        acc = session(stamps, values)
        data = acc.to_calibration_data(frame_id='mag')
        assert data.raw.shape == (4, 3)
        assert_allclose(data.reference_vector, FIELDS)
        assert data.raw_std is not None and np.all(data.raw_std > 0)
        assert data.frame_id == 'mag'

    def test_the_fit_carries_the_frame_the_coil_stamps_its_commands_in(self):
        """The reference frame comes from FieldCommand.header.frame_id through the event."""
        from types import SimpleNamespace

        from magcal_node.calibration import fit
        from magcal_node.ingest.messages import field_command_event

        directions = np.vstack([np.eye(3), -np.eye(3), np.ones((1, 3)) / np.sqrt(3)])
        fields = [tuple(50e-6 * v) for v in directions]
        stamps, values, _, _ = readings(fields, noise=1e-9, rng_seed=3)
        acc = StepAccumulator()
        for e in coil_events(fields):
            sec, nanosec = divmod(round(e.stamp * 1e9), 10**9)
            header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec),
                                     frame_id='coil_a')
            field = SimpleNamespace(x=e.field[0], y=e.field[1], z=e.field[2])
            acc.add_command(field_command_event(SimpleNamespace(
                header=header, step_index=e.step_index, step_count=e.step_count, field=field,
                settled=e.settled, sequence_id=e.sequence_id)))
        for stamp, value in zip(stamps, values):
            acc.add_scalar(stamp, 50e-6, 1e-20)
            acc.add_reading(stamp, value, 'mag')
        result = fit(acc.to_calibration_data(), method='vector')
        assert result.success and result.reference_frame_id == 'coil_a'
        # Against a scalar reference the coil's frame is no frame of the result.
        assert acc.to_calibration_data(reference='scalar').reference_frame_id == ''


class TestSideChannels:
    @staticmethod
    def side_channels(acc, scalar_until=None):
        """Add 10 Hz temperatures and scalar readings over the whole sequence."""
        for stamp in np.arange(0.0, 5.0, 0.1):
            acc.add_temperature('sensor', stamp, 20.0 + stamp)
            acc.add_temperature('electronics', stamp, 30.0)
            if scalar_until is None or stamp < scalar_until:
                acc.add_scalar(stamp, 50e-6 + 1e-9 * stamp)

    def run(self, scalar_until=None):
        stamps, values, _, _ = readings(FIELDS, noise=1e-9, rng_seed=8)
        return session(stamps, values,
                       side=lambda acc: self.side_channels(acc, scalar_until))

    def test_step_temperatures_are_the_means_over_the_step(self):
        acc = self.run()
        data = acc.to_calibration_data()
        for sample, t_s in zip(acc.samples, data.temperature_sensor):
            inside = np.arange(0.0, 5.0, 0.1)
            window = inside[(inside >= sample.time - 0.25) & (inside <= sample.time + 0.25)]
            assert_allclose(t_s, np.mean(20.0 + window), atol=0.06)
        assert_allclose(data.temperature_electronics, 30.0)

    def test_scalar_reference_replaces_the_vector(self):
        data = self.run().to_calibration_data(reference='scalar')
        assert data.reference_vector is None
        assert data.reference_scalar.shape == (len(FIELDS),)
        assert np.all(np.abs(data.reference_scalar - 50e-6) < 5e-9)

    def test_steps_without_a_scalar_reference_are_left_out_and_named(self):
        acc = self.run(scalar_until=2.2)
        data = acc.to_calibration_data(reference='scalar')
        # Steps start every 0.7 s from t = 1 s: steps 2 and 3 settle after 2.6 s.
        assert acc.steps_without_scalar == [2, 3]
        assert data.raw.shape == (2, 3)

    def test_side_channel_values_arriving_after_their_step_closed_still_count(self):
        # The readings first, then temperatures and scalar readings (their own topics lag):
        # the result must equal that of the side channels arriving first.
        stamps, values, _, _ = readings(FIELDS, noise=1e-9, rng_seed=8)
        late = session(stamps, values)
        self.side_channels(late)
        assert late.complete
        got = late.to_calibration_data(reference='scalar')
        want = self.run().to_calibration_data(reference='scalar')
        assert late.steps_without_scalar == []
        assert_allclose(got.reference_scalar, want.reference_scalar, rtol=0, atol=0)
        assert_allclose(got.temperature_sensor, want.temperature_sensor, rtol=0, atol=0)

    def test_the_scalar_reference_std_is_its_stated_noise_over_root_n(self):
        # Two readings of 0.1 nT noise inside each step's settled window (the readings run
        # from 0.2 s after a step's start to its end, 0.5 s later).
        stamps, values, _, _ = readings(FIELDS, noise=1e-9, rng_seed=8)

        def two_per_step(acc, *variance):
            for k in range(len(FIELDS)):
                start = 1.0 + k * (SETTLE + DWELL) + SETTLE
                for stamp in (start + 0.1, start + 0.35):
                    acc.add_scalar(stamp, 50e-6, *variance)
        stated = session(stamps, values, side=lambda acc: two_per_step(acc, (0.1e-9) ** 2))
        data = stated.to_calibration_data(reference='scalar')
        assert_allclose(data.reference_std, 0.1e-9 / np.sqrt(2.0), rtol=1e-12)
        # Without stated variances there is no reference std (the fit estimates the noise).
        plain = session(stamps, values, side=two_per_step)
        assert plain.to_calibration_data(reference='scalar').reference_std is None

    def test_complete_waits_for_lagging_side_channels_but_not_for_stopped_ones(self):
        stamps, values, _, _ = readings(FIELDS, noise=1e-9, rng_seed=8)
        end = 1.0 + len(FIELDS) * (SETTLE + DWELL)
        early = np.arange(0.0, end - 1.0, 0.1)
        acc = session(stamps, values, side=lambda acc: [
            acc.add_temperature('sensor', stamp, 20.0) for stamp in early])
        # Every reading is in, but the temperatures have not reached the end yet.
        assert not acc.complete
        acc.add_temperature('sensor', end + 0.05, 20.0)
        assert acc.complete
        stopped = session(stamps, values,
                          side=lambda acc: acc.add_temperature('electronics', end - 6.0, 30.0))
        assert stopped.complete
