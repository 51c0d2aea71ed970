"""The sample journal: exact replay, torn last frames, a writer killed with SIGKILL, magcal fit."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from magcal_node.cli import main as magcal
from magcal_node.ingest import journal as journal_module, load_samples
from magcal_node.ingest.accumulator import FieldCommandEvent, StepAccumulator
from magcal_node.ingest.journal import (JournalError, JournalWriter, load_journal, read_journal,
                                        replay)

MATRIX = np.array([[1.002, 0.001, -0.002], [0.0, 0.998, 0.001], [0.0, 0.0, 1.001]])
OFFSET = np.array([210e-9, -150e-9, 80e-9])


def session_events(steps=24, per_step=20, rng_seed=0, field=50e-6, sequence_id=7):
    """Yield ('c', event) / ('r', stamp, raw, frame) / ('t', ...) / ('s', ...) of a session."""
    rng = np.random.default_rng(rng_seed)
    directions = rng.normal(size=(steps, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    t = 100.0
    for i, direction in enumerate(directions):
        ref = tuple(field * direction)
        yield 'c', FieldCommandEvent(t, i, steps, ref, False, sequence_id)
        yield 'c', FieldCommandEvent(t + 0.1, i, steps, ref, True, sequence_id)
        raw = np.linalg.solve(MATRIX, np.array(ref)) + OFFSET
        for k in range(per_step):
            stamp = t + 0.01 * k
            noisy = raw + rng.normal(scale=1e-9, size=3)
            if k == 3:
                noisy[1] = float('nan')
            yield 'r', stamp, noisy, 'mag'
        yield 't', 'sensor', t + 0.05, 21.0 + 0.01 * i
        yield 's', t + 0.15, field, (0.1e-9) ** 2
        t += per_step * 0.01
    yield 'c', FieldCommandEvent(t, steps, steps, (0.0, 0.0, 0.0), False, sequence_id)
    yield 'r', t + 0.01, raw, 'mag'


def feed(events, accumulator, journal=None):
    for event in events:
        kind = event[0]
        if kind == 'c':
            if journal:
                journal.command(event[1])
            accumulator.add_command(event[1])
        elif kind == 'r':
            if journal:
                journal.reading(event[1], event[2], event[3])
            if not accumulator.frame_id:
                accumulator.frame_id = event[3]
            accumulator.add_reading(event[1], event[2], event[3])
        elif kind == 't':
            if journal:
                journal.temperature(event[1], event[2], event[3])
            accumulator.add_temperature(event[1], event[2], event[3])
        else:
            if journal:
                journal.scalar(*event[1:])
            accumulator.add_scalar(*event[1:])


def same_state(a: StepAccumulator, b: StepAccumulator) -> None:
    assert a.counts == b.counts
    assert len(a.samples) == len(b.samples)
    for x, y in zip(a.samples, b.samples):
        assert x.step_index == y.step_index
        assert np.array_equal(x.raw_mean, y.raw_mean)
        assert x.temperature_sensor == y.temperature_sensor
        assert x.reference_scalar == y.reference_scalar
        assert x.reference_scalar_std == y.reference_scalar_std


def test_replay_rebuilds_the_accumulator_bit_for_bit(tmp_path):
    path = tmp_path / 'node.journal'
    journal = JournalWriter(path, {'outlier_cut': 4.5})
    direct = StepAccumulator()
    events = list(session_events())
    feed(events[: len(events) // 2], direct, journal)
    journal.flush()
    feed(events[len(events) // 2:], direct, journal)
    journal.close()
    contents = read_journal(path)
    assert contents.dropped_bytes == 0 and contents.header == {'outlier_cut': 4.5}
    again = StepAccumulator()
    kinds = list(replay(contents.records, again))
    assert kinds.count('r') == direct.counts.readings
    same_state(direct, again)
    assert direct.counts.nonfinite == 24 and direct.steps_seen == 24


def test_a_torn_last_frame_is_dropped_and_the_writer_continues_after_it(tmp_path):
    path = tmp_path / 'node.journal'
    journal = JournalWriter(path)
    events = list(session_events(steps=12))
    direct = StepAccumulator()
    feed(events[:200], direct, journal)
    journal.close()
    whole = path.stat().st_size
    with open(path, 'ab') as handle:  # a crash in the middle of a frame
        handle.write(b'1234abcd [["r",1.0,2.0')
    contents = read_journal(path)
    assert contents.valid_bytes == whole and contents.dropped_bytes == 22
    journal = JournalWriter(path)
    assert journal.resumed.dropped_bytes == 22
    resumed = StepAccumulator()
    list(replay(journal.resumed.records, resumed))
    same_state(direct, resumed)
    feed(events[200:], direct, journal)
    feed(events[200:], resumed)
    journal.close()
    final = StepAccumulator()
    list(replay(read_journal(path).records, final))
    same_state(direct, final)
    same_state(direct, resumed)


def test_a_corrupted_frame_ends_the_journal_there(tmp_path):
    path = tmp_path / 'node.journal'
    journal = JournalWriter(path)
    for i in range(3):
        journal.reading(float(i), (1.0, 2.0, 3.0), 'mag')
        journal.flush()
    journal.close()
    lines = path.read_bytes().splitlines(keepends=True)
    lines[2] = lines[2].replace(b'1.0', b'9.0')  # a flipped byte: the CRC no longer matches
    path.write_bytes(b''.join(lines))
    contents = read_journal(path)
    assert [r[1] for r in contents.records] == [0.0]
    assert contents.dropped_bytes == len(lines[2]) + len(lines[3])


def test_reset_marker_forgets_what_came_before(tmp_path):
    path = tmp_path / 'node.journal'
    journal = JournalWriter(path)
    events = list(session_events(steps=12))
    feed(events, StepAccumulator(), journal)
    journal.reset()
    journal.reading(1.0, (1e-6, 2e-6, 3e-6), 'mag')
    journal.close()
    again = StepAccumulator()
    list(replay(read_journal(path).records, again))
    assert again.counts.readings == 1 and again.steps_seen == 0


WRITER = textwrap.dedent("""
    import sys
    from magcal_node.ingest.journal import JournalWriter
    journal = JournalWriter(sys.argv[1])
    i = 0
    while True:
        for _ in range(50):
            journal.reading(float(i), (1e-6 * i, 2e-6, 3e-6), 'mag')
            i += 1
        journal.flush()
        print(i, flush=True)
