r"""The line protocol of a serial magnetometer, and the reconnect backoff (pure, no ROS).

A sensor sends one reading per line: values separated by a separator, in a configured order::

    fields = ['bx', 'by', 'bz', 'temp_sensor']    separator = ','    units = 'nT'
    line   = '12034.5,-3302.25,45011.0,21.37'

Field names: ``bx``, ``by``, ``bz`` (each exactly once, in ``units``), ``temp_sensor`` and
``temp_electronics`` (at most once each, degC) and ``skip`` (any number: a column that is
read past, e.g. a counter or a status word). ``separator`` is any non-empty string
(``','``, ``';'``, ``'\t'``) or ``'whitespace'`` (runs of spaces and tabs). ``units`` is one of
:data:`magcal_node.calibration.units.TESLA_PER_UNIT` (T, mT, uT, nT, pT, G, mG) or ``counts``
with ``counts_per_tesla`` > 0.

A line is accepted only when it has exactly ``len(fields)`` values and every value that is not
skipped is a finite number; anything else (garbage, a partial line, a line cut short when the
port went away) raises :class:`LineParseError` so the caller can count it and go on. Blank
lines are ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import NDArray

from ..calibration.errors import InputDataError
from ..calibration.units import canonical_unit, tesla_per_unit

#: The names a ``fields`` entry may have.
FIELD_NAMES = ('bx', 'by', 'bz', 'temp_sensor', 'temp_electronics', 'skip')
#: The ``separator`` value that splits on runs of whitespace.
WHITESPACE = 'whitespace'


class LineParseError(InputDataError):
    """A serial line that is not a reading in the configured format."""


class LineFormatError(InputDataError):
    """A line format (fields, separator, units) that cannot describe any reading."""


@dataclass(frozen=True)
class SerialReading:
    """One parsed line: the field [T] and the temperatures [degC] the line carried."""

    field_T: NDArray[np.float64]
    temperature_sensor_C: float | None = None
    temperature_electronics_C: float | None = None


@dataclass(frozen=True)
class LineFormat:
    """The configured line protocol (see the module docstring)."""

    fields: tuple[str, ...] = ('bx', 'by', 'bz')
    separator: str = ','
    units: str = 'nT'
    counts_per_tesla: float = 0.0

    def __post_init__(self) -> None:
        """Check the format; raise :class:`LineFormatError` saying what is wrong."""
        names = tuple(str(name).strip() for name in self.fields)
        object.__setattr__(self, 'fields', names)
        unknown = [name for name in names if name not in FIELD_NAMES]
        if unknown:
            raise LineFormatError(f'unknown serial field {unknown[0]!r}: use '
                                  f'{", ".join(FIELD_NAMES)}')
        for name in ('bx', 'by', 'bz'):
            if names.count(name) != 1:
                raise LineFormatError(f'serial fields must name {name} exactly once, '
                                      f'not {names.count(name)} times: {list(names)}')
        for name in ('temp_sensor', 'temp_electronics'):
            if names.count(name) > 1:
                raise LineFormatError(f'serial fields name {name} more than once')
        if self.separator == '':
            raise LineFormatError("the separator must not be empty (use 'whitespace')")
        try:
            unit = canonical_unit(self.units)
        except InputDataError as err:
            raise LineFormatError(str(err)) from None
        object.__setattr__(self, 'units', unit)
        if unit == 'counts' and not self.counts_per_tesla > 0.0:
            raise LineFormatError('units counts needs counts_per_tesla > 0 (counts per T)')

    @property
    def tesla_per_value(self) -> float:
        """Return how many tesla one field value of a line is."""
        if self.units == 'counts':
            return 1.0 / self.counts_per_tesla
        return tesla_per_unit(self.units)

    def split(self, line: str) -> list[str]:
        """Return the values of ``line`` as stripped strings."""
        if self.separator == WHITESPACE:
            return line.split()
        return [token.strip() for token in line.split(self.separator)]

    def parse(self, line: str) -> SerialReading | None:
        """Parse one line (without or with its line end); ``None`` for a blank line."""
        text = line.strip()
        if not text:
            return None
        tokens = self.split(text)
        if len(tokens) != len(self.fields):
            raise LineParseError(f'expected {len(self.fields)} values, got {len(tokens)}: '
                                 f'{_excerpt(text)}')
        values: dict[str, float] = {}
        for name, token in zip(self.fields, tokens):
            if name == 'skip':
                continue
            try:
                value = float(token)
            except ValueError:
                raise LineParseError(f'{name} is not a number ({token[:20]!r}): '
                                     f'{_excerpt(text)}') from None
            if not math.isfinite(value):
                raise LineParseError(f'{name} is not finite: {_excerpt(text)}')
            values[name] = value
        scale = self.tesla_per_value
        return SerialReading(
            field_T=np.array([values['bx'], values['by'], values['bz']]) * scale,
            temperature_sensor_C=values.get('temp_sensor'),
            temperature_electronics_C=values.get('temp_electronics'))


def _excerpt(text: str, limit: int = 60) -> str:
    """Return ``text`` quoted and cut to ``limit`` characters for a message."""
    return repr(text if len(text) <= limit else text[:limit] + '...')


class ExponentialBackoff:
    """Delays between reconnect attempts: ``initial_s``, doubling, capped at ``maximum_s``."""

    def __init__(self, initial_s: float = 0.1, maximum_s: float = 5.0,
                 factor: float = 2.0) -> None:
        """Start at ``initial_s`` [s]; multiply by ``factor`` per failure up to ``maximum_s``."""
        if not 0.0 < initial_s <= maximum_s:
            raise ValueError(f'need 0 < initial ({initial_s} s) <= maximum ({maximum_s} s)')
        if factor < 1.0:
            raise ValueError(f'the backoff factor must be at least 1, not {factor}')
        self.initial_s = float(initial_s)
        self.maximum_s = float(maximum_s)
        self.factor = float(factor)
        self._next = self.initial_s

    def next_delay(self) -> float:
        """Return the delay [s] before the next attempt, and lengthen the one after."""
        delay = self._next
        self._next = min(self._next * self.factor, self.maximum_s)
        return delay

    def reset(self) -> None:
        """Start over at ``initial_s`` (after a success)."""
        self._next = self.initial_s
