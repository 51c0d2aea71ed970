"""The Earth's field at a calibration site: IGRF main field, crustal anomaly, diurnal variation.

The main field comes from the IGRF-14 model through ``ppigrf`` (pure Python; the coefficient
file ships inside the package, nothing is downloaded at run time). Everything here is SI and
in the site's local North-East-Down (NED) frame::

    B(t) = B_IGRF(site, date) + B_crust + a * sin(2 pi (t + t_day) / T_day)          [T]

- ``B_IGRF`` is evaluated once per session (the secular variation over hours is < 1 nT).
- ``B_crust`` is the site's crustal (lithospheric) field, which IGRF does not contain:
  hundreds of nT at an ordinary site, thousands near magnetic rocks.
- The diurnal (solar-quiet) variation: amplitude ``a`` per NED axis (tens of nT),
  period ``T_day`` (24 h), ``t_day`` the sim time's offset into the day. A sped-up session
  of a few minutes sees a slice of it: a slow drift of the field that the scalar reference
  measures like the sensor does.

IGRF's own error is tens of nT rms (up to 100+ nT at some places and times), so its modulus
stands for the site's true field only to ~1e-3 (with the crustal field, often ~1e-2).
"""

from __future__ import annotations

from dataclasses import dataclass
import datetime
import math
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Seconds in a day: the period of the diurnal variation.
DAY_S = 86400.0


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


@dataclass(frozen=True)
class AmbientField:
    """The field at the site as a function of sim time (see the module docstring)."""

    main_T: tuple[float, float, float]
    crustal_T: tuple[float, float, float] = (0.0, 0.0, 0.0)
    diurnal_amplitude_T: tuple[float, float, float] = (0.0, 0.0, 0.0)
    diurnal_period_s: float = DAY_S
    time_of_day_s: float = 0.0

    def __post_init__(self) -> None:
        """Check the period."""
        if not self.diurnal_period_s > 0.0:
            raise ValueError('diurnal_period_s must be positive')

    @property
    def static_T(self) -> NDArray[np.float64]:
        """Return main plus crustal field (NED) [T]."""
        return np.asarray(self.main_T) + np.asarray(self.crustal_T)

    def at(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Return the field (NED) [T] at sim time(s) ``t_s`` [s]: shape (3,) or (N, 3)."""
        t = np.asarray(t_s, dtype=float)
        phase = np.sin(2.0 * math.pi * (t + self.time_of_day_s) / self.diurnal_period_s)
        return self.static_T + np.multiply.outer(phase, np.asarray(self.diurnal_amplitude_T))


#: The site's parameters of a simulator node (name, default, description): where, when, and
#: the field IGRF leaves out. :func:`site_field` builds the site's field from them.
SITE_PARAMETERS: list[tuple[str, object, str]] = [
    ('site_latitude_deg', DEFAULT_SITE.latitude_deg, 'Geodetic latitude of the site [deg].'),
    ('site_longitude_deg', DEFAULT_SITE.longitude_deg, 'Longitude of the site [deg, east].'),
    ('site_altitude_m', DEFAULT_SITE.altitude_m, 'Altitude of the site [m].'),
    ('date', '', "Date of the IGRF evaluation, YYYY-MM-DD ('': today, UTC)."),
    ('crustal_field_T', [120.0e-9, -40.0e-9, 230.0e-9],
     'Crustal field of the site, not in IGRF, north east down [T].'),
    ('diurnal_amplitude_T', [20.0e-9, 8.0e-9, -12.0e-9],
     'Amplitude of the diurnal variation, north east down [T].'),
    ('diurnal_period_s', 86400.0, 'Period of the diurnal variation [s].'),
    ('time_of_day_s', 36000.0, 'Time of day at sim time 0 [s] (the diurnal phase).'),
]


@dataclass(frozen=True)
class SiteField:
    """A site, the date of its IGRF field, and the field there as a function of sim time."""

    site: Site
    date: datetime.date
    ambient: AmbientField

    @property
    def main_T(self) -> NDArray[np.float64]:
        """Return the IGRF main field at the site (NED) [T]."""
        return np.asarray(self.ambient.main_T)

    def describe(self) -> str:
        """Return the log line of the site: where, when, and the IGRF field [nT]."""
        main = self.main_T
        return (f'site {self.site.latitude_deg:g} N {self.site.longitude_deg:g} E '
                f'{self.site.altitude_m:g} m on {self.date.isoformat()}: IGRF-14 |B| = '
                f'{float(np.linalg.norm(main)) * 1e9:.1f} nT (N E D {main[0] * 1e9:.1f} '
                f'{main[1] * 1e9:.1f} {main[2] * 1e9:.1f} nT)')


def site_field(get: Callable[[str], Any]) -> SiteField:
    """Return the site's field from the :data:`SITE_PARAMETERS` values ``get(name)`` gives."""
    site = Site(float(get('site_latitude_deg')), float(get('site_longitude_deg')),
                float(get('site_altitude_m')))
    date = (parse_date(get('date')) if get('date')
            else datetime.datetime.now(datetime.timezone.utc).date())
    ambient = AmbientField(main_T=tuple(igrf_ned(site, date)),
                           crustal_T=tuple(get('crustal_field_T')),
                           diurnal_amplitude_T=tuple(get('diurnal_amplitude_T')),
                           diurnal_period_s=float(get('diurnal_period_s')),
                           time_of_day_s=float(get('time_of_day_s')))
    return SiteField(site, date, ambient)
