"""magcal export: each format's numbers, applied as that format applies them, give K (raw - b)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.spatial.transform import Rotation
import yaml

from magcal_node.calibration import CalibrationData, fit, load_calibration, save_calibration
from magcal_node.calibration.models.frames import polar_split
from magcal_node.calibration.models.orientations import rotation_matrix
from magcal_node.cli import main as magcal
from magcal_node.deploy.export import export, ExportError, heading_error_deg

SOFT = np.array([[1.004, 0.002, -0.001], [0.002, 0.997, 0.0015], [-0.001, 0.0015, 1.001]])
OFFSET = np.array([1.2e-6, -2.3e-6, 0.4e-6])
YAW_90 = rotation_matrix('YAW_90')


def directions(n=200, rng_seed=5):
    d = np.random.default_rng(rng_seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


def vector_result(mounting=np.eye(3), units='T', gain=1.0, soft=SOFT):
    """Return a noise-free vector fit of a sensor with soft iron ``soft``, offset OFFSET."""
    ref = 50e-6 * directions()
    raw = ref @ np.linalg.inv(mounting @ soft).T + OFFSET
    data = CalibrationData(raw / gain, reference_vector=ref, frame_id='mag',
                           reference_frame_id='coil', units=units)
    result = fit(data, method='vector', robust=False)
    assert result.success
    return result


def raw_readings(n=50, rng_seed=9):
    return 60e-6 * np.random.default_rng(rng_seed).normal(size=(n, 3))


def sensor_frame_truth(result, raw):
    """K (raw - b) [T] from the result's own polar split (the format-independent answer)."""
    split = polar_split(result.matrix)
    return (raw - result.offset) @ split.soft_iron.T


def ardupilot_params(text):
    """Read a Mission Planner .param file: NAME,VALUE lines, '#' comments."""
    lines = [line for line in text.splitlines() if line and not line.startswith('#')]
    return {name: float(value) for name, value in (line.split(',') for line in lines)}


def ardupilot_apply(params, mag_mgauss, orient_matrix=np.eye(3)):
    """AP_Compass_Backend::accumulate_sample: rotate_field, then correct_field.

    correct_field (libraries/AP_Compass/AP_Compass_Backend.cpp): ``mag += offsets``,
    ``mag *= scale_factor`` (when COMPASS_SCALE is a valid scale), then
    ``mag = mat * mag`` with mat(DIA_X, ODI_X, ODI_Y / ODI_X, DIA_Y, ODI_Z /
    ODI_Y, ODI_Z, DIA_Z); the offsets are added, not subtracted.
    """
    p = params
    mat = np.array([[p['COMPASS_DIA_X'], p['COMPASS_ODI_X'], p['COMPASS_ODI_Y']],
                    [p['COMPASS_ODI_X'], p['COMPASS_DIA_Y'], p['COMPASS_ODI_Z']],
                    [p['COMPASS_ODI_Y'], p['COMPASS_ODI_Z'], p['COMPASS_DIA_Z']]])
    ofs = np.array([p['COMPASS_OFS_X'], p['COMPASS_OFS_Y'], p['COMPASS_OFS_Z']])
    rotated = mag_mgauss @ orient_matrix.T
    return ((rotated + ofs) * p['COMPASS_SCALE']) @ mat.T


def px4_params(text):
    """Read a QGroundControl .params file: vehicle, component, name, value, type by tabs."""
    rows = [line.split('\t') for line in text.splitlines() if line and line[0] != '#']
    assert all(len(row) == 5 and row[:2] == ['1', '1'] for row in rows)
    return {row[2]: float(row[3]) for row in rows}


