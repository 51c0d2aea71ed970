"""The input side: sample sources (CSV, bag, journal) and the step accumulator.

Everything here turns recorded or live messages into the calibration library's
:class:`~magcal_node.calibration.CalibrationData`; it imports :mod:`magcal_node.calibration`
and nothing above it. ``rosbags`` loads only when a bag is read or written.
"""

from .errors import SourceError
from .sources import load_samples, read_csv

__all__ = ['SourceError', 'load_samples', 'read_csv']
