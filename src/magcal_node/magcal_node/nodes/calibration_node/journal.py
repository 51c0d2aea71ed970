"""The calibration node's journal: open it, replay what it holds, flush and fsync it.

A mixin of :class:`magcal_node.nodes.calibration_node.node.CalibrationNode`. Every input is
appended to a crash-safe journal (:mod:`magcal_node.ingest.journal`); buffered records are written
to the file every :data:`JOURNAL_FLUSH_PERIOD_S` (and before every ``~/status``), and the file is
fsynced every :data:`JOURNAL_SYNC_PERIOD_S` on the journal's own thread. A node started again with
the same journal resumes with every record in it.
"""

from __future__ import annotations

from ...ingest.journal import JournalWriter, replay

#: How often buffered journal records are written to the file [s] (and before every status).
JOURNAL_FLUSH_PERIOD_S = 0.2
#: How often the journal is fsynced [s] (on the journal's own thread, never the ingestion one).
JOURNAL_SYNC_PERIOD_S = 1.0


class CalibrationJournalMixin:
    """Keep the calibration node's inputs in a journal, and resume from it at start."""

    def _open_journal(self, path: str) -> None:
        """Open the journal; replay what it holds into the accumulator (a restart resumes)."""
        acc = self._accumulator
        header = {'extra_settle_s': acc.extra_settle_s, 'outlier_cut': acc.outlier_cut,
                  'min_readings_per_step': acc.min_readings_per_step,
                  'frame_id': self._param('frame_id'),
                  'node': self.get_fully_qualified_name()}
        self._journal = JournalWriter(path, header)
        resumed = self._journal.resumed
        if self._attitude is not None:
            self._attitude.journal = self._journal
        if resumed is not None:
            if self._attitude is not None:
                self._attitude.replay(resumed.records)
            else:
                for _ in replay(resumed.records, acc if self._free is None else self._free):
                    pass
            if self._attitude is not None:
                readings, kept = self._attitude.readings, 'its attitude and channels'
            elif self._free is not None:
                readings, kept = self._free.readings, f'{len(self._free.samples)} samples kept'
            else:
                readings, kept = acc.counts.readings, f'{acc.steps_seen} steps'
            if readings:
                self._set_state('accumulating', 'resumed from the journal')
            torn = (f'; dropped {resumed.dropped_bytes} bytes of a frame cut short'
                    if resumed.dropped_bytes else '')
            self.get_logger().info(
                f'resumed from journal {path}: {len(resumed.records)} records, '
                f'{readings} readings, {kept}{torn}')
        else:
            self.get_logger().info(f'journal {path}: new')
        self.create_timer(JOURNAL_FLUSH_PERIOD_S, self._flush_journal)
        self._journal.start_syncing(JOURNAL_SYNC_PERIOD_S, self._journal_sync_failed)

    def _flush_journal(self) -> None:
        """Write the buffered journal records to the file."""
        with self._lock:
            if self._journal is not None:
                self._journal.flush()

    def _journal_sync_failed(self, err: OSError) -> None:
        """Say that the journal's periodic fsync failed (its thread goes on)."""
        self.get_logger().warning(f'journal fsync failed: {err}')
