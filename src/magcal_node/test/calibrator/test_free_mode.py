"""The calibration node's free mode without ROS: reference, samples, scalar series, coil hint."""

from __future__ import annotations

import math

import numpy as np
import pytest

from magcal_node.calibration import fit, MagcalError
from magcal_node.calibrator.free_mode import (CoilWatch, free_reference, FreeReference,
                                              FreeSamples, ScalarSeries)
from magcal_node.ingest.journal import JournalWriter, read_journal, replay

NAN = math.nan


def test_a_constant_modulus_or_a_site_or_an_error():
    ref = free_reference('field', 50e-6, NAN, NAN, 0.0, '', 65.0)
    assert (ref.kind, ref.field_T, ref.inclination_deg) == ('field', 50e-6, 65.0)
    igrf = free_reference('field', 0.0, 55.625, 11.672, 80.0, '2026-06-01', NAN)
    assert 49e-6 < igrf.field_T < 52e-6          # IGRF-14 in Denmark: ~50.5 uT
    assert 65.0 < igrf.inclination_deg < 75.0    # dip ~70 deg down there
    with pytest.raises(MagcalError, match='field_T'):
        free_reference('field', 0.0, NAN, NAN, 0.0, '', NAN)


def test_the_scalar_series_interpolates_one_mean_per_second_and_stays_bounded():
    series = ScalarSeries(max_bins=100)
    for k in range(1000):
        series.add(0.1 * k, 50e-6 + 1e-9 * 0.1 * k)    # 1 nT/s drift over 100 s
    assert series.count == 1000
    assert series.at(np.array([50.0]))[0] == pytest.approx(50e-6 + 50e-9, abs=1e-12)
    for k in range(1000, 30000):
        series.add(0.1 * k, 50e-6)
    assert len(series._bins) <= 100


def test_free_samples_fit_a_turned_sensor_at_its_offset():
    rng = np.random.default_rng(5)
    offset = np.array([3e-6, -2e-6, 1e-6])
    free = FreeSamples(FreeReference('field', 50e-6))
    assert 'no magnetometer readings' in free.missing()
    u = rng.normal(size=(4000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    # Slowly: consecutive directions are close (a smooth path), stamps 10 ms apart.
    path = np.cumsum(0.02 * u, axis=0)
    path = path / np.linalg.norm(path, axis=1, keepdims=True)
    walk = np.array([np.cos(np.arange(4000) * 0.004), np.sin(np.arange(4000) * 0.004),
                     np.sin(np.arange(4000) * 0.0011)]).T + 0.3 * path
    walk /= np.linalg.norm(walk, axis=1, keepdims=True)
    for k, v in enumerate(walk):
        free.add_reading(0.01 * k, 50e-6 * v + offset + rng.normal(scale=20e-9, size=3), 'imu')
    free.add_reading(100.0, np.zeros(3), 'other')
    assert free.other_frame == 1 and free.missing() is None
    result = fit(free.data(), method='scalar', field=50e-6)
    assert np.allclose(result.offset, offset, atol=5 * max(result.std[-3:]))
    assert 'kept' in free.status_text()


def test_a_free_mode_journal_replays_through_the_one_replay_and_honours_a_reset(tmp_path):
    """A restarted free-mode node rebuilds its samples from the journal, as a coil one does.

    Readings before a reset marker are forgotten; temperatures and coil announcements (which
    free mode journals but does not use) are passed over; the first frame is adopted.
    """
    path = tmp_path / 'free.journal'
    journal = JournalWriter(path)
    for k in range(50):
        journal.reading(0.01 * k, (1e-6 * k, 0.0, 50e-6), 'old')
    journal.scalar(0.2, 50e-6)
    journal.reset()
    for k in range(30):
        journal.reading(1.0 + 0.01 * k, (50e-6 * math.cos(0.1 * k), 50e-6 * math.sin(0.1 * k),
                                         0.0), 'imu')
        journal.temperature('sensor', 1.0 + 0.01 * k, 21.5)
    journal.reading(2.0, (0.0, 0.0, 50e-6), 'other')
    journal.scalar(1.1, 50.1e-6, 1e-18)
    journal.close()
    free = FreeSamples(FreeReference('scalar', 50e-6))
    kinds = list(replay(read_journal(path).records, free))
    assert kinds.count('x') == 1 and kinds.count('t') == 30
    assert free.readings == 31 and free.other_frame == 1
    assert free.samples.frame_id == 'imu'
    assert free.scalar.count == 1


def test_the_coil_hint_comes_after_readings_without_a_command_publisher():
    watch = CoilWatch(after_s=10.0)
    assert watch.hint(0.0, 100, 0, False) == ''
    assert watch.hint(9.0, 200, 0, False) == ''
    assert 'steps:=free' in watch.hint(10.5, 300, 0, False)
    assert watch.hint(11.0, 300, 1, False) == ''           # a coil appeared
    assert watch.hint(30.0, 300, 0, True) == ''            # commands were seen


@pytest.mark.parametrize('argv, words', [
    (['calibrate'], 'give the field modulus'),
    (['calibrate', '--field', '50uT', '--coverage', '1.5'], '--coverage must be in (0, 1]'),
    (['calibrate', '--field', 'igrf'], '--field igrf needs the site'),
    (['calibrate', '--field', '50uT', '--site', '55,11'], 'apply to --field igrf only'),
    (['calibrate', '--field', '50uT', '--inclination', '95'], 'within -90..90'),
])
def test_calibrate_refuses_bad_options_in_one_line_before_it_joins_ros(argv, words, capsys):
    from magcal_node.cli import main

    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
