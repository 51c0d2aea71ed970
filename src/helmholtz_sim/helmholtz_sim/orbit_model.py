"""A satellite in low Earth orbit as pure functions of time (no ROS, SI units).

The frames, stated once:

- **TEME** (true equator, mean equinox): the inertial frame of SGP4. The orbit (``sgp4``,
  from a TLE), the Sun, the field handed to a fit (:meth:`OrbitModel.field_model`) and the
  star camera's attitude are all in it. It is the *world* frame of the calibration: a
  camera quaternion ``q`` (x, y, z, w) maps camera vectors into TEME, so the field in the
  camera frame is ``R(q)^T B_teme`` (the CONTRACTS convention).
- **Earth-fixed (pseudo Earth-fixed, PEF)**: TEME turned about its z axis by the Greenwich
  mean sidereal time (IAU 1982 GMST, UT1 taken equal to UTC, no polar motion):
  ``r_ef = Rz(gmst) r_teme``. IGRF-14 is evaluated there (geocentric radius, colatitude,
  longitude through ``ppigrf.igrf_gc``) and its spherical components turned back into
  TEME. The errors of this Earth-rotation model (UT1-UTC < 0.9 s, polar motion ~0.3'') move
  the evaluation point by < 0.5 km: the truth and the model share it, so it is no error here.
- **Camera = body**: the star camera is mounted on the body axes (identity mounting), so
  the camera attitude is the spacecraft attitude: ``nadir`` (z to nadir, y to the negative
  orbit normal, x near the velocity) or ``spin`` (that frame turned about z at
  ``spin_period_s``).
- **Sensor**: the fluxgate's orthonormal frame is the camera frame turned by the sensor
  config's ``misalignment_rad`` (the unknown magnetometer-to-camera rotation of the vector
  fit), then eq. 3-7 of the seed (:mod:`magcal_node.sensor.model`) make its raw reading.

The Sun: the Astronomical Almanac's low-precision formula (mean longitude, mean anomaly,
ecliptic longitude with the equation of centre, mean obliquity; about 0.01 deg from 1950 to
2050), taken as a direction in TEME (the mean-of-date equator and equinox, within an
arcminute of TEME's). The Earth's shadow is a cylinder of the equatorial radius: a
satellite is in eclipse when it is behind the Earth (``r . s < 0``) and within ``R_E`` of the
Sun line. (No penumbra: the transition takes ~10 s at LEO, shorter than the thermal time
constants.)

What IGRF does not hold (the model-error floor of the vector fit), seeded:

- a *crustal* part fixed to the Earth: a sum of random plane waves of 400-4000 km wavelength
  in the Earth-fixed frame, ``crustal_rms_T`` rms per component. It stands for the field the
  model lacks, not for geophysics (it is not a potential field);
- an *external* part: a uniform field along the Earth's axis and along the Sun line, each
  a sum of three slow sinusoids (periods 3-12 h), ``external_rms_T`` rms in all.

The Overhauser and the fluxgate both see IGRF plus these; a fit gets IGRF alone.
"""

from __future__ import annotations

from dataclasses import dataclass
import datetime
import math
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Earth's equatorial radius [m] (WGS84) and the shadow cylinder's radius.
EARTH_RADIUS_M = 6378137.0
#: WGS84 flattening (for the geodetic altitude).
FLATTENING = 1.0 / 298.257223563
#: The Julian date of J2000.0 (2000-01-01 12:00 TT, taken as UTC here).
J2000 = 2451545.0
UNIX_EPOCH_JD = 2440587.5


class OrbitModelError(ValueError):
    """A TLE that does not parse, or an orbit that SGP4 cannot propagate."""


