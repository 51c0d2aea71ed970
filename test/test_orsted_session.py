"""End to end: the Ørsted scalar calibration, live (``magcal session --scenario orsted``).

The rotating platform turns a sensor with known eq. 7 temperature and time terms through 84
attitudes at 4 chamber plateaus in the IGRF field of the site; the scalar reference measures
the modulus; the calibration node fits the 24-parameter ``orsted`` model against it. The test
rebuilds the session's design from the same pure modules (platform timeline, chamber program,
sensor thermal model), so it knows the CRLB of that design and the truth of every parameter.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import pathlib
import subprocess

from helmholtz_sim.geomagnetic import AmbientField
from helmholtz_sim.platform_schedule import attitudes, Plateau, PlatformSchedule, PlatformTiming
import numpy as np
import pytest
import yaml

from magcal_node.calibration import CalibrationData, cramer_rao_bound
from magcal_node.field.geomagnetic import DEFAULT_SITE, igrf_modulus, igrf_ned
from magcal_node.sensor.model import calibration_truth, load_sensor_config, SensorModel

REPO = pathlib.Path(__file__).resolve().parents[1]
#: The session's default 10x. (It ran at 5x while the platform woke up every 5 ms of wall time,
#: every 2.5 ticks at 10x: then the platform, driver and scalar reference slipped behind real
#: time on this 2-core machine. A session's platform wakes up once per 25 ticks since, and the
#: short session takes 34 CPU-s at 10x against 67 at 5x, 17 Dec 2026.)
SPEED = ('--speed', '10')
SENSOR = REPO / 'src' / 'magcal_node' / 'config' / 'sensor_orsted.yaml'
DATE = datetime.date(2026, 12, 14)
#: The session's defaults (magcal session --scenario orsted, rotating_platform parameters).
PLATEAUS = [Plateau(10.0, 30.0), Plateau(40.0, 15.0), Plateau(25.0, 40.0), Plateau(10.0, 20.0)]
ATTITUDES, SETTLE, DWELL, PLATEAU_SETTLE = 84, 0.25, 0.5, 30.0
#: Per step: 0.5 s dwell at 100 Hz, and the 4 Hz reference at the two whole quarter seconds.
READINGS, REFERENCE_READINGS, REFERENCE_NOISE = 50, 2, 0.1e-9
#: The platform's default site field beyond IGRF (rotating_platform parameters).
CRUST = (120.0e-9, -40.0e-9, 230.0e-9)
DIURNAL = (20.0e-9, 8.0e-9, -12.0e-9)


def run_session(tmp: pathlib.Path, *extra: str, sensor: pathlib.Path = SENSOR) -> dict:
    """Run ``magcal session --scenario orsted --json``; return its result.

    With, from the saved calibration file, what the JSON leaves out: the reference epoch and
    temperatures and the constant field.
    """
    out = subprocess.run(
        [str(REPO / 'magcal'), 'session', '--scenario', 'orsted', '--date', DATE.isoformat(),
         '--sensor-config', str(sensor), '--json', '--out', str(tmp / 'cal.yaml'),
         '--domain-id', os.environ['ROS_DOMAIN_ID'], '--log-dir', str(tmp / 'logs'),
         *SPEED, *extra],
        capture_output=True, text=True, timeout=240, cwd=tmp)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout)
    saved = yaml.safe_load((tmp / 'cal.yaml').read_text())
    for key in ('reference_time', 'reference_temperature_sensor', 'field'):
        result[key] = saved[key]
    return result


def step_noise(config) -> float:
    """Return the noise of one step's modulus residual [T]: sensor mean and reference mean."""
    sensor = np.sqrt(config.noise_T ** 2 + config.quantization_T ** 2 / 12.0) / np.sqrt(READINGS)
    return float(np.hypot(sensor, REFERENCE_NOISE / np.sqrt(REFERENCE_READINGS)))


@dataclasses.dataclass(frozen=True)
class Design:
    """The platform program of a session: attitudes per plateau, thermal settling [s]."""

    attitudes: int = ATTITUDES
    plateau_settle_s: float = PLATEAU_SETTLE

    def args(self) -> tuple[str, ...]:
        """Return the ``magcal session`` options of this program."""
        return ('--attitudes', str(self.attitudes),
                '--plateau-settle', f'{self.plateau_settle_s:g}')


#: `make test` runs the session's program shortened (about half the sim time: 192 steps, 10 s
#: of settling), `make soak` also the default one (336 steps, 30 s): the same assertions, each
#: against the bound of its own design. (With 96 steps the residual's 20 % bound would be only
#: 2.4 sigma of its sampling spread, 72 degrees of freedom: a test that fails 1 run in 60.)
DESIGNS = [pytest.param(Design(48, 10.0), id='short'),
           pytest.param(Design(), id='default', marks=pytest.mark.slow)]


