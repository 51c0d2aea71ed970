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


#: Grid of the positions at which :func:`igrf_enu` evaluates IGRF: 1e-4 deg (~11 m) and 10 m.
#: The main field's gradient is a few nT/km, so a reading gets its cell's field to ~0.1 nT.
IGRF_GRID_DEG = 1e-4
IGRF_GRID_M = 10.0


def check_positions(latitude_deg, longitude_deg, altitude_m) -> None:
    """Raise ValueError naming the first position outside IGRF's range (as :class:`Site`).

    Latitude -90..90 deg, longitude -180..360 deg, altitude -1 km..1000 km; NaN is outside.
    """
    checks = (('latitude', latitude_deg, -90.0, 90.0, 'deg'),
              ('longitude', longitude_deg, -180.0, 360.0, 'deg'),
              ('altitude', altitude_m, -1000.0, 1.0e6, 'm'))
    for name, values, low, high, unit in checks:
        values = np.asarray(values, dtype=float).ravel()
        bad = np.flatnonzero(~((values >= low) & (values <= high)))
        if len(bad):
            raise ValueError(f'{name} {values[bad[0]]:g} {unit} (position {int(bad[0])}) is '
                             f"outside IGRF's range {low:g}..{high:g} {unit}")


def igrf_enu(latitude_deg, longitude_deg, altitude_m, date: datetime.date
             ) -> NDArray[np.float64]:
    """Return the IGRF-14 main field at each position on ``date``, world ENU (east, north, up).

    ``latitude_deg``, ``longitude_deg`` (geodetic) and ``altitude_m`` are arrays of one length
    N (or scalars); the result is (N, 3) [T]. The field is evaluated once per cell of
    :data:`IGRF_GRID_DEG` x :data:`IGRF_GRID_M` (the first position in it), so a log's
    thousands of fixes of a hovering vehicle cost one evaluation. One date for every position:
    the secular variation over a day is below 1 nT. Raises ValueError for a position outside
    IGRF's range (:func:`check_positions`) or a date outside 1900-2030.
    """
    import ppigrf

    lat = np.atleast_1d(np.asarray(latitude_deg, dtype=float))
    lon = np.atleast_1d(np.asarray(longitude_deg, dtype=float))
    alt = np.atleast_1d(np.asarray(altitude_m, dtype=float))
    lat, lon, alt = np.broadcast_arrays(lat, lon, alt)
    check_positions(lat, lon, alt)
    if not 1900 <= date.year <= 2030:
        raise ValueError(f'IGRF-14 covers 1900-2030, not {date.isoformat()}')
    cells = np.stack([np.round(lat / IGRF_GRID_DEG), np.round(lon / IGRF_GRID_DEG),
                      np.round(alt / IGRF_GRID_M)], axis=1)
    _, first, inverse = np.unique(cells, axis=0, return_index=True, return_inverse=True)
    moment = datetime.datetime(date.year, date.month, date.day)
    east, north, up = ppigrf.igrf(lon[first], lat[first], alt[first] * 1e-3, moment)
    field = 1e-9 * np.stack([np.ravel(east), np.ravel(north), np.ravel(up)], axis=1)
    return np.ascontiguousarray(field[np.ravel(inverse)])


def igrf_geocentric(radius_m, colatitude_rad, longitude_rad, date: datetime.date
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Return IGRF-14 (B_r, B_theta, B_phi) [T] at geocentric points on ``date``.

    ``radius_m`` [m], ``colatitude_rad`` and ``longitude_rad`` [rad] are arrays of one shape
    (N,); B_theta points south, B_phi east (``ppigrf.igrf_gc``). One date for all points: the
    coefficients' secular variation within a day (< 0.3 nT) is not followed.
    """
    import ppigrf

    moment = datetime.datetime(date.year, date.month, date.day)
    b_r, b_theta, b_phi = ppigrf.igrf_gc(np.asarray(radius_m, dtype=float) * 1e-3,
                                         np.degrees(colatitude_rad), np.degrees(longitude_rad),
                                         moment)
    return (1e-9 * np.ravel(b_r), 1e-9 * np.ravel(b_theta), 1e-9 * np.ravel(b_phi))