def px4_apply(params, data_gauss, rotation=np.eye(3)):
    """calibration::Magnetometer::Correct: ``_rotation * (_scale * (data - _offset))``.

    src/lib/sensor_calibration/Magnetometer.hpp (Correct, power compensation 0);
    Magnetometer.cpp set_scale puts XSCALE.. on the diagonal, set_offdiagonal puts
    XODIAG at (0,1)/(1,0), YODIAG at (0,2)/(2,0), ZODIAG at (1,2)/(2,1).
    """
    p = params
    scale = np.array([[p['CAL_MAG0_XSCALE'], p['CAL_MAG0_XODIAG'], p['CAL_MAG0_YODIAG']],
                      [p['CAL_MAG0_XODIAG'], p['CAL_MAG0_YSCALE'], p['CAL_MAG0_ZODIAG']],
                      [p['CAL_MAG0_YODIAG'], p['CAL_MAG0_ZODIAG'], p['CAL_MAG0_ZSCALE']]])
    offset = np.array([p['CAL_MAG0_XOFF'], p['CAL_MAG0_YOFF'], p['CAL_MAG0_ZOFF']])
    return (data_gauss - offset) @ scale.T @ rotation.T


class TestRoundTrips:
    def test_ardupilot(self, tmp_path):
        result = vector_result(YAW_90)
        out = export(result, 'ardupilot', tmp_path / 'cal.yaml')
        params = ardupilot_params(out.text)
        raw = raw_readings()
        got = ardupilot_apply(params, raw * 1e7) / 1e7
        assert_allclose(got, sensor_frame_truth(result, raw), rtol=1e-9, atol=0)
        assert_allclose([params[f'COMPASS_OFS_{a}'] for a in 'XYZ'], -OFFSET * 1e7, rtol=1e-6)
        assert_allclose([params[f'COMPASS_DIA_{a}'] for a in 'XYZ'], np.diag(SOFT), rtol=1e-6)
        assert any('COMPASS_ORIENT = 2 (YAW_90)' in note for note in out.notes)

    def test_ardupilot_with_its_orientation_corrects_in_the_rotated_frame(self, tmp_path):
        result = vector_result(YAW_90)
        out = export(result, 'ardupilot', tmp_path / 'cal.yaml', orientation=2)
        params = ardupilot_params(out.text)
        assert params['COMPASS_ORIENT'] == 2
        raw = raw_readings()
        got = ardupilot_apply(params, raw * 1e7, YAW_90) / 1e7
        # With the mounting exactly YAW_90, that is the whole model M (raw - b).
        assert_allclose(got, result.calibrate(raw), rtol=1e-9, atol=0)

    def test_px4(self, tmp_path):
        result = vector_result(YAW_90)
        out = export(result, 'px4', tmp_path / 'cal.yaml')
        params = px4_params(out.text)
        raw = raw_readings()
        got = px4_apply(params, raw * 1e4) / 1e4
        assert_allclose(got, sensor_frame_truth(result, raw), rtol=1e-9, atol=0)
        assert any('CAL_MAG0_ROT = 2 (YAW_90)' in note for note in out.notes)
        with_rot = px4_params(export(result, 'px4', 'cal.yaml', orientation=2).text)
        assert with_rot['CAL_MAG0_ROT'] == 2
        assert_allclose(px4_apply(with_rot, raw * 1e4, YAW_90) / 1e4, result.calibrate(raw),
                        rtol=1e-9, atol=0)

    def test_madgwick_subtracts_the_offset_and_says_what_it_drops(self, tmp_path):
        # Two scales in the horizontal plane, turned 0.7 rad about z: a level sensor that
        # reads K^-1 B has heading atan((a/c) tan(theta)) in the scales' axes, whose largest
        # error (at tan(theta) = sqrt(c/a)) is atan(sqrt(a/c)) - atan(sqrt(c/a)); the largest
        # field distortion is |1/c - 1|.
        a, c = 1.003, 0.996
        turn = Rotation.from_euler('z', 0.7).as_matrix()
        result = vector_result(soft=turn @ np.diag([a, c, 1.0]) @ turn.T)
        out = export(result, 'madgwick', tmp_path / 'cal.yaml')
        doc = yaml.safe_load(out.text)
        assert set(doc) == {'/**/imu_filter_madgwick', '/**/imu_filter'}
        params = doc['/**/imu_filter']['ros__parameters']
        bias = np.array([params[f'mag_bias_{a}'] for a in 'xyz'])
        raw = raw_readings()
        # imu_filter_ros.cpp: mag_compensated = mag_fld - mag_bias_ (per axis, tesla).
        assert_allclose(raw - bias, raw - result.offset, rtol=0, atol=1e-21)
        heading = math.degrees(math.atan(math.sqrt(a / c)) - math.atan(math.sqrt(c / a)))
        (lost,) = out.lost
        assert f'{(1 / c - 1) * 1e6:.0f} ppm' in lost
        assert f'heading by up to {heading:.3g} deg' in lost

    def test_ros_params_names_the_file_the_corrector_loads(self, tmp_path):
        result = vector_result(YAW_90)
        path = tmp_path / 'cal.yaml'
        save_calibration(path, result)
        out = export(result, 'ros-params', tmp_path / '.' / 'cal.yaml')
        doc = yaml.safe_load(out.text)
        assert list(doc) == ['/**/magnetometer_corrector']
        params = doc['/**/magnetometer_corrector']['ros__parameters']
        assert params == {'calibration_file': str(path), 'output_frame': 'sensor'}
        raw = raw_readings()
        back = load_calibration(params['calibration_file'])
        assert_allclose(back.calibrate(raw), result.calibrate(raw), rtol=0, atol=0)
        assert out.lost == []

    def test_counts_export_under_the_fits_mean_gain_and_say_so(self, tmp_path):
        gain = 1.5e-7  # T per count of the simulated driver
        result = vector_result(units='counts', gain=gain)
        out = export(result, 'px4', tmp_path / 'cal.yaml')
        soft = polar_split(result.matrix).soft_iron  # T per count
        assumed = np.cbrt(np.linalg.det(soft))
        assert any(f'{assumed * 1e9:.6g} nT per count' in line for line in out.lost)
        counts = raw_readings() / gain
        truth = (counts - result.offset) @ soft.T
        # A driver that converts with the assumed gain gets K (counts - b) back.
        got = px4_apply(px4_params(out.text), counts * assumed * 1e4) / 1e4
        assert_allclose(got, truth, rtol=1e-9, atol=0)


