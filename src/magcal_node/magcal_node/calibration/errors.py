"""Exceptions of the calibration library.

Every error a user can cause with bad input is a :class:`MagcalError`; the command line prints
its message as one line and exits non-zero, and the nodes answer ``success: false`` with it.
"""

from __future__ import annotations


class MagcalError(Exception):
    """Base class of every error magcal reports to a user as one line."""


class InputDataError(MagcalError, ValueError):
    """Samples or a data file that cannot be calibrated from (names what is wrong)."""


class UnitsError(InputDataError):
    """A unit name or a field value with a unit that magcal does not know."""


class CalibrationFileError(MagcalError):
    """A calibration YAML file that is missing, malformed or of an unknown schema version."""


class CertificateError(MagcalError, ValueError):
    """A reference certificate (coil or scalar) that is missing, malformed or inconsistent."""
