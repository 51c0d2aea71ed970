"""Read a bag of free readings: any rosbag2 bag with sensor_msgs/MagneticField, no coil steps.

A robot's or a drone's bag (``/imu/mag`` turned by hand in the Earth's field, among camera
images and point clouds) has no ``magcal_msgs/FieldCommand``: every reading is a sample, and
the reference is a constant modulus (``magcal fit BAG --field 50uT`` or ``--field igrf``).
Only the chosen MagneticField topic is read (the reader is given that connection alone, so
the other topics are neither decoded nor need definitions), with a progress line on stderr
when stderr is a terminal.

Units: MagneticField carries tesla; stamps are the header's [s]. A message whose covariance
diagonal is filled gives its sample a noise: ``raw_std = sqrt(mean of the diagonal)`` [T].
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from typing import Callable, Optional, TextIO

import numpy as np
from numpy.typing import NDArray

from ..calibration import CalibrationData
from ..calibration.units import canonical_unit
from .bag_types import decode_stamped, MAGNETIC_FIELD, typestore_from_connections
from .bags import _reason, open_magnetic, Readings
from .errors import CorruptBagError, TopicError

#: Seconds between two redraws of the progress line.
PROGRESS_PERIOD_S = 0.1


@dataclasses.dataclass
class FreeReadings:
    """The readings of one MagneticField topic and their covariance diagonals [T^2]."""

    topic: str
    readings: Readings
    variance: NDArray[np.float64]
    topics: dict[str, str]


class Progress:
    """A one-line progress display ``topic: n / total messages (p %)`` on a terminal stream.

    Silent unless ``stream`` is a TTY; redrawn at most every PROGRESS_PERIOD_S.
    """

    def __init__(self, label: str, total: int, stream: Optional[TextIO] = None) -> None:
        """Show the progress of ``total`` messages of ``label`` on ``stream`` (stderr)."""
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(getattr(self.stream, 'isatty', lambda: False)()) and total > 0
        self.label = label
        self.total = total
        self._last = 0.0

    def __call__(self, done: int) -> None:
        """Redraw with ``done`` messages read (rate limited)."""
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < PROGRESS_PERIOD_S and done < self.total:
            return
        self._last = now
        width = 30
        filled = int(width * done / self.total)
        self.stream.write(f'\r{self.label}: [{"#" * filled}{"." * (width - filled)}] '
                          f'{done} / {self.total} messages ({100.0 * done / self.total:.0f} %)')
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.enabled:
            self.stream.write('\n')
            self.stream.flush()


def read_free_readings(path: str | os.PathLike, topic: Optional[str] = None,
                       progress: Optional[Callable[[str, int], Progress]] = None
                       ) -> FreeReadings:
    """Read the MagneticField readings of ``topic`` (default: the bag's only one).

    ``progress(label, total)`` makes the progress display (default :class:`Progress` on
    stderr). Raises NotABagError, CorruptBagError or TopicError with a one-line message: a
    topic not in the bag, not MagneticField, or several candidates name the MagneticField
    topics there are.
    """
    where, reader, connections, topics, magnetic = open_magnetic(path, topic)
    try:
        wanted = [c for c in connections if c.topic == magnetic]
        typestore = typestore_from_connections(wanted, where)
        total = sum(c.msgcount for c in wanted)
        display = (progress or Progress)(magnetic, total)
        raws: list[bytes] = []
        logs: list[int] = []
        try:
            for _, log_ns, data in reader.messages(connections=wanted):
                raws.append(data)
                logs.append(log_ns)
                if len(raws) % 1024 == 0:
                    display(len(raws))
        except Exception as err:  # noqa: BLE001 - truncated chunks raise several kinds
            raise CorruptBagError(f'{where}: the storage is truncated or corrupted: message '
                                  f'{len(raws) + 1} of {magnetic} does not read '
                                  f'({_reason(err)})') from err
        finally:
            display(len(raws))
            display.close()
        if total and len(raws) != total:
            raise CorruptBagError(f'{where}: {magnetic} has {total} messages by its index but '
                                  f'{len(raws)} could be read: the storage is truncated or '
                                  'corrupted')
        if not raws:
            raise TopicError(f'{where}: topic {magnetic} has no messages')
        try:
            sec, nanosec, values, frame_ids = decode_stamped(
                raws, 12, MAGNETIC_FIELD,
                lambda m: (m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z,
                           *m.magnetic_field_covariance), typestore)
        except Exception as err:  # noqa: BLE001 - a corrupted payload raises several kinds
            raise CorruptBagError(f'{where}: a message of {magnetic} does not decode: '
                                  f'{_reason(err)}') from err
    finally:
        reader.close()
    readings = Readings(sec, nanosec, np.ascontiguousarray(values[:, :3]), frame_ids,
                        np.array(logs, dtype=np.int64), [])
    variance = np.ascontiguousarray(values[:, 3:][:, [0, 4, 8]])
    return FreeReadings(magnetic, readings, variance, topics)


def free_calibration_data(free: FreeReadings, units: str = 'T', where: str = ''
                          ) -> CalibrationData:
    """Return every reading of ``free`` as a sample (no reference: give the modulus to fit).

    ``time`` is the header stamp [s]; ``raw_std`` [T] is taken from the covariance diagonal
    when every reading fills it with positive values, else left to the fit to estimate.
    A topic whose readings change frame_id is refused: they are not one sensor's axes.
    """
    frames = sorted({str(f) for f in free.readings.frame_ids.tolist()})
    if len(frames) > 1:
        shown = ', '.join(repr(f) for f in frames[:4]) + (', ...' if len(frames) > 4 else '')
        raise TopicError(f'{where}: {free.topic} carries readings in {len(frames)} frames '
                         f'({shown}): one sensor has one frame')
    variance = free.variance
    raw_std = None
    if np.all(np.isfinite(variance)) and np.all(variance > 0.0):
        raw_std = np.sqrt(variance.mean(axis=1))
    return CalibrationData(free.readings.field, time=free.readings.stamp_s, raw_std=raw_std,
                           frame_id=frames[0] if frames else '', units=units,
                           source_units=units)


def load_free_bag(path: str | os.PathLike, units: str = 'T', topic: Optional[str] = None
                  ) -> CalibrationData:
    """Return the samples of a bag without coil steps (``magcal fit BAG --field ...``)."""
    unit = canonical_unit(units)
    return free_calibration_data(read_free_readings(path, topic), unit, str(path))
