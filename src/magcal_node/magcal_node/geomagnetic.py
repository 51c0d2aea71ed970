"""The Earth's main field at a site: IGRF-14 through ``ppigrf``, and site and date parsing.

``ppigrf`` is pure Python with the IGRF-14 coefficient file inside the package, so nothing is
downloaded at run time. Every field here is SI (tesla) in the site's local North-East-Down
(NED) frame. IGRF's own error is tens of nT rms (up to 100+ nT at some places and times), and
it holds neither the crustal nor the external field: its modulus stands for a site's true field
only to ~1e-3 (with the crustal field, often ~1e-2).

The simulators of :mod:`helmholtz_sim` build their site's ambient field on this module.
"""

from __future__ import annotations

from dataclasses import dataclass
import datetime

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Site:
    """A calibration site: geodetic latitude and longitude [deg], altitude [m]."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float = 0.0

    def __post_init__(self) -> None:
        """Check the ranges."""
        if not -90.0 <= self.latitude_deg <= 90.0:
            raise ValueError(f'latitude must be in -90..90 deg, not {self.latitude_deg}')
        if not -180.0 <= self.longitude_deg <= 360.0:
            raise ValueError(f'longitude must be in -180..360 deg, not {self.longitude_deg}')
        if not -1000.0 <= self.altitude_m <= 1.0e6:
            raise ValueError(f'altitude must be in -1 km..1000 km, not {self.altitude_m} m')


def parse_site(text: str) -> Site:
    """Parse ``'LAT,LON[,ALT]'`` (degrees, degrees, metres) into a :class:`Site`."""
    parts = [p.strip() for p in str(text).split(',')]
    if len(parts) not in (2, 3):
        raise ValueError(f'a site is LAT,LON or LAT,LON,ALT (deg, deg, m), not {text!r}')
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f'a site is LAT,LON or LAT,LON,ALT (deg, deg, m), not {text!r}') \
            from None
    return Site(*values)


def parse_date(text: str) -> datetime.date:
    """Parse ``'YYYY-MM-DD'``; IGRF-14 is defined from 1900 and predicts up to 2030."""
    try:
        date = datetime.date.fromisoformat(str(text).strip())
    except ValueError:
        raise ValueError(f'a date is YYYY-MM-DD, not {text!r}') from None
    if not 1900 <= date.year <= 2030:
        raise ValueError(f'IGRF-14 covers 1900-2030, not {date.isoformat()}')
    return date


#: The default site: the Ørsted calibration's region (Brorfelde observatory, Denmark).
DEFAULT_SITE = Site(55.625, 11.672, 80.0)


def igrf_ned(site: Site, date: datetime.date) -> NDArray[np.float64]:
    """Return the IGRF-14 main field at ``site`` on ``date`` as (north, east, down) [T]."""
    import ppigrf

    moment = datetime.datetime(date.year, date.month, date.day)
    east, north, up = ppigrf.igrf(site.longitude_deg, site.latitude_deg,
                                  site.altitude_m * 1e-3, moment)
    return 1e-9 * np.array([float(np.ravel(north)[0]), float(np.ravel(east)[0]),
                            -float(np.ravel(up)[0])])


def igrf_modulus(site: Site, date: datetime.date) -> float:
    """Return the modulus of the IGRF-14 main field at ``site`` on ``date`` [T]."""
    return float(np.linalg.norm(igrf_ned(site, date)))