class TestHeadingError:
    """The madgwick warning's heading error, against a closed form."""

    @pytest.mark.parametrize('turn', [0.0, 0.7])
    def test_two_scales_in_the_plane(self, turn):
        # K = Rz diag(a, c, 1) Rz^T: a level sensor sees K^-1 B, whose heading is
        # atan((a/c) tan(theta)); its largest error, at tan(theta) = sqrt(c/a), is
        # atan(sqrt(a/c)) - atan(sqrt(c/a)).
        a, c = 1.003, 0.996
        rz = Rotation.from_euler('z', turn).as_matrix()
        soft = rz @ np.diag([a, c, 1.0]) @ rz.T
        expected = math.degrees(math.atan(math.sqrt(a / c)) - math.atan(math.sqrt(c / a)))
        assert heading_error_deg(soft) == pytest.approx(expected, rel=1e-9)

    def test_no_soft_iron_no_heading_error(self):
        assert heading_error_deg(np.eye(3)) == pytest.approx(0.0, abs=1e-12)


class TestWhatIsLost:
    def test_orsted_terms_are_named_and_the_export_still_succeeds(self, tmp_path):
        n = 200
        rng = np.random.default_rng(8)
        raw = 50e-6 * directions(n) + 1e-7 + 1e-9 * rng.standard_normal((n, 3))
        data = CalibrationData(raw, time=np.arange(n) * 0.1,
                               temperature_sensor=20 + rng.standard_normal(n) * 5,
                               temperature_electronics=25 + rng.standard_normal(n) * 5)
        result = fit(data, model='orsted', field=50e-6)
        assert result.success and len(result.parameter_names) > 9
        out = export(result, 'ardupilot', tmp_path / 'cal.yaml')
        (lost,) = out.lost
        assert 'temperature and time terms' in lost and 'SS_1' in lost
        # The static part holds exactly: the model at the reference temperatures and time.
        raw = raw_readings()
        got = ardupilot_apply(ardupilot_params(out.text), raw * 1e7) / 1e7
        assert_allclose(got, sensor_frame_truth(result, raw), rtol=1e-9, atol=0)

    def test_a_mounting_that_is_no_standard_rotation_is_named_so(self, tmp_path):
        result = vector_result(rotation_matrix('YAW_30'))  # 15 deg from YAW_45
        for fmt, parameter in (('ardupilot', 'COMPASS_ORIENT'), ('px4', 'CAL_MAG0_ROT')):
            notes = export(result, fmt, tmp_path / 'cal.yaml').notes
            assert any(f'no standard {parameter} rotation (the nearest, 1 YAW_45, is 15.0 deg'
                       in note for note in notes), notes
            assert any('30.000 deg about [0.0000, 0.0000, 1.0000]' in n for n in notes)

    def test_an_improper_rotation_is_reported_lost(self, tmp_path):
        result = vector_result(np.diag([1.0, 1.0, -1.0]))
        out = export(result, 'px4', tmp_path / 'cal.yaml')
        assert any('improper' in line for line in out.lost)


