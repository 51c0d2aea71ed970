"""Units of magnetic flux density and their conversion to tesla.

Everything inside magcal is SI (tesla); these helpers convert at the edges: command-line
arguments, CSV columns, serial lines.
"""

from __future__ import annotations

import re

from .errors import UnitsError

#: Tesla per unit for every unit name magcal accepts. ``counts`` has no physical scale: raw
#: counts are kept as they are (scale 1) and the fit's matrix carries tesla per count.
TESLA_PER_UNIT: dict[str, float] = {
    'T': 1.0,
    'mT': 1e-3,
    'uT': 1e-6,
    'nT': 1e-9,
    'pT': 1e-12,
    'G': 1e-4,
    'mG': 1e-7,
    'counts': 1.0,
}

_ALIASES = {'µT': 'uT', 'μT': 'uT', 'gauss': 'G', 'Gs': 'G', 'tesla': 'T', 'count': 'counts'}

_FIELD_RE = re.compile(r'^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-zµμ]*)\s*$')


def canonical_unit(name: str) -> str:
    """Return the canonical spelling of a unit name, or raise :class:`UnitsError`."""
    unit = _ALIASES.get(name, name)
    if unit not in TESLA_PER_UNIT:
        known = ', '.join(TESLA_PER_UNIT)
        raise UnitsError(f'unknown unit {name!r}: use one of {known}')
    return unit


def tesla_per_unit(name: str) -> float:
    """Return how many tesla one ``name`` is (1 for ``counts``)."""
    return TESLA_PER_UNIT[canonical_unit(name)]


def parse_field(text: str, default_unit: str = 'T') -> float:
    """Parse a field value such as ``50uT``, ``48500nT``, ``0.5G`` or ``5e-5`` into tesla.

    A bare number is read in ``default_unit``. ``counts`` is refused: a reference field must
    have a physical unit.
    """
    match = _FIELD_RE.match(text)
    if match is None:
        raise UnitsError(f'cannot read a field value from {text!r} (example: 50uT)')
    value = float(match.group(1))
    unit = canonical_unit(match.group(2) or default_unit)
    if unit == 'counts':
        raise UnitsError(f'a field value needs a physical unit, not counts: {text!r}')
    return value * TESLA_PER_UNIT[unit]
