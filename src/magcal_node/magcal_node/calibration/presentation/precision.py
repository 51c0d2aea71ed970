"""Numbers for people: each estimate to the precision its 1-sigma supports.

The one formatter of every value printed for a person (``magcal fit``, ``session``, ``get``,
``replay``, the report). The 1-sigma is rounded to :data:`SIGMA_DIGITS` significant digits and
the value to the same decimal place, in fixed-point: ``40000.02 ± 0.11``,
``-92.780 ± 0.021``, ``40100 ± 1200``. A value without a finite, positive 1-sigma gets
:data:`FREE_DIGITS` significant digits. The functions know nothing of units: callers convert
first (nT, ppm, arcsec or degrees) and say the unit.
"""

from __future__ import annotations

import math
from typing import Iterable

#: Between an estimate and its 1-sigma.
PLUS_MINUS = '\u00b1'
#: Significant digits of a 1-sigma.
SIGMA_DIGITS = 2
#: Significant digits of a value without a finite 1-sigma.
FREE_DIGITS = 5
#: Beyond this many decimals, or at magnitudes of 1e15 and up, fixed-point gives way to
#: scientific notation (only numbers far outside the human units reach it).
MAX_DECIMALS = 12
LARGEST_FIXED = 1e15
#: Angles [arcsec] larger than this (about one degree) print in degrees.
DEGREE_ABOVE_ARCSEC = 3600.0
NOT_AVAILABLE = 'n/a'


def _decimals(number: float, digits: int) -> int:
    """Return the decimals that keep ``digits`` significant digits of ``number`` (may be < 0).

    Read from the correctly rounded scientific form, so that 0.0995 at two digits counts as
    0.099 and 0.0996 as 0.10 (the rounding carry moves the place).
    """
    exponent = int(f'{number:.{digits - 1}e}'.partition('e')[2])
    return digits - 1 - exponent


def _fixed(number: float, decimals: int) -> str:
    """Return ``number`` rounded to ``decimals`` (negative: tens, hundreds...), no '-0'."""
    if decimals >= 0:
        text = f'{number:.{decimals}f}'
    else:
        text = f'{round(number, decimals):.0f}'
    if text.startswith('-') and float(text) == 0.0:
        text = text[1:]
    return text


def _scientific(number: float, digits: int) -> str:
    return f'{number:.{max(digits, 1) - 1}e}'


def has_sigma(std: float) -> bool:
    """Return True when ``std`` is a usable 1-sigma (finite and positive)."""
    return math.isfinite(std) and std > 0.0


def format_value(value: float, digits: int = FREE_DIGITS) -> str:
    """Return ``value`` to ``digits`` significant digits in fixed-point ('n/a' if not finite).

    Trailing zeros after the decimal point are dropped (``5``, not ``5.0000``).
    """
    if not math.isfinite(value):
        return NOT_AVAILABLE
    if value == 0.0:
        return '0'
    decimals = _decimals(value, digits)
    if decimals > MAX_DECIMALS or abs(value) >= LARGEST_FIXED:
        return _scientific(value, digits)
    text = _fixed(value, decimals)
    # No 1-sigma to vouch for trailing zeros: 5 rather than 5.0000.
    return text.rstrip('0').rstrip('.') if '.' in text else text


def format_sigma(std: float) -> str:
    """Return a 1-sigma (or a bound like it) with :data:`SIGMA_DIGITS` significant digits."""
    if not has_sigma(std):
        return NOT_AVAILABLE if not math.isfinite(std) else format_value(std)
    decimals = _decimals(std, SIGMA_DIGITS)
    if decimals > MAX_DECIMALS or std >= LARGEST_FIXED:
        return _scientific(std, SIGMA_DIGITS)
    return _fixed(std, decimals)


def estimate_parts(value: float, std: float, scientific: bool = False) -> tuple[str, str]:
    """Return (value text, 1-sigma text) rounded together; the 1-sigma text is '' without one.

    ``scientific`` writes both in exponent form (for SI columns such as tesla), the value's
    mantissa still ending at the 1-sigma's second significant digit.
    """
    if not math.isfinite(value):
        return NOT_AVAILABLE, ''
    if not has_sigma(std):
        return (_scientific(value, FREE_DIGITS) if scientific else format_value(value)), ''
    decimals = _decimals(std, SIGMA_DIGITS)
    if scientific or decimals > MAX_DECIMALS or abs(value) >= LARGEST_FIXED:
        rounded = round(value, decimals)
        if rounded == 0.0:
            return '0', _scientific(std, SIGMA_DIGITS)
        digits = decimals - _decimals(rounded, 1) + 1
        return _scientific(rounded, digits), _scientific(std, SIGMA_DIGITS)
    return _fixed(value, decimals), _fixed(std, decimals)


def format_estimate(value: float, std: float, unit: str = '') -> str:
    """Return ``'value ± sigma unit'`` (``'value unit'`` without a finite 1-sigma)."""
    value_text, std_text = estimate_parts(value, std)
    text = f'{value_text} {PLUS_MINUS} {std_text}' if std_text else value_text
    return f'{text} {unit}' if unit and value_text != NOT_AVAILABLE else text


def angle_unit(arcsec: Iterable[float]) -> tuple[float, str]:
    """Return (factor, unit) for angles given in arcsec: degrees when any is above ~1 degree.

    One unit for a whole group (a line or a table), so that its numbers compare at a glance.
    """
    largest = max((abs(a) for a in arcsec if math.isfinite(a)), default=0.0)
    if largest > DEGREE_ABOVE_ARCSEC:
        return 1.0 / 3600.0, 'deg'
    return 1.0, 'arcsec'
