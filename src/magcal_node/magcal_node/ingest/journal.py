r"""The calibration node's sample journal: an append-only, crash-safe log of what it took in.

Pure Python (no rclpy), so the node, ``magcal fit JOURNAL`` and the tests share it.

Why not a rosbag2 bag: rosbags' writers (MCAP and sqlite3) only become readable once closed
(the MCAP summary and ``metadata.yaml`` are written at close), so a bag of a node killed with
SIGKILL needs a repair step, and the bag would hold the raw CDR of each message (the node
converts messages to numbers at its edge). The journal instead holds exactly the numbers the
node gave its :class:`~magcal_node.ingest.accumulator.StepAccumulator`, in the order it gave them,
so replaying the journal into a fresh accumulator rebuilds the same state (samples and every
count) bit for bit.

Format (text, one *frame* per line, UTF-8)::

    <crc32 of the JSON, 8 hex digits> <JSON array of records>\n

The first frame holds one header record ``["magcal-journal", 1, {...}]``. Records:

- ``["r", stamp, x, y, z, frame_id]`` a magnetometer reading (stamp [s], field [T or counts];
  NaN and infinities are kept as JSON ``NaN``/``Infinity``, so non-finite readings are counted
  again on replay),
- ``["c", stamp, step_index, step_count, fx, fy, fz, settled, sequence_id, frame_id]`` a coil
  announcement (journals written before the frame was kept end at ``sequence_id``),
- ``["t", which, stamp, celsius]`` a temperature (``which``: sensor or electronics),
- ``["s", stamp, field, variance]`` a scalar reference reading [T] and its variance [T^2]
  (journals written before the variance was kept have ``["s", stamp, field]``),
- ``["x"]`` a reset (the ``~/reset`` service): what came before is forgotten on replay,
- the attitude mode's (:mod:`magcal_node.ingest.attitude_samples`, which replays them):
  ``["q", stamp, x, y, z, w, frame_id]`` an attitude (``["q", stamp, frame_id]`` one without
  orientation), ``["p", stamp, lat, lon, alt]`` a position (``["p", stamp]`` no fix),
  ``["u", channel, stamp, value]`` a current channel's value; :func:`replay` passes over
  them.

Floats are written with ``repr`` (JSON), so they read back exactly. A frame is written with a
single ``write`` of a whole line; a frame that a crash cut short (no newline, wrong CRC, or
not JSON) can only be the last one: the reader stops there and reports the bytes it dropped,
and :class:`JournalWriter` truncates them before it appends.

Durability: :meth:`JournalWriter.flush` hands the buffered records to the kernel (``write``);
from then on they survive the death of the process (SIGKILL, a crash, the OOM killer).
:meth:`JournalWriter.sync` also ``fsync``s, which makes them survive a power cut. The node
flushes before it publishes any count and every 0.2 s; :meth:`JournalWriter.start_syncing`
fsyncs once a second on a thread the writer owns (fsync may take long on a busy disk, and
the thread that takes the samples must not wait for it), stopped by :meth:`~JournalWriter.close`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import re
import threading
import zlib
from typing import Callable, Iterator, Optional, Sequence

from .accumulator import FieldCommandEvent, StepAccumulator
from .errors import JournalError
from .files import check_readable_file
from .messages import magnetic_field_unit

MAGIC = 'magcal-journal'
VERSION = 1
#: Suffix of journal files (``magcal fit`` recognises it).
SUFFIX = '.journal'


def _frame(records: Sequence) -> bytes:
    payload = json.dumps(records, separators=(',', ':'))
    return f'{zlib.crc32(payload.encode()):08x} {payload}\n'.encode()


@dataclasses.dataclass
class JournalContents:
    """What a journal holds: its header, the valid records and what a crash cut off."""

    header: dict
    records: list
    #: Bytes of the file that are valid frames (where an append continues).
    valid_bytes: int
    #: Bytes after the last valid frame (a frame cut short by a crash), dropped.
    dropped_bytes: int


def read_journal(path: str | os.PathLike) -> JournalContents:
    """Read every valid frame of the journal at ``path`` (stopping at a torn last frame)."""
    path = check_readable_file(path, 'journal', JournalError)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise JournalError(f'{path}: cannot read: {err.strerror}') from None
    records: list = []
    header: Optional[dict] = None
    position = 0
    while position < len(data):
        end = data.find(b'\n', position)
        if end < 0:
            break
        line = data[position:end]
        crc, _, payload = line.partition(b' ')
        try:
            if int(crc, 16) != zlib.crc32(payload) or len(crc) != 8:
                break
            frame = json.loads(payload)
        except ValueError:
            break
        if not isinstance(frame, list):
            break
        if header is None:
            if not (frame and isinstance(frame[0], list) and len(frame[0]) == 3
                    and frame[0][0] == MAGIC):
                raise JournalError(f'{path}: not a magcal journal (no header)')
            if frame[0][1] != VERSION:
                raise JournalError(f'{path}: journal version {frame[0][1]!r} is not '
                                   f'supported (this magcal reads {VERSION})')
            header = dict(frame[0][2])
            frame = frame[1:]
        records.extend(frame)
        position = end + 1
    if header is None:
        # Empty, or a header line cut short by a crash while the journal was created.
        torn = b'\n' not in data and re.fullmatch(rb'[0-9a-f]{0,8}( .*)?', data, re.S)
        if not torn:
            raise JournalError(f'{path}: not a magcal journal (no valid header line)')
        header = {}
    return JournalContents(header=header, records=records, valid_bytes=position,
                           dropped_bytes=len(data) - position)


class JournalWriter:
    """Append records to a journal; open an existing one to continue it after a restart."""

    def __init__(self, path: str | os.PathLike, header: Optional[dict] = None) -> None:
        """Open (or create) the journal at ``path``; see :attr:`resumed` for what was in it."""
        self.path = pathlib.Path(path)
        self._buffer: list = []
        self.resumed: Optional[JournalContents] = None
        exists = self.path.exists() or self.path.is_symlink()
        if exists:
            self.resumed = read_journal(self.path)
        elif not self.path.parent.is_dir():
            raise JournalError(f'{self.path}: directory {self.path.parent} does not exist')
        try:
            # O_NOFOLLOW: a journal name that is a symbolic link is refused, not followed.
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC,
                         0o644)
        except OSError as err:
            raise JournalError(f'{self.path}: cannot open the journal: {err.strerror}'
                               ) from None
        self._fd: Optional[int] = fd
        # Held around every fsync of the sync thread and by close, so that the thread never
        # fsyncs a descriptor closed (or reused) under it.
        self._fd_lock = threading.Lock()
        self._stop_syncing = threading.Event()
        self._syncer: Optional[threading.Thread] = None
        if self.resumed is not None and self.resumed.valid_bytes:
            # Drop a torn last frame, then continue after the last whole one.
            os.ftruncate(fd, self.resumed.valid_bytes)
            os.lseek(fd, 0, os.SEEK_END)
        else:
            os.ftruncate(fd, 0)
            self._write(_frame([[MAGIC, VERSION, dict(header or {})]]))
            os.fsync(fd)
        self.flushed_records = 0

    @property
    def pending(self) -> int:
        """Records buffered and not yet handed to the kernel."""
        return len(self._buffer)

    def reading(self, stamp: float, raw: Sequence[float], frame_id: str) -> None:
        """Buffer a magnetometer reading."""
        self._buffer.append(['r', stamp, float(raw[0]), float(raw[1]), float(raw[2]),
                             frame_id])

    def command(self, event: FieldCommandEvent) -> None:
        """Buffer a coil announcement."""
        self._buffer.append(['c', event.stamp, event.step_index, event.step_count,
                             *map(float, event.field), bool(event.settled), event.sequence_id,
                             event.frame_id])

    def temperature(self, which: str, stamp: float, celsius: float) -> None:
        """Buffer a temperature."""
        self._buffer.append(['t', which, stamp, float(celsius)])

    def scalar(self, stamp: float, field: float, variance: float = float('nan')) -> None:
        """Buffer a scalar reference reading [T] and its variance [T^2]."""
        self._buffer.append(['s', stamp, float(field), float(variance)])

    def record(self, kind: str, *values) -> None:
        """Buffer a record of another mode's kind (``q``, ``p``, ``u``: the attitude mode)."""
        self._buffer.append([kind, *values])

    def reset(self) -> None:
        """Buffer a reset marker and flush it."""
        self._buffer.append(['x'])
        self.flush()

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]

    def flush(self) -> int:
        """Write the buffered records as one frame (one ``write``); return how many."""
        if not self._buffer:
            return 0
        records, self._buffer = self._buffer, []
        self._write(_frame(records))
        self.flushed_records += len(records)
        return len(records)

    def sync(self) -> None:
        """Flush, then fsync the file (survives a power cut, not only a process crash)."""
        self.flush()
        os.fsync(self._fd)

    def start_syncing(self, period_s: float, on_error: Callable[[OSError], None]) -> None:
        """Fsync the file every ``period_s`` [s] on a thread of its own, until :meth:`close`.

        Only what :meth:`flush` handed to the kernel is synced (the buffer is the caller's,
        under the caller's lock). A failed fsync is given to ``on_error`` and the thread
        goes on.
        """
        if self._syncer is not None:
            raise JournalError(f'{self.path}: the journal is synced already')
        self._syncer = threading.Thread(target=self._sync_loop, args=(period_s, on_error),
                                        name='journal-sync', daemon=True)
        self._syncer.start()

    def _sync_loop(self, period_s: float, on_error: Callable[[OSError], None]) -> None:
        while not self._stop_syncing.wait(period_s):
            try:
                with self._fd_lock:
                    if self._fd is None:
                        return
                    os.fsync(self._fd)
            except OSError as err:
                on_error(err)

    def close(self) -> None:
        """Stop the sync thread; flush, fsync and close."""
        self._stop_syncing.set()
        with self._fd_lock:
            if self._fd is None:
                return
            try:
                self.sync()
            finally:
                os.close(self._fd)
                self._fd = None
        if self._syncer is not None and self._syncer is not threading.current_thread():
            self._syncer.join()