def design(config, reference_time: float, plateaus=PLATEAUS,
           program: Design = Design()) -> CalibrationData:
    """Rebuild the session's step samples without noise (the design of the CRLB).

    The session's first step began on a whole second; the fit's reference time is the mean
    stamp of step 0's readings, which fixes it. The chamber program and the sensor's thermal
    model then give every step's temperatures, as in the driver.
    """
    first_s = reference_time - (program.plateau_settle_s + SETTLE + (READINGS - 1) * 0.005)
    first_ns = int(round(first_s)) * 1_000_000_000
    main = igrf_ned(DEFAULT_SITE, DATE)
    ambient = AmbientField(tuple(main), CRUST, DIURNAL, 86400.0, 36000.0)
    timing = PlatformTiming.from_seconds(0.01, SETTLE, DWELL, program.plateau_settle_s, 0.0, 1.0)
    schedule = PlatformSchedule(attitudes(program.attitudes, ambient.static_T, 0), ambient,
                                plateaus,
                                timing, start_ns=first_ns)
    schedule.start()
    model = SensorModel(config.ideal())
    for setpoint in schedule.setpoints:
        model.set_chamber(setpoint.zone, setpoint.stamp_ns * 1e-9, setpoint.celsius)
    rows = {name: [] for name in ('raw', 'ref', 'time', 'ts', 'ta')}
    settled_at = None
    while not schedule.complete:
        tick = schedule.advance()
        for event in tick.events:
            if event.settled:
                settled_at = (event.stamp_ns, schedule.field_at(event.step_index
                                                                % program.attitudes,
                                                                event.stamp_ns * 1e-9))
        if settled_at is None:
            continue
        stamp_ns, field = settled_at
        settled_at = None
        t = stamp_ns * 1e-9 + np.arange(READINGS) * 0.01
        rows['raw'].append(np.mean([model.raw(field, tk) for tk in t], axis=0))
        rows['ref'].append(np.linalg.norm(field))
        rows['time'].append(float(np.mean(t)))
        temps = [model.true_temperatures(tk) for tk in t[::10]]
        rows['ts'].append(np.mean([x.sensor_C for x in temps]))
        rows['ta'].append(np.mean([x.electronics_C for x in temps]))
    return CalibrationData(raw=np.array(rows['raw']), reference_scalar=np.array(rows['ref']),
                           time=np.array(rows['time']),
                           temperature_sensor=np.array(rows['ts']),
                           temperature_electronics=np.array(rows['ta']))


def truth_at(config, names, reference_time: float) -> np.ndarray:
    """Return the truth of ``names`` at the fit's reference epoch (temperatures: 20 degC)."""
    return calibration_truth(config).parameters_at(names, reference_time)


@pytest.mark.ros
class TestOrstedSession:
    """The Ørsted session recovers the 24 parameters at the bound of its design."""

    @pytest.fixture(scope='class', params=DESIGNS)
    @classmethod
    def program(cls, request) -> Design:
        return request.param

    @pytest.fixture(scope='class')
    @classmethod
    def result(cls, tmp_path_factory, program):
        return run_session(tmp_path_factory.mktemp('orsted'), *program.args())

    @pytest.fixture(scope='class')
    @classmethod
    def config(cls):
        return load_sensor_config(SENSOR)

    def test_fits_all_24_parameters_of_the_orsted_model(self, result, config, program):
        assert result['success'] and result['model'] == 'orsted', result['message']
        assert len(result['parameters']) == 24 and not result['unobservable']
        assert result['reference_temperature_sensor'] == config.reference_temperature_C
        # the scalar reference was heard in (almost) every step (336 in the default program)
        assert result['n_samples'] >= 0.9 * program.attitudes * len(PLATEAUS)

    def test_every_parameter_within_four_sigma_of_truth(self, result, config):
        names = list(result['parameters'])
        estimate = np.array([result['parameters'][n] for n in names])
        sigma = np.array([result['std'][n] for n in names])
        error = estimate - truth_at(config, names, result['reference_time'])
        assert np.all(np.abs(error) <= 4.0 * sigma), dict(zip(names, error / sigma))

    def test_reported_sigma_within_one_and_a_half_of_the_bound(self, result, config, program):
        names = list(result['parameters'])
        sigma = np.array([result['std'][n] for n in names])
        tref = result['reference_time']
        data = design(config, tref, program=program)
        bound = cramer_rao_bound(data, 'orsted', 'orsted', truth_at(config, names, tref),
                                 noise_std=step_noise(config), parameter_names=names,
                                 reference_time=tref)
        # steps lost on a busy machine (none when it keeps up) widen the bound as 1/sqrt(N)
        bound *= np.sqrt(data.n_samples / (result['n_samples'] - result['n_rejected']))
        ratio = sigma / bound
        assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), dict(zip(names, ratio))

    def test_residual_matches_sensor_plus_reference_noise(self, result, config):
        n = result['n_samples'] - result['n_rejected']
        floor = step_noise(config) * np.sqrt(1.0 - 24 / n)
        assert abs(result['residual_rms_T'] / floor - 1.0) < 0.2, result['residual_rms_T']