class TestCommandLine:
    def test_out_json_and_stderr(self, tmp_path, capsys):
        cal = tmp_path / 'cal.yaml'
        save_calibration(cal, vector_result(YAW_90))
        out = tmp_path / 'vehicle.param'
        assert magcal(['export', str(cal), '--format', 'ardupilot', '--out', str(out),
                       '--json']) == 0
        captured = capsys.readouterr()
        doc = json.loads(captured.out)
        assert doc['success'] and doc['out'] == str(out) and 'text' not in doc
        assert ardupilot_params(out.read_text()) == doc['parameters']
        assert 'COMPASS_ORIENT = 2' in captured.err
        assert magcal(['export', str(cal), '--format', 'madgwick']) == 0
        captured = capsys.readouterr()
        assert '/**/imu_filter' in captured.out and 'warning: lost:' in captured.err

    def test_out_never_overwrites_the_calibration(self, tmp_path, capsys):
        cal = tmp_path / 'cal.yaml'
        save_calibration(cal, vector_result())
        before = cal.read_bytes()
        assert magcal(['export', str(cal), '--format', 'px4', '--out',
                       str(tmp_path / '.' / 'cal.yaml')]) == 1
        assert 'is the calibration file itself' in capsys.readouterr().err
        assert cal.read_bytes() == before

    @pytest.mark.parametrize('content, args, message', [
        (None, ['--format', 'px4'], 'no such calibration file'),
        ('a: [1, 2\n', ['--format', 'px4'], 'malformed YAML'),
        ('good', ['--format', 'madgwick', '--orientation', '2'], 'applies to ardupilot'),
        ('good', ['--format', 'ardupilot', '--orientation', '38'], 'no ArduPilot rotation'),
        ('failed', ['--format', 'px4'], 'failed fit'),
    ])
    def test_bad_input_is_one_line_and_non_zero(self, tmp_path, capsys, content, args,
                                                message):
        cal = tmp_path / 'cal.yaml'
        if content == 'good':
            save_calibration(cal, vector_result())
        elif content == 'failed':
            result = vector_result()
            result.success, result.message = False, 'too few samples'
            save_calibration(cal, result)
        elif content is not None:
            cal.write_text(content)
        assert magcal(['export', str(cal), *args]) == 1
        err = capsys.readouterr().err.strip()
        assert message in err and '\n' not in err and err.startswith('magcal export: error:')

    def test_formats_are_a_closed_list(self, tmp_path):
        with pytest.raises(ExportError, match='unknown format'):
            export(vector_result(), 'betaflight', tmp_path / 'cal.yaml')


