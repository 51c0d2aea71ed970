"""Sample sources: read the samples to calibrate from a CSV file, a bag or a journal.

:func:`load_samples` picks the reader by suffix. Raw readings come back in tesla, or in raw
counts when ``units == 'counts'``; reference fields in tesla, temperatures in degrees Celsius,
times in seconds. Every unreadable file is a :class:`~magcal_node.ingest.errors.SourceError`.
"""

from __future__ import annotations

import csv
import os
import stat
import warnings
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..calibration.inputs.data import CalibrationData
from ..calibration.units import canonical_unit, tesla_per_unit
from .errors import BagError, CsvError, SourceError, TopicError
from .files import check_readable_file
from .messages import magnetic_field_unit


#: Column names ``read_csv`` understands (lower case), by CalibrationData attribute.
CSV_COLUMNS = {
    'raw': ('bx', 'by', 'bz'),
    'reference_vector': ('ref_x', 'ref_y', 'ref_z'),
    'reference_scalar': ('ref_f',),
    'time': ('t',),
    'temperature_sensor': ('temp_sensor',),
    'temperature_electronics': ('temp_electronics',),
}


def read_csv_header(path: Path) -> list[str]:
    """Return the lower-cased, stripped column names of the CSV file's first row."""
    try:
        with open(path, newline='', encoding='utf-8') as handle:
            header = next(csv.reader(handle), None)
    except UnicodeDecodeError:
        raise CsvError(f'{path}: not a text CSV file') from None
    except OSError as err:
        raise CsvError(f'{path}: cannot read: {err.strerror}') from None
    if not header:
        raise CsvError(f'{path}: is empty (expected a header row with bx,by,bz)')
    return [name.strip().lower() for name in header]


def read_csv(path: str | os.PathLike, units: str = 'T') -> CalibrationData:
    """Read samples from a CSV file with a header row.

    Columns by name (case-insensitive, any order, extra columns ignored): ``bx,by,bz`` raw
    readings in ``units`` (converted to tesla unless ``units='counts'``); optional ``t`` [s],
    ``ref_x,ref_y,ref_z`` [T], ``ref_f`` [T], ``temp_sensor`` and ``temp_electronics``
    [degC]. Non-finite rows (``nan`` cells) are dropped as in :class:`CalibrationData`.
    """
    unit = canonical_unit(units)
    path = check_readable_file(path, 'CSV file', CsvError)
    header = read_csv_header(path)
    index = {name: i for i, name in enumerate(header)}
    columns: dict[str, tuple[int, ...]] = {}
    for attr, names in CSV_COLUMNS.items():
        present = [name in index for name in names]
        if all(present):
            columns[attr] = tuple(index[name] for name in names)
        elif any(present):
            missing = ', '.join(name for name in names if name not in index)
            raise CsvError(f'{path}: incomplete columns: missing {missing}')
    if 'raw' not in columns:
        found = ', '.join(header) or 'nothing'
        raise CsvError(
            f'{path}: no usable columns: expected a header with bx,by,bz (optional t, '
            f'ref_x,ref_y,ref_z, ref_f, temp_sensor, temp_electronics); found {found}')
    usecols = sorted({i for cols in columns.values() for i in cols})
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', UserWarning)
            table = np.loadtxt(path, delimiter=',', skiprows=1, usecols=usecols, ndmin=2,
                               dtype=np.float64, encoding='utf-8')
    except ValueError as err:
        detail = str(err).splitlines()[0] if str(err) else 'unparseable number'
        raise CsvError(f'{path}: cannot read numbers: {detail}') from None
    except OSError as err:
        raise CsvError(f'{path}: cannot read: {err}') from None
    if table.shape[0] == 0:
        raise CsvError(f'{path}: has a header but no data rows')
    position = {col: j for j, col in enumerate(usecols)}
    arrays = {attr: table[:, [position[c] for c in cols]] for attr, cols in columns.items()}
    raw = arrays.pop('raw') * tesla_per_unit(unit)
    kwargs = {attr: (value if attr == 'reference_vector' else value[:, 0])
              for attr, value in arrays.items()}
    return CalibrationData(raw, units='counts' if unit == 'counts' else 'T',
                           source_units=unit, **kwargs)


def _read_bag(path: str | os.PathLike, units: str = 'T') -> CalibrationData:
    """Read a rosbag2 session bag through the calibration node's accumulator."""
    return load_bag(path, units)


def _read_journal(path: str | os.PathLike, units: str = 'T') -> CalibrationData:
    """Read a calibration node's sample journal through its accumulator."""
    from .journal import load_journal

    return load_journal(path, units)


def load_bag(path: str | os.PathLike, units: str = 'T', topic: Optional[str] = None
             ) -> CalibrationData:
    """Return the calibration data of the bag's session (``magcal fit BAG``).

    MagneticField carries tesla: ``units`` must be ``'T'`` (or ``'counts'`` for a driver that
    publishes raw counts in it). A bag with ScalarField messages (an Ørsted session) gives
    data against the scalar reference, as the live node's ``reference: scalar``; any other
    with coil steps gives data against the coil's commanded vectors; a bag without them
    gives every reading as a sample (:mod:`magcal_node.ingest.free_bag`).
    """
    from .bags import bag_topics, FIELD_COMMAND, read_recording, recording_accumulator
    from .free_bag import load_free_bag  # rosbags loads only for a bag

    unit = magnetic_field_unit(units, path, BagError)
    if FIELD_COMMAND not in bag_topics(path).values():
        return load_free_bag(path, unit, topic)  # no coil steps: every reading is a sample
    recording = read_recording(path, topic)
    accumulator = recording_accumulator(recording)
    if accumulator.steps_seen == 0:
        raise TopicError(f'{path}: no settled coil step with readings in the bag '
                         f'({len(recording.readings)} readings on {recording.magnetic_topic}, '
                         f'{len(recording.commands)} coil commands)')
    return accumulator.to_calibration_data(reference=recording.reference, units=unit)


#: Loaders by file suffix (lower case). Files with another suffix are read as CSV.
LOADERS: dict[str, Callable[..., CalibrationData]] = {
    '.csv': read_csv,
    '.txt': read_csv,
    '.mcap': _read_bag,
    '.db3': _read_bag,
    '.journal': _read_journal,
}


def load_samples(path: str | os.PathLike, units: str = 'T') -> CalibrationData:
    """Load samples from ``path``, choosing the reader by suffix (CSV unless known otherwise).

    A directory holding ``metadata.yaml`` is a rosbag2 bag. Register new readers in
    :data:`LOADERS` (``reader(path, units) -> CalibrationData``).
    """
    path = Path(path)
    canonical_unit(units)
    if path.is_dir() and (path / 'metadata.yaml').is_file():
        return _read_bag(path, units)
    # Before any reader opens it: a FIFO with no writer would block open(), a device such
    # as /dev/zero would never end (missing paths and directories: the reader's message).
    try:
        mode = path.stat().st_mode
    except OSError:
        mode = None
    if mode is not None and not (stat.S_ISDIR(mode) or stat.S_ISREG(mode)):
        raise SourceError(f'{path}: is not a regular file (a device or a pipe?)')
    return LOADERS.get(path.suffix.lower(), read_csv)(path, units)