""")


def test_a_writer_killed_with_sigkill_keeps_every_flushed_record(tmp_path):
    path = tmp_path / 'killed.journal'
    proc = subprocess.Popen([sys.executable, '-c', WRITER, str(path)], stdout=subprocess.PIPE,
                            text=True)
    acknowledged = 0
    try:
        while acknowledged < 20_000:
            line = proc.stdout.readline()
            assert line, 'the writer died'
            acknowledged = int(line)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    contents = read_journal(path)
    stamps = [r[1] for r in contents.records]
    # Every record flushed before the last acknowledgement is there, in order, and nothing
    # else than whole frames.
    assert len(stamps) >= acknowledged
    assert stamps == [float(i) for i in range(len(stamps))]
    assert len(stamps) % 50 == 0


def test_fit_of_a_journal_through_load_samples_and_the_cli(tmp_path, capsys):
    path = tmp_path / 'node.journal'
    journal = JournalWriter(path)
    feed(session_events(steps=30), StepAccumulator(), journal)
    journal.close()
    data = load_samples(path)
    assert data.n_samples == 30
    assert magcal(['fit', str(path), '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    assert result['success'] and result['n_samples'] == 30
    assert np.allclose([result['parameters'][f'b_{a}'] for a in 'xyz'], OFFSET, atol=2e-9)


def test_fit_of_a_journal_cut_mid_step_uses_the_open_step(tmp_path):
    path = tmp_path / 'node.journal'
    journal = JournalWriter(path)
    events = list(session_events(steps=30))
    # Stop in the middle of the readings of step 20 (a node killed there).
    cut = [i for i, e in enumerate(events) if e[0] == 'c' and e[1].step_index == 20
           and e[1].settled][0] + 16
    feed(events[:cut], StepAccumulator(), journal)
    journal.close()
    assert load_journal(path).n_samples == 21


@pytest.mark.parametrize('content, message', [
    (b'hello world\nsecond line\n', 'not a magcal journal'),
    (b'bx,by,bz\n1,2,3\n', 'not a magcal journal'),
])
def test_a_file_that_is_no_journal_is_refused(tmp_path, content, message):
    path = tmp_path / 'bad.journal'
    path.write_bytes(content)
    with pytest.raises(JournalError, match=message):
        read_journal(path)
    with pytest.raises(JournalError, match=message):
        JournalWriter(path)


def test_an_empty_journal_file_has_no_steps(tmp_path, capsys):
    path = tmp_path / 'empty.journal'
    path.write_bytes(b'')
    assert magcal(['fit', str(path)]) == 1
    assert 'no settled coil step' in capsys.readouterr().err


def test_journal_paths_that_are_no_files_do_not_hang(tmp_path):
    fifo = tmp_path / 'fifo.journal'
    os.mkfifo(fifo)
    start = time.monotonic()
    with pytest.raises(JournalError, match='not a regular file'):
        read_journal(fifo)
    with pytest.raises(JournalError, match='is a directory'):
        read_journal(tmp_path)
    with pytest.raises(JournalError, match='does not exist'):
        JournalWriter(tmp_path / 'missing' / 'x.journal')
    link = tmp_path / 'link.journal'
    link.symlink_to(tmp_path / 'elsewhere.journal')
    with pytest.raises(JournalError):
        JournalWriter(link)
    assert not (tmp_path / 'elsewhere.journal').exists()
    assert time.monotonic() - start < 60  # i.e. returned at all


def test_journal_without_reset_record_keeps_kinds_unknown_to_an_older_reader(tmp_path):
    path = tmp_path / 'future.journal'
    journal = JournalWriter(path)
    journal._buffer.append(['z', 'a record kind of a newer version'])
    journal.reading(1.0, (1e-6, 2e-6, 3e-6), 'mag')
    journal.close()
    acc = StepAccumulator()
    assert list(replay(read_journal(path).records, acc)) == ['r']
    assert isinstance(pathlib.Path(path), pathlib.Path)


def test_the_coils_frame_id_survives_the_journal_and_older_journals_still_load(tmp_path):
    """A 'c' record keeps the coil's frame; one written before it did (9 fields) still loads."""
    events = [(e[0], FieldCommandEvent(*dataclasses.astuple(e[1])[:6], frame_id='coil'))
              if e[0] == 'c' else e for e in session_events()]
    path = tmp_path / 'node.journal'
    journal = JournalWriter(path)
    feed(events, StepAccumulator(), journal)
    journal.close()
    data = load_journal(path)
    assert data.reference_frame_id == 'coil'
    records = read_journal(path).records
    assert all(len(r) == 10 and r[9] == 'coil' for r in records if r[0] == 'c')
    old = tmp_path / 'old.journal'
    writer = JournalWriter(old)
    writer._buffer.extend(r[:9] if r[0] == 'c' else r for r in records)
    writer.close()
    old_data = load_journal(old)
    assert old_data.reference_frame_id == ''
    assert np.array_equal(old_data.raw, data.raw)