def in_operation(result, *terms):
    """Return ``result`` as a fit in operation with the interference ``terms``.

    Each term is (name, unit, coefficient (3,) [T per unit], delay [s], value_std).
    """
    from magcal_node.calibration.models.interference import InterferenceTerm

    made, names, values = [], list(result.parameter_names), list(result.parameters)
    for name, unit, coefficient, delay, spread in terms:
        made.append(InterferenceTerm(
            name=name, source=f'/{name}:value', unit=unit,
            coefficient=np.asarray(coefficient, float), coefficient_std=np.full(3, 1e-9),
            delay_s=delay, delay_std_s=0.01, reference_value=0.0, value_std=spread))
        names += [f'c_{name}_{a}' for a in 'xyz'] + [f'tau_{name}']
        values += list(coefficient) + [delay]
    return dataclasses.replace(result, method='attitude', parameter_names=names,
                               parameters=np.array(values), interference=made)


CURRENT_C = np.array([310e-9, -140e-9, 520e-9])     # [T/A]
THROTTLE_C = np.array([-4e-6, 2.5e-6, 9e-6])        # [T at full throttle]


def ardupilot_motor(params, u):
    """Return correct_field's motor_offset = COMPASS_MOT * u [mGauss], added after mat."""
    return np.outer(u, [params[f'COMPASS_MOT_{a}'] for a in 'XYZ'])


def px4_power(params, u, kind):
    """Return power * COMP: VehicleMagnetometer's power is the throttle or current_a * 0.001."""
    power = u * 0.001 if kind == 'current' else u
    return np.outer(power, [params[f'CAL_MAG0_{a}COMP'] for a in 'XYZ'])


