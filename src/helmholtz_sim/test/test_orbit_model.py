"""The orbit scenario's pure model: orbit, Sun and eclipses, frames, field, spacecraft readings."""

from __future__ import annotations

import datetime
import math

from helmholtz_sim.orbit_model import (
    gmst_rad, in_eclipse, ModelErrorField, OrbitModel, OrbitModelError, parse_tle, rotate_z,
    sun_direction)
from helmholtz_sim.orbit_scenario import build_spacecraft, DEFAULT_TLE, defaults
from helmholtz_sim.orbit_spacecraft import follow_air
import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from magcal_node.field.geomagnetic import igrf_ned, Site

DAY = 86400.0


@pytest.fixture(scope='module')
def orbit() -> OrbitModel:
    return OrbitModel(DEFAULT_TLE)


@pytest.fixture(scope='module')
def day(orbit):
    """Return the default orbit over a day at 10 s."""
    return orbit.state(orbit.epoch_unix_s + np.arange(0.0, DAY, 10.0))


def test_default_tle_is_a_near_polar_leo_in_the_orsted_range(orbit, day):
    assert datetime.datetime.fromtimestamp(orbit.epoch_unix_s, datetime.timezone.utc) == \
        datetime.datetime(2026, 12, 24, tzinfo=datetime.timezone.utc)
    altitude = day.altitude_m
    assert 650e3 <= altitude.min() and altitude.max() <= 860e3
    assert altitude.max() - altitude.min() > 100e3          # eccentric, as Ørsted's was
    normal = np.cross(day.position_m, day.velocity_m_s)
    inclination = np.degrees(np.arccos(normal[:, 2] / np.linalg.norm(normal, axis=1)))
    assert np.all(np.abs(inclination - 96.5) < 0.2)
    speed = np.linalg.norm(day.velocity_m_s, axis=1)
    assert np.all((7.3e3 < speed) & (speed < 7.7e3))


def test_eclipse_fraction_matches_the_shadow_geometry(orbit, day):
    """About a third in shadow for a low beta angle, one eclipse per revolution."""
    fraction = float(np.mean(day.eclipse))
    sun = day.sun[0]
    normal = np.cross(day.position_m[0], day.velocity_m_s[0])
    beta = math.asin(abs(float(np.dot(normal / np.linalg.norm(normal), sun))))
    radius = float(np.mean(np.linalg.norm(day.position_m, axis=1)))
    # circular-orbit fraction in a cylinder of the Earth's radius at this beta angle
    expected = math.acos(math.sqrt(max(radius ** 2 - 6378137.0 ** 2, 0.0))
                         / (radius * math.cos(beta))) / math.pi
    assert abs(fraction - expected) < 0.02
    entries = np.count_nonzero(np.diff(day.eclipse.astype(int)) == 1)
    revolutions = 14.43
    assert abs(entries - revolutions) <= 1


def test_sun_at_the_december_solstice_is_near_the_southern_tropic():
    sun = sun_direction(datetime.datetime(2026, 12, 21, 15, 50,
                                          tzinfo=datetime.timezone.utc).timestamp())[0]
    declination = math.degrees(math.asin(sun[2]))
    assert abs(declination + 23.44) < 0.02
    assert abs(np.linalg.norm(sun) - 1.0) < 1e-12


def test_shadow_is_behind_the_earth_within_its_radius():
    sun = np.array([[1.0, 0.0, 0.0]] * 4)
    points = np.array([[-7e6, 0, 0], [7e6, 0, 0], [-7e6, 6.5e6, 0], [-7e6, 0, 6.0e6]])
    assert in_eclipse(points, sun).tolist() == [True, False, False, True]


def test_gmst_turns_once_a_sidereal_day():
    t0 = 1798070400.0
    step = gmst_rad(np.array([t0, t0 + 86164.0905]))
    assert abs(((step[1] - step[0] + math.pi) % (2 * math.pi)) - math.pi) < 1e-5
    # 2000-01-01 12:00 UT: GMST = 18.697374558 h
    assert abs(gmst_rad(946728000.0) - 18.697374558 / 24 * 2 * math.pi) < 1e-9


