"""``--field 50uT | igrf --site LAT,LON[,ALT] [--date D]``: the constant field modulus [T].

Shared by the offline commands (``magcal fit``, ``magcal report``) and the calibration
node's free mode. ``igrf`` is the IGRF-14
main field's modulus at the site (:mod:`.geomagnetic`, ppigrf): good to ~1e-3 of
the site's true field, ~1e-2 with its crustal field, so a fit against it gets the sensor's
shape (offsets, non-orthogonality) and its scale only to that.
"""

from __future__ import annotations

import argparse
import datetime
from typing import Optional

import numpy as np

from ..calibration.errors import MagcalError
from ..calibration.units import parse_field

#: Header stamps after this [s since 1970] are read as wall-clock time (2000-01-01 UTC).
EPOCH_STAMPS_FROM_S = 946684800.0

FIELD_HELP = ('field modulus without reference columns: a value (e.g. 50uT, 48500nT; for '
              'counts data the local field strength) or "igrf", the IGRF-14 modulus at '
              '--site (good to ~1e-3..1e-2 in scale: IGRF error, crustal field)')


def add_site_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--site`` and ``--date`` (for ``--field igrf``)."""
    parser.add_argument('--site', metavar='LAT,LON[,ALT]',
                        help='with --field igrf: the site, degrees and metres')
    parser.add_argument('--date', metavar='YYYY-MM-DD',
                        help='with --field igrf: date of the IGRF evaluation (default: the '
                        'date of the first stamp if the stamps are wall-clock time, else '
                        'today, UTC)')


def stamp_date(time_s: Optional[np.ndarray]) -> Optional[datetime.date]:
    """Return the UTC date of the first stamp [s] if the stamps look like wall-clock time."""
    if time_s is None or not len(time_s):
        return None
    first = float(np.min(time_s))
    if first < EPOCH_STAMPS_FROM_S:
        return None
    return datetime.datetime.fromtimestamp(first, datetime.timezone.utc).date()


def reference_modulus(field: Optional[str], site: Optional[str] = None,
                      date: Optional[str] = None, time_s: Optional[np.ndarray] = None
                      ) -> tuple[Optional[float], Optional[str]]:
    """Return (modulus [T] or None, a line saying where an IGRF modulus came from).

    ``field`` is the text of ``--field``; ``time_s`` the samples' stamps [s], whose date is
    the default ``--date`` of ``igrf``. Raises MagcalError on a bad or missing option.
    """
    is_igrf = field is not None and field.strip().lower() == 'igrf'
    if not is_igrf:
        if site is not None or date is not None:
            raise MagcalError('--site and --date apply to --field igrf only')
        return (parse_field(field) if field is not None else None), None
    if site is None:
        raise MagcalError('--field igrf needs the site: --site LAT,LON[,ALT] (degrees, metres)')
    from .geomagnetic import igrf_modulus, parse_date, parse_site

    try:
        where = parse_site(site)
        when = parse_date(date) if date is not None else None
    except ValueError as err:
        raise MagcalError(f'--site/--date: {err}') from None
    source = 'the --date'
    if when is None:
        when = stamp_date(time_s)
        source = 'the first stamp'
    if when is None:
        when = datetime.datetime.now(datetime.timezone.utc).date()
        source = 'today: the stamps are not wall-clock time'
    if not 1900 <= when.year <= 2030:
        raise MagcalError(f'--field igrf: IGRF-14 covers 1900-2030, not {when.isoformat()} '
                          f'({source}); give --date')
    modulus = igrf_modulus(where, when)
    note = (f'IGRF-14 at {where.latitude_deg:g}, {where.longitude_deg:g}, '
            f'{where.altitude_m:g} m on {when.isoformat()} ({source}): |B| = '
            f'{modulus * 1e9:.1f} nT (good to ~1e-3..1e-2 of the site field)')
    return modulus, note