class TestInterference:
    @pytest.mark.parametrize('unit, coefficient, u, motct', [
        ('A', CURRENT_C, np.linspace(0.0, 40.0, 50), 2),
        ('1', THROTTLE_C, np.linspace(0.0, 1.0, 50), 1)])
    def test_ardupilot_adds_compass_mot_after_the_matrix(self, tmp_path, unit, coefficient, u,
                                                         motct):
        result = in_operation(vector_result(YAW_90), ('load', unit, coefficient, 0.0, 10.0))
        raw = raw_readings() + np.outer(u, coefficient)
        for orientation, matrix in ((None, np.eye(3)), (2, YAW_90)):
            out = export(result, 'ardupilot', tmp_path / 'cal.yaml', orientation=orientation)
            params = ardupilot_params(out.text)
            assert params['COMPASS_MOTCT'] == motct and out.lost == []
            got = (ardupilot_apply(params, raw * 1e7, matrix)
                   + ardupilot_motor(params, u)) / 1e7
            shifted = raw - np.outer(u, coefficient)
            want = (sensor_frame_truth(result, shifted) if orientation is None
                    else result.calibrate(raw, regressors=u[:, None]))
            assert_allclose(got, want, rtol=1e-9, atol=1e-18)
        # mGauss per A (or at full throttle), the stray field's opposite through K
        soft = polar_split(result.matrix).soft_iron
        assert_allclose([params[f'COMPASS_MOT_{a}'] for a in 'XYZ'],
                        -YAW_90 @ soft @ coefficient * 1e7, rtol=1e-9)

    @pytest.mark.parametrize('unit, coefficient, u, kind, typ', [
        ('A', CURRENT_C, np.linspace(0.0, 40.0, 50), 'current', 2),
        ('1', THROTTLE_C, np.linspace(0.0, 1.0, 50), 'throttle', 1)])
    def test_px4_adds_comp_to_the_raw_reading(self, tmp_path, unit, coefficient, u, kind, typ):
        result = in_operation(vector_result(YAW_90), ('load', unit, coefficient, 0.0, 10.0))
        raw = raw_readings() + np.outer(u, coefficient)
        for orientation, matrix in ((None, np.eye(3)), (2, YAW_90)):
            out = export(result, 'px4', tmp_path / 'cal.yaml', orientation=orientation)
            params = px4_params(out.text)
            assert params['CAL_MAG_COMP_TYP'] == typ and out.lost == []
            data = raw * 1e4 + px4_power(params, u, kind)
            got = px4_apply(params, data, matrix) / 1e4
            shifted = raw - np.outer(u, coefficient)
            want = (sensor_frame_truth(result, shifted) if orientation is None
                    else result.calibrate(raw, regressors=u[:, None]))
            assert_allclose(got, want, rtol=1e-9, atol=1e-18)
        # gauss per kA (or at full throttle), sensor frame, the stray field's opposite
        per_unit = 1e3 if kind == 'current' else 1.0
        assert_allclose([params[f'CAL_MAG0_{a}COMP'] for a in 'XYZ'],
                        -coefficient * 1e4 * per_unit, rtol=1e-12)

    @pytest.mark.parametrize('fmt', ['ardupilot', 'px4'])
    def test_a_battery_state_current_is_turned_to_the_autopilots_sign(self, tmp_path, fmt):
        # sensor_msgs/BatteryState's current is negative while discharging; the autopilots'
        # is positive: the exported coupling times their current is the fit's stray field.
        result = in_operation(vector_result(), ('battery', 'A', CURRENT_C, 0.0, 10.0))
        term = dataclasses.replace(result.interference[0], source='/battery_state:current')
        result = dataclasses.replace(result, interference=[term])
        ros_current = -np.linspace(0.0, 40.0, 50)       # discharging
        raw = raw_readings() + np.outer(ros_current, CURRENT_C)
        out = export(result, fmt, tmp_path / 'cal.yaml')
        autopilot_current = -ros_current
        if fmt == 'ardupilot':
            params = ardupilot_params(out.text)
            got = (ardupilot_apply(params, raw * 1e7, np.eye(3))
                   + ardupilot_motor(params, autopilot_current)) / 1e7
        else:
            params = px4_params(out.text)
            data = raw * 1e4 + px4_power(params, autopilot_current, 'current')
            got = px4_apply(params, data, np.eye(3)) / 1e4
        want = sensor_frame_truth(result, raw - np.outer(ros_current, CURRENT_C))
        assert_allclose(got, want, rtol=1e-9, atol=1e-18)
        assert any('negative while discharging' in note for note in out.notes)

    def test_a_delay_a_second_channel_and_another_kind_are_lost(self, tmp_path):
        result = in_operation(
            vector_result(YAW_90), ('battery', 'A', CURRENT_C, 0.08, 10.0),
            ('throttle', '1', THROTTLE_C * 0.01, 0.0, 0.2),
            ('heater', 'degC', CURRENT_C, 0.0, 3.0))
        for fmt, parameter in (('ardupilot', 'COMPASS_MOTCT'), ('px4', 'CAL_MAG_COMP_TYP')):
            out = export(result, fmt, tmp_path / 'cal.yaml')
            assert out.parameters[parameter] == 2     # the battery's field is the larger
            assert len(out.lost) == 3, out.lost
            assert any('heater (/heater:value' in line and 'neither a current' in line
                       for line in out.lost)
            assert any(f'throttle (/throttle:value): {fmt} holds one channel ({parameter}), '
                       'given to battery' in line for line in out.lost)
            assert any('delay of battery, 0.080 +- 0.01 s' in line for line in out.lost)
            assert any('/battery:value' in note for note in out.notes)

    def test_a_fit_in_operation_measures_the_mounting(self, tmp_path):
        result = in_operation(vector_result(YAW_90), ('load', 'A', CURRENT_C, 0.0, 10.0))
        assert result.frames()['rotation_note'] == ''
        notes = export(result, 'ardupilot', tmp_path / 'cal.yaml').notes
        assert any('COMPASS_ORIENT = 2 (YAW_90)' in note for note in notes)
        assert not any('measures no mounting rotation' in note for note in notes)