def test_the_writer_owns_its_fsync_thread_and_close_stops_it(tmp_path, monkeypatch):
    journal = JournalWriter(tmp_path / 'synced.journal')
    synced = threading.Event()
    real_fsync = os.fsync

    def fsync(fd):
        real_fsync(fd)
        synced.set()

    monkeypatch.setattr(journal_module.os, 'fsync', fsync)
    journal.start_syncing(0.01, on_error=lambda err: None)
    thread = next(t for t in threading.enumerate() if t.name == 'journal-sync')
    journal.reading(1.0, (1e-6, 2e-6, 3e-6), 'mag')
    journal.flush()
    assert synced.wait(timeout=30), 'the sync thread never fsynced'
    with pytest.raises(JournalError, match='synced already'):
        journal.start_syncing(0.01, on_error=lambda err: None)
    journal.close()
    assert not thread.is_alive()
    assert read_journal(tmp_path / 'synced.journal').records == [
        ['r', 1.0, 1e-6, 2e-6, 3e-6, 'mag']]


def test_a_failed_fsync_goes_to_on_error_and_the_thread_goes_on(tmp_path, monkeypatch):
    journal = JournalWriter(tmp_path / 'failing.journal')
    errors: list[OSError] = []
    two = threading.Event()

    def fsync(fd):
        raise OSError(5, 'Input/output error')

    def on_error(err):
        errors.append(err)
        if len(errors) >= 2:
            two.set()

    monkeypatch.setattr(journal_module.os, 'fsync', fsync)
    journal.start_syncing(0.01, on_error=on_error)
    assert two.wait(timeout=30), 'the sync thread stopped after a failed fsync'
    monkeypatch.undo()
    journal.close()
    assert all(isinstance(err, OSError) and err.errno == 5 for err in errors)
