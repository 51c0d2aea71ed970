"""The Earth's field at a calibration site: IGRF main field, crustal anomaly, diurnal variation.

The main field comes from the IGRF-14 model (:mod:`magcal_node.field.geomagnetic`, through
``ppigrf``). Everything here is SI and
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

from magcal_node.field.geomagnetic import DEFAULT_SITE, igrf_ned, parse_date, Site
from magcal_node.ros.node_support import ParameterRow
import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Seconds in a day: the period of the diurnal variation.
DAY_S = 86400.0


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
SITE_PARAMETERS: list[ParameterRow] = [
    ParameterRow('site_latitude_deg', DEFAULT_SITE.latitude_deg,
                 'Geodetic latitude of the site [deg].'),
    ParameterRow('site_longitude_deg', DEFAULT_SITE.longitude_deg,
                 'Longitude of the site [deg, east].'),
    ParameterRow('site_altitude_m', DEFAULT_SITE.altitude_m, 'Altitude of the site [m].'),
    ParameterRow('date', '', "Date of the IGRF evaluation, YYYY-MM-DD ('': today, UTC)."),
    ParameterRow('crustal_field_T', [120.0e-9, -40.0e-9, 230.0e-9],
                 'Crustal field of the site, not in IGRF, north east down [T].'),
    ParameterRow('diurnal_amplitude_T', [20.0e-9, 8.0e-9, -12.0e-9],
                 'Amplitude of the diurnal variation, north east down [T].'),
    ParameterRow('diurnal_period_s', 86400.0, 'Period of the diurnal variation [s].'),
    ParameterRow('time_of_day_s', 36000.0, 'Time of day at sim time 0 [s] (the diurnal phase).'),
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
