"""Exceptions of the sample sources: every input format fails with a :class:`SourceError`.

One base for a CSV file, a rosbag2 bag and a sample journal, so that a caller catches every
unreadable input the same way. It is an :class:`~magcal_node.calibration.errors.InputDataError`
(hence a :class:`~magcal_node.calibration.errors.MagcalError`): the command line prints its
message as one line and exits non-zero, a node answers ``success: false`` with it.
"""

from __future__ import annotations

from ..calibration.errors import InputDataError


class SourceError(InputDataError):
    """A file of samples (CSV, bag or journal) that cannot be read or written."""


class CsvError(SourceError):
    """A CSV file that cannot be read (missing columns, unparseable numbers, no rows)."""


class BagError(SourceError):
    """A bag that cannot be read or written (the message names the bag and the problem)."""


class NotABagError(BagError):
    """A path that is not a rosbag2 bag."""


class CorruptBagError(BagError):
    """A bag whose metadata or storage is truncated, corrupted or inconsistent."""


class MissingDefinitionError(BagError):
    """A bag that uses a custom message type without embedding its definition."""


class TopicError(BagError):
    """A bag without the topic a session needs, or with several candidates to choose from."""


class JournalError(SourceError):
    """A journal that cannot be read or written (the message names the file)."""