def test_igrf_in_teme_agrees_with_the_sites_ned_field(orbit):
    """Frames: a point above a site, through TEME and back, gives ppigrf's own NED field."""
    site = Site(55.0, 12.0, 0.0)
    t = np.array([orbit.epoch_unix_s + 5000.0])
    gmst = gmst_rad(t)
    lat, lon = math.radians(site.latitude_deg), math.radians(site.longitude_deg)
    # a geocentric point (spherical Earth at 6371.2 km) at the site's latitude and longitude
    radius = 6371.2e3 + 700e3
    ef = radius * np.array([[math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon),
                             math.sin(lat)]])
    teme = rotate_z(ef, -gmst)
    state = orbit.state(t)
    state = type(state)(t, teme, state.velocity_m_s, gmst, state.sun, state.eclipse)
    field_teme = orbit.field_model(state)[0]
    field_ef = rotate_z(field_teme[None, :], gmst)[0]
    north = np.array([-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon),
                      math.cos(lat)])
    east = np.array([-math.sin(lon), math.cos(lon), 0.0])
    down = -ef[0] / radius
    ned = np.array([field_ef @ north, field_ef @ east, field_ef @ down])
    # ppigrf.igrf takes geodetic coordinates: ask it at the geodetic point of that position
    from helmholtz_sim.orbit_model import geodetic_altitude_m
    import ppigrf

    p = math.hypot(ef[0, 0], ef[0, 1])
    e2 = (1 / 298.257223563) * (2 - 1 / 298.257223563)
    geodetic_lat = math.atan2(ef[0, 2], p * (1 - e2))
    for _ in range(5):
        n = 6378137.0 / math.sqrt(1 - e2 * math.sin(geodetic_lat) ** 2)
        h = p / math.cos(geodetic_lat) - n
        geodetic_lat = math.atan2(ef[0, 2], p * (1 - e2 * n / (n + h)))
    assert abs(h - geodetic_altitude_m(ef)[0]) < 1.0
    e_, n_, u_ = ppigrf.igrf(site.longitude_deg, math.degrees(geodetic_lat), h * 1e-3,
                             datetime.datetime(2026, 12, 24))
    # ppigrf's NED is geodetic: its up leans north of the radial by the latitude difference
    d = geodetic_lat - lat
    ned_geodetic = np.array([math.cos(d) * ned[0] + math.sin(d) * ned[2], ned[1],
                             -math.sin(d) * ned[0] + math.cos(d) * ned[2]])
    reference = 1e-9 * np.array([float(np.ravel(n_)[0]), float(np.ravel(e_)[0]),
                                 -float(np.ravel(u_)[0])])
    assert np.max(np.abs(ned_geodetic - reference)) < 0.5e-9
    assert igrf_ned(site, datetime.date(2026, 12, 24)).shape == (3,)


def test_field_model_is_smooth_enough_for_a_spline_through_10s_samples(orbit):
    t = orbit.epoch_unix_s + np.arange(0.0, 3000.0)
    model = orbit.field_model(orbit.state(t))
    spline = CubicSpline(t[::10], model[::10], axis=0)
    assert np.max(np.abs(spline(t[5:-5]) - model[5:-5])) < 0.01e-9


def test_nadir_attitude_points_z_down_and_spin_turns_about_it(day):
    nadir = OrbitModel(DEFAULT_TLE, attitude='nadir')
    spin = OrbitModel(DEFAULT_TLE, attitude='spin', spin_period_s=600.0)
    q_n, q_s = nadir.attitude(day), spin.attitude(day)
    z_world = Rotation.from_quat(q_n).apply([0.0, 0.0, 1.0])
    down = -day.position_m / np.linalg.norm(day.position_m, axis=1)[:, None]
    assert np.max(np.linalg.norm(z_world - down, axis=1)) < 1e-12
    relative = (Rotation.from_quat(q_n).inv() * Rotation.from_quat(q_s)).as_rotvec()
    angle = 2 * math.pi * (day.unix_s - nadir.epoch_unix_s) / 600.0
    expected = (angle + math.pi) % (2 * math.pi) - math.pi
    assert np.allclose(relative[:, :2], 0.0, atol=1e-12)
    assert np.allclose(np.angle(np.exp(1j * (relative[:, 2] - expected))), 0.0, atol=1e-9)


def test_model_error_field_is_seeded_and_of_the_stated_size(orbit, day):
    field = ModelErrorField(3e-9, 2e-9, rng_seed=4)
    a = field.at(day.position_ef_m, day.gmst, day.sun, day.unix_s)
    where = (day.position_ef_m, day.gmst, day.sun, day.unix_s)
    b = ModelErrorField(3e-9, 2e-9, rng_seed=4).at(*where)
    c = ModelErrorField(3e-9, 2e-9, rng_seed=5).at(*where)
    assert np.array_equal(a, b) and not np.allclose(a, c)
    rms = float(np.sqrt(np.mean(a ** 2)))
    assert 1.5e-9 < rms < 6e-9