def parse_tle(text: str) -> tuple[str, str]:
    """Return the two element lines of a TLE text (an optional name line first)."""
    lines = [ln.rstrip() for ln in str(text).strip().splitlines() if ln.strip()]
    ones = [ln for ln in lines if ln.startswith('1 ')]
    twos = [ln for ln in lines if ln.startswith('2 ')]
    if len(ones) != 1 or len(twos) != 1:
        raise OrbitModelError('a TLE is two element lines, "1 ..." and "2 ..." (an optional '
                              'name line before them)')
    return ones[0], twos[0]


def julian_date(unix_s: ArrayLike) -> NDArray[np.float64]:
    """Return the Julian date of Unix time(s) ``unix_s`` [s] (UTC)."""
    return UNIX_EPOCH_JD + np.asarray(unix_s, dtype=float) / 86400.0


def gmst_rad(unix_s: ArrayLike) -> NDArray[np.float64]:
    """Return the Greenwich mean sidereal time [rad] (IAU 1982; UT1 = UTC)."""
    t = np.asarray(unix_s, dtype=float)
    # Julian centuries from J2000 in two parts, to keep the large product precise.
    days = (t - 946728000.0) / 86400.0
    cent = days / 36525.0
    seconds = (67310.54841 + (876600.0 * 3600.0) * cent + 8640184.812866 * cent
               + 0.093104 * cent ** 2 - 6.2e-6 * cent ** 3)
    return np.mod(seconds, 86400.0) / 86400.0 * 2.0 * math.pi