@pytest.fixture(scope='module')
def constant_sensor(tmp_path_factory) -> pathlib.Path:
    """Write the Ørsted sensor held at 25 degC (start, chamber) and without drifts."""
    values = yaml.safe_load(SENSOR.read_text())
    values.update(temperature_C=25.0, electronics_temperature_C=25.0,
                  ambient_temperature_C=25.0, offset_drift_T_per_s=[0.0] * 3,
                  sensitivity_drift_per_s=[0.0] * 3)
    path = tmp_path_factory.mktemp('constant') / 'sensor.yaml'
    path.write_text(yaml.safe_dump(values))
    return path


def static_truth(config, names) -> np.ndarray:
    """Return the static truth at 25 degC (where the constant sessions run) for ``names``."""
    truth = calibration_truth(config).parameters
    d = 25.0 - config.reference_temperature_C
    values = []
    for name in names:
        group, axis = name.split('_')
        value = truth[name]
        if group == 'b0':
            value += truth[f'bA_{axis}'] * d
        elif group == 'S0':
            value += (truth[f'SS_{axis}'] + truth[f'SA_{axis}']) * d
        values.append(value)
    return np.array(values)


SHORT = ('--plateaus', '25', '--plateau-settle', '5')


@pytest.mark.ros
def test_constant_temperatures_leave_the_temperature_terms_undetermined(
        tmp_path, constant_sensor):
    result = run_session(tmp_path, *SHORT, sensor=constant_sensor)
    assert result['success'], result['message']
    temperature_terms = [f'{g}_{i}' for g in ('bA', 'SA', 'SS') for i in (1, 2, 3)]
    for name in temperature_terms:
        assert name not in result['parameters']
        assert any(f'({name})' in u for u in result['unobservable']), result['unobservable']
    assert any('temperature does not vary' in w for w in result['warnings']), result['warnings']
    # the static fit stands: it absorbs the terms at 25 degC
    static = [f'{g}_{i}' for g in ('b0', 'S0', 'u') for i in (1, 2, 3)]
    config = load_sensor_config(constant_sensor)
    error = np.array([result['parameters'][n] for n in static]) - static_truth(config, static)
    sigma = np.array([result['std'][n] for n in static])
    assert np.all(np.abs(error) <= 4.0 * sigma), dict(zip(static, error / sigma))


@pytest.mark.ros
def test_igrf_modulus_as_reference_is_off_by_the_crustal_field(tmp_path, constant_sensor):
    result = run_session(tmp_path, *SHORT, '--field', 'igrf', sensor=constant_sensor)
    assert result['success'], result['message']
    igrf = igrf_modulus(DEFAULT_SITE, DATE)
    assert result['field'] == pytest.approx(igrf, rel=1e-12)
    # The calibration scales the readings to IGRF's modulus, not the site's true field: the
    # sensitivities come out too large by F_true / F_IGRF (the crustal field, ~5e-3 here).
    ambient = AmbientField(tuple(igrf_ned(DEFAULT_SITE, DATE)), CRUST, DIURNAL, 86400.0, 36000.0)
    t = result['reference_time'] + np.arange(0.0, 63.0, 1.0)
    true = float(np.mean(np.linalg.norm(ambient.at(t), axis=1)))
    config = load_sensor_config(constant_sensor)
    names = [f'S0_{i}' for i in (1, 2, 3)]
    scale = np.array([result['parameters'][n] for n in names]) / static_truth(config, names)
    assert 3e-3 < true / igrf - 1.0 < 1e-2
    assert np.all(np.abs(scale - true / igrf) < 2e-5), (scale, true / igrf)


def test_session_options_of_the_orsted_scenario_are_checked_before_any_node_starts(tmp_path):
    from magcal_node.calibration.errors import MagcalError
    from helmholtz_sim.session.scenarios import parse_plateaus

    assert parse_plateaus('10/30,40/15, 25') == ([10.0, 40.0, 25.0], [30.0, 15.0, 25.0])
    for bad in ('10/20/30', 'warm', '500'):
        with pytest.raises(MagcalError):
            parse_plateaus(bad)
    for args, message in ((['--site', '95,0'], 'latitude'), (['--date', '2040-01-01'], '2030'),
                          (['--field', '1T'], 'igrf or between'),
                          (['--attitudes', '4'], 'at least 12')):
        out = subprocess.run([str(REPO / 'magcal'), 'session', '--scenario', 'orsted', *args],
                             capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert out.returncode != 0 and message in out.stderr, (args, out.stderr)
    out = subprocess.run([str(REPO / 'magcal'), 'session', '--site', '55,11'],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode != 0 and 'belong to --scenario orsted' in out.stderr