def test_bad_tle_and_attitude_are_named():
    with pytest.raises(OrbitModelError, match='two element lines'):
        parse_tle('not a tle')
    with pytest.raises(OrbitModelError, match="'nadir' or 'spin'"):
        OrbitModel(DEFAULT_TLE, attitude='tumble')


def test_temperatures_follow_the_eclipses_with_two_time_constants():
    boundaries = np.array([0.0, 1000.0])
    air = np.array([10.0, 30.0])
    t = np.array([0.0, 500.0, 1000.0, 1500.0])
    fast = follow_air(t, 20.0, 100.0, boundaries, air)
    assert fast[0] == 20.0
    assert abs(fast[1] - (10.0 + 10.0 * math.exp(-5.0))) < 1e-12
    assert abs(fast[3] - (30.0 + (fast[2] - 30.0) * math.exp(-5.0))) < 1e-12
    craft = build_spacecraft(defaults(days=0.25))
    ts, ta = craft.true_temperatures(np.arange(0.0, craft.readings, 10.0))
    assert np.ptp(ts) > 8.0 and np.ptp(ta) > 2.0          # the orbit drives both
    assert np.corrcoef(np.diff(ts), np.diff(ta))[0, 1] < 0.95   # different time constants


def test_readings_do_not_depend_on_the_chunks_they_are_asked_in():
    craft = build_spacecraft(defaults(days=0.1, rng_seed=3))
    whole = craft.readings_between(0, 5000)
    parts = [craft.readings_between(a, b) for a, b in ((0, 1234), (1234, 3700), (3700, 5000))]
    # the noise is keyed by reading: equal; the field's evaluation: to its rounding
    for name in ('attitude', 'temperature_sensor', 'current'):
        assert np.array_equal(getattr(whole, name),
                              np.concatenate([getattr(p, name) for p in parts]))
    for name in ('raw', 'scalar', 'field_model'):
        assert np.allclose(getattr(whole, name),
                           np.concatenate([getattr(p, name) for p in parts]), rtol=0,
                           atol=1e-17)


def test_readings_are_the_forward_model_of_the_truth():
    """Noise-free: raw = S P R R(q)^T B + b + C I, the Overhauser |B|, the camera exact."""
    from magcal_node.calibration.models.geometry import (nonorthogonality_matrix,
                                                         rotation_matrix_zyx)

    craft = build_spacecraft(defaults(days=0.02, camera_noise_arcsec=0.0,
                                      scalar_noise_T=0.0))
    craft.sensor = craft.sensor.ideal()
    r = craft.readings_between(0, 600)
    assert np.allclose(r.attitude, r.attitude_true)
    assert np.allclose(r.scalar, np.linalg.norm(r.field_true, axis=1), rtol=0, atol=1e-15)
    s = craft.sensor
    cam = Rotation.from_quat(r.attitude_true).inv().apply(r.field_true)
    pr = nonorthogonality_matrix(s.nonorthogonality_rad) @ rotation_matrix_zyx(
        s.misalignment_rad)
    t = r.time - craft.start_unix_s
    ts, ta = craft.true_temperatures(t)
    sens = (np.array(s.sensitivity) + np.outer(ta - 20, s.sensitivity_tempco_electronics_per_C)
            + np.outer(ts - 20, s.sensitivity_tempco_per_C)
            + np.outer(t, s.sensitivity_drift_per_s))
    offset = (np.array(s.offset_T) + np.outer(ta - 20, s.offset_tempco_T_per_C)
              + np.outer(t, s.offset_drift_T_per_s))
    expected = sens * (cam @ pr.T) + offset + r.current @ craft.craft.coupling.T
    assert np.max(np.abs(r.raw - expected)) < 1e-15
    assert np.all(np.abs(r.current) <= 0.1) and np.ptp(r.current[:, 0]) > 0.0


def test_the_shipped_tle_file_is_the_default_orbit():
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'orbit_tle.txt'
    from_file = build_spacecraft(defaults(days=0.01, tle_file=str(path)))
    default = build_spacecraft(defaults(days=0.01))
    assert from_file.start_unix_s == default.start_unix_s
    a, b = from_file.readings_between(0, 100), default.readings_between(0, 100)
    assert np.array_equal(a.raw, b.raw) and np.array_equal(a.attitude, b.attitude)
    with pytest.raises(OrbitModelError, match='cannot read the TLE file'):
        build_spacecraft(defaults(tle_file=str(path.with_name('missing.txt'))))