def rotate_z(vectors: NDArray[np.float64], angle: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``Rz(angle) v`` row by row, ``Rz`` taking TEME to Earth-fixed (passive)."""
    c, s = np.cos(angle), np.sin(angle)
    x, y, z = vectors[:, 0], vectors[:, 1], vectors[:, 2]
    return np.stack([c * x + s * y, -s * x + c * y, z], axis=1)


def sun_direction(unix_s: ArrayLike) -> NDArray[np.float64]:
    """Return the unit vector to the Sun (N, 3) in TEME (Astronomical Almanac, low precision)."""
    n = julian_date(unix_s) - J2000
    mean_longitude = np.radians(280.460 + 0.9856474 * n)
    anomaly = np.radians(357.528 + 0.9856003 * n)
    ecliptic = mean_longitude + np.radians(1.915 * np.sin(anomaly)
                                           + 0.020 * np.sin(2.0 * anomaly))
    obliquity = np.radians(23.439 - 4.0e-7 * n)
    return np.stack([np.cos(ecliptic), np.cos(obliquity) * np.sin(ecliptic),
                     np.sin(obliquity) * np.sin(ecliptic)], axis=-1).reshape(-1, 3)


def in_eclipse(position_m: NDArray[np.float64], sun: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Return whether each position [m] is in the cylindrical shadow (sun: unit vectors)."""
    along = np.einsum('ij,ij->i', position_m, sun)
    across = np.linalg.norm(position_m - along[:, None] * sun, axis=1)
    return (along < 0.0) & (across < EARTH_RADIUS_M)


def geodetic_altitude_m(position_ef_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the altitude above the WGS84 ellipsoid [m] of Earth-fixed positions (Bowring)."""
    a = EARTH_RADIUS_M
    f = FLATTENING
    b = a * (1.0 - f)
    e2 = f * (2.0 - f)
    ep2 = e2 / (1.0 - e2)
    p = np.hypot(position_ef_m[:, 0], position_ef_m[:, 1])
    z = position_ef_m[:, 2]
    theta = np.arctan2(z * a, p * b)
    lat = np.arctan2(z + ep2 * b * np.sin(theta) ** 3, p - e2 * a * np.cos(theta) ** 3)
    n = a / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
    return p / np.cos(lat) - n


def igrf_earth_fixed(position_ef_m: NDArray[np.float64], date: datetime.date
                     ) -> NDArray[np.float64]:
    """Return IGRF-14 (N, 3) [T] at Earth-fixed positions [m], Earth-fixed cartesian axes."""
    from magcal_node.field.geomagnetic import igrf_geocentric

    x, y, z = position_ef_m[:, 0], position_ef_m[:, 1], position_ef_m[:, 2]
    radius = np.sqrt(x * x + y * y + z * z)
    theta = np.arccos(np.clip(z / radius, -1.0, 1.0))
    phi = np.arctan2(y, x)
    b_r, b_theta, b_phi = igrf_geocentric(radius, theta, phi, date)
    st, ct, sp, cp = np.sin(theta), np.cos(theta), np.sin(phi), np.cos(phi)
    return np.stack([b_r * st * cp + b_theta * ct * cp - b_phi * sp,
                     b_r * st * sp + b_theta * ct * sp + b_phi * cp,
                     b_r * ct - b_theta * st], axis=1)


def nadir_frame(position_m: NDArray[np.float64], velocity_m_s: NDArray[np.float64]
                ) -> NDArray[np.float64]:
    """Return (N, 3, 3) matrices whose columns are the nadir frame's x, y, z in TEME."""
    z = -position_m / np.linalg.norm(position_m, axis=1)[:, None]
    normal = np.cross(position_m, velocity_m_s)
    y = -normal / np.linalg.norm(normal, axis=1)[:, None]
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=2)


@dataclass(frozen=True)
class ModelErrorField:
    """The seeded crustal and external field IGRF does not hold (module docstring) [T]."""

    crustal_rms_T: float = 3.0e-9
    external_rms_T: float = 2.0e-9
    rng_seed: int = 0
    waves: int = 48

    def _crustal_terms(self):
        rng = np.random.default_rng([self.rng_seed, 77])
        direction = rng.normal(size=(self.waves, 3))
        direction /= np.linalg.norm(direction, axis=1)[:, None]
        wavelength = rng.uniform(4.0e5, 4.0e6, self.waves)
        k = direction * (2.0 * math.pi / wavelength)[:, None]
        phase = rng.uniform(0.0, 2.0 * math.pi, self.waves)
        # Each wave's amplitude vector; the sum of cosines has rms amplitude / sqrt(2) each.
        amplitude = rng.normal(size=(self.waves, 3)) * (
            self.crustal_rms_T * math.sqrt(2.0 / self.waves))
        return k, phase, amplitude

    def _external_terms(self):
        rng = np.random.default_rng([self.rng_seed, 78])
        period = rng.uniform(3.0 * 3600.0, 12.0 * 3600.0, (2, 3))
        phase = rng.uniform(0.0, 2.0 * math.pi, (2, 3))
        amplitude = rng.normal(size=(2, 3)) * self.external_rms_T / math.sqrt(3.0)
        return period, phase, amplitude

    def at(self, position_ef_m: NDArray[np.float64], gmst: NDArray[np.float64],
           sun_teme: NDArray[np.float64], unix_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the crustal plus external field (N, 3) in TEME [T]."""
        k, phase, amplitude = self._crustal_terms()
        crustal_ef = np.cos(position_ef_m @ k.T + phase) @ amplitude
        crustal = rotate_z(crustal_ef, -gmst)
        period, ext_phase, ext_amp = self._external_terms()
        t = np.asarray(unix_s, dtype=float)[:, None]
        scale = np.sin(2.0 * math.pi * t / period[None, 0] + ext_phase[0]) @ ext_amp[0]
        sun_scale = np.sin(2.0 * math.pi * t / period[None, 1] + ext_phase[1]) @ ext_amp[1]
        axis = np.array([0.0, 0.0, 1.0])
        return crustal + scale[:, None] * axis + sun_scale[:, None] * sun_teme


@dataclass(frozen=True)
class OrbitState:
    """Positions, velocities and the derived quantities at a set of times (all (N, ...))."""

    unix_s: NDArray[np.float64]
    position_m: NDArray[np.float64]        # TEME
    velocity_m_s: NDArray[np.float64]      # TEME
    gmst: NDArray[np.float64]              # rad
    sun: NDArray[np.float64]               # unit, TEME
    eclipse: NDArray[np.bool_]

    @property
    def position_ef_m(self) -> NDArray[np.float64]:
        """Return the Earth-fixed position [m]."""
        return rotate_z(self.position_m, self.gmst)

    @property
    def altitude_m(self) -> NDArray[np.float64]:
        """Return the geodetic altitude [m]."""
        return geodetic_altitude_m(self.position_ef_m)


class OrbitModel:
    """The orbit of a TLE, its field and its attitude (see the module docstring)."""

    def __init__(self, tle_text: str, attitude: str = 'spin', spin_period_s: float = 600.0,
                 field_date: Optional[datetime.date] = None,
                 model_error: ModelErrorField = ModelErrorField()) -> None:
        """Parse the TLE; ``field_date`` is IGRF's date (default the TLE epoch's)."""
        from sgp4.api import Satrec

        line1, line2 = parse_tle(tle_text)
        try:
            self._sat = Satrec.twoline2rv(line1, line2)
        except (ValueError, IndexError) as err:
            raise OrbitModelError(f'the TLE does not parse: {err}') from None
        if attitude not in ('nadir', 'spin'):
            raise OrbitModelError(f"attitude must be 'nadir' or 'spin', not {attitude!r}")
        if attitude == 'spin' and not spin_period_s > 0.0:
            raise OrbitModelError('spin_period_s must be positive')
        self.attitude_mode = attitude
        self.spin_period_s = float(spin_period_s)
        self.epoch_unix_s = float((self._sat.jdsatepoch - UNIX_EPOCH_JD) * 86400.0
                                  + self._sat.jdsatepochF * 86400.0)
        epoch = datetime.datetime.fromtimestamp(self.epoch_unix_s, datetime.timezone.utc)
        self.field_date = field_date or epoch.date()
        self.model_error = model_error

    def state(self, unix_s: ArrayLike) -> OrbitState:
        """Propagate to Unix times ``unix_s`` [s]; OrbitModelError if SGP4 fails."""
        t = np.atleast_1d(np.asarray(unix_s, dtype=float))
        jd = julian_date(t)
        whole = np.floor(jd - 0.5) + 0.5
        error, r_km, v_km_s = self._sat.sgp4_array(whole, jd - whole)
        if np.any(error):
            raise OrbitModelError(f'SGP4 failed (error code {int(np.max(error))}) at '
                                  f'{int(np.count_nonzero(error))} of {t.size} times')
        position = np.asarray(r_km) * 1e3
        sun = sun_direction(t)
        return OrbitState(t, position, np.asarray(v_km_s) * 1e3, gmst_rad(t), sun,
                          in_eclipse(position, sun))

    def field_model(self, state: OrbitState) -> NDArray[np.float64]:
        """Return IGRF-14 at the satellite (N, 3) in TEME [T]: what a fit is given."""
        return rotate_z(igrf_earth_fixed(state.position_ef_m, self.field_date), -state.gmst)

    def model_error_field(self, state: OrbitState) -> NDArray[np.float64]:
        """Return the crustal and external field (N, 3) in TEME [T] IGRF does not hold."""
        return self.model_error.at(state.position_ef_m, state.gmst, state.sun, state.unix_s)

    def attitude(self, state: OrbitState) -> NDArray[np.float64]:
        """Return the true camera quaternions (N, 4) xyzw, camera -> TEME."""
        from scipy.spatial.transform import Rotation

        frame = nadir_frame(state.position_m, state.velocity_m_s)
        rotation = Rotation.from_matrix(frame)
        if self.attitude_mode == 'spin':
            angle = 2.0 * math.pi * (state.unix_s - self.epoch_unix_s) / self.spin_period_s
            rotation = rotation * Rotation.from_rotvec(
                np.outer(angle, np.array([0.0, 0.0, 1.0])))
        return rotation.as_quat()