def replay(records: Sequence, accumulator: StepAccumulator) -> Iterator[str]:
    """Give ``records`` to ``accumulator`` as the node's callbacks did; yield each kind."""
    for record in records:
        kind = record[0]
        if kind == 'r':
            _, stamp, x, y, z, frame_id = record
            accumulator.add_reading(stamp, (x, y, z), frame_id)
        elif kind == 'c':
            _, stamp, index, count, fx, fy, fz, settled, sequence = record[:9]
            accumulator.add_command(FieldCommandEvent(
                stamp=stamp, step_index=index, step_count=count, field=(fx, fy, fz),
                settled=settled, sequence_id=sequence,
                frame_id=str(record[9]) if len(record) > 9 else ''))
        elif kind == 't':
            accumulator.add_temperature(record[1], record[2], record[3])
        elif kind == 's':
            accumulator.add_scalar(*record[1:4])
        elif kind == 'x':
            accumulator.reset()
        else:
            continue
        yield kind


def accumulator_options(header: dict) -> dict:
    """Return the StepAccumulator options a journal's header records."""
    names = ('extra_settle_s', 'outlier_cut', 'min_readings_per_step', 'frame_id')
    return {name: header[name] for name in names if name in header}


def load_journal(path: str | os.PathLike, units: str = 'T'):
    """Return the CalibrationData of a journal (``magcal fit JOURNAL``).

    The accumulator is rebuilt with the options the node had; steps still open when the
    journal ends (a node that was killed) are reduced as if the sequence had ended there.
    """
    unit = magnetic_field_unit(units, path, JournalError)
    contents = read_journal(path)
    accumulator = StepAccumulator(**accumulator_options(contents.header))
    for _ in replay(contents.records, accumulator):
        pass
    accumulator.finish()
    if accumulator.steps_seen == 0:
        raise JournalError(f'{path}: no settled coil step with readings in the journal '
                           f'({accumulator.counts.readings} readings, {len(contents.records)} '
                           'records)')
    return accumulator.to_calibration_data(units=unit)
