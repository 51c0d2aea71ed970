"""The calibration report: figure contents, the HTML page, and ``magcal report``'s CLI."""

from __future__ import annotations

import csv
from html.parser import HTMLParser
import math
import os
import re
import sys

import numpy as np
from numpy.testing import assert_allclose
import pytest

_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
try:
    import magcal_node  # noqa: F401
except ImportError:  # a source checkout without the workspace installed
    sys.path.insert(0, _PACKAGE_ROOT)

from magcal_node import report  # noqa: E402
from magcal_node.calibration import CalibrationData, fit  # noqa: E402
from magcal_node.calibration.errors import MagcalError  # noqa: E402
from magcal_node.ingest import load_samples  # noqa: E402
from magcal_node.calibration import save_calibration  # noqa: E402
from magcal_node.cli import main  # noqa: E402
from magcal_node.report import page  # noqa: E402
from magcal_node.display.coverage_map import cell_counts  # noqa: E402
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from sphere_lattice import fibonacci  # noqa: E402 - beside conftest.py

REALDATA = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(_PACKAGE_ROOT))),
                        'shared', 'realdata')
QMC = os.path.join(REALDATA, 'qmc5883l_handheld', 'filtered.csv')
CAVE = os.path.join(REALDATA, 'cave_survey_24shot', 'ab.csv')

FIELD = 50e-6
NOISE = 2e-9
MATRIX = np.eye(3) + np.array([[1e-3, 5e-4, 0.0], [2e-4, -1e-3, 3e-4], [-1e-4, 2e-4, 5e-4]])
OFFSET = np.array([300e-9, -200e-9, 100e-9])
FIGURES = ('sphere.png', 'modulus.png', 'residual_histogram.png', 'residual_time.png',
           'residual_temperature_sensor.png', 'residual_temperature_electronics.png',
           'coverage.png', 'correlation.png')


def _columns(n=240, rng_seed=5):
    """Return synthetic columns: known M and b, 2 nT noise, time and two temperatures."""
    rng = np.random.default_rng(rng_seed)
    field = FIELD * fibonacci(n)[rng.permutation(n)]
    raw = field @ np.linalg.inv(MATRIX).T + OFFSET + NOISE * rng.standard_normal((n, 3))
    t = np.arange(n) * 0.5
    return {'t': t, 'raw': raw, 'reference': field,
            'temp_sensor': 20.0 + 10.0 * np.sin(t / 30.0),
            'temp_electronics': 25.0 + 5.0 * np.cos(t / 40.0)}


def _data(reference=True, temperatures=True, n=240):
    c = _columns(n)
    extra = {}
    if reference:
        extra['reference_vector'] = c['reference']
    if temperatures:
        extra.update(temperature_sensor=c['temp_sensor'],
                     temperature_electronics=c['temp_electronics'])
    return CalibrationData(c['raw'], time=c['t'], **extra)


def _csv(path, reference=True, temperatures=True, n=240):
    c = _columns(n)
    cols = {'t': c['t'], 'bx': c['raw'][:, 0] * 1e6, 'by': c['raw'][:, 1] * 1e6,
            'bz': c['raw'][:, 2] * 1e6}
    if reference:
        cols.update(ref_x=c['reference'][:, 0], ref_y=c['reference'][:, 1],
                    ref_z=c['reference'][:, 2])
    if temperatures:
        cols.update(temp_sensor=c['temp_sensor'], temp_electronics=c['temp_electronics'])
    with open(path, 'w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(list(cols))
        writer.writerows(np.column_stack(list(cols.values())).tolist())
    return str(path)


@pytest.fixture(scope='module')
def vector_case():
    data = _data()
    return data, fit(data)


@pytest.fixture(scope='module')
def scalar_case():
    data = _data(reference=False, temperatures=False)
    return data, fit(data, field=FIELD)


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links = []
        self.tags = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for key, value in attrs:
            if key in ('src', 'href'):
                self.links.append(value)


def _links(text):
    parser = _Links()
    parser.feed(text)
    return parser


def _lines(ax, label=None):
    return [line for line in ax.get_lines() if label is None or line.get_label() == label]


# --------------------------------------------------------------------------------------------
# residuals and figures of a known case


class TestResiduals:

    def test_vector_fit_gives_component_residuals_at_the_noise(self, vector_case):
        data, result = vector_case
        res = report.compute_residuals(data, result)
        assert res.kind == 'vector' and res.values.shape == (data.n_samples, 3)
        assert_allclose(np.sqrt(np.mean(res.values ** 2)), NOISE, rtol=0.2)
        assert_allclose(res.directions, data.reference_vector)

    def test_scalar_fit_gives_modulus_residuals(self, scalar_case):
        data, result = scalar_case
        res = report.compute_residuals(data, result)
        assert res.kind == 'scalar' and res.values.shape == (data.n_samples,)
        assert_allclose(res.field, FIELD)
        assert_allclose(res.values, np.linalg.norm(res.calibrated, axis=1) - FIELD)
        assert np.sqrt(np.mean(res.values ** 2)) < 3 * NOISE

    def test_units_mismatch_is_an_error(self, scalar_case):
        data, result = scalar_case
        counts = CalibrationData(data.raw * 1e9, units='counts')
        with pytest.raises(MagcalError, match='counts'):
            report.compute_residuals(counts, result)


class TestFigures:

    def test_sphere_projections_hold_the_samples(self, vector_case):
        data, result = vector_case
        res = report.compute_residuals(data, result)
        figure = report.figure_sphere(data, res, result)
        axes = figure.axes
        assert len(axes) == 8
        assert [a.name for a in axes].count('3d') == 2
        xy = axes[0]
        assert (xy.get_xlabel(), xy.get_ylabel()) == ('x [uT]', 'y [uT]')
        assert_allclose(xy.get_lines()[0].get_xydata(), data.raw[:, [0, 1]] * 1e6)
        offset = xy.get_lines()[1].get_xydata()[0]
        assert_allclose(offset, result.offset[:2] * 1e6)
        yz_cal = axes[6]
        assert (yz_cal.get_xlabel(), yz_cal.get_ylabel()) == ('y [uT]', 'z [uT]')
        assert_allclose(yz_cal.get_lines()[0].get_xydata(), res.calibrated[:, [1, 2]] * 1e6)
        circle = yz_cal.get_lines()[1].get_xydata()
        assert_allclose(np.hypot(circle[:, 0], circle[:, 1]), FIELD * 1e6)
        points = np.asarray(axes[7].collections[0]._offsets3d).T
        assert_allclose(points, res.calibrated * 1e6)

    def test_sphere_thins_large_data(self, vector_case):
        data, result = vector_case
        res = report.compute_residuals(data, result)
        figure = report.figure_sphere(data, res, result, max_points=50)
        assert len(figure.axes[0].get_lines()[0].get_xydata()) <= 50

    def test_modulus_before_and_after(self, vector_case):
        data, result = vector_case
        res = report.compute_residuals(data, result)
        top, bottom = report.figure_modulus(data, res).axes
        raw = top.get_lines()[0].get_xydata()
        assert_allclose(raw[:, 0], data.time)
        assert_allclose(raw[:, 1], np.linalg.norm(data.raw, axis=1) * 1e6)
        cal = _lines(bottom, 'calibrated |B|')[0].get_xydata()
        assert_allclose(cal[:, 1], 50.0, atol=0.02)   # 2 nT noise
        assert_allclose(_lines(bottom, 'reference F')[0].get_ydata(), 50.0)
        assert bottom.get_xlabel() == 'time [s]'
        assert bottom.get_ylabel() == 'calibrated modulus [uT]'

    def test_histogram_against_the_noise_floor(self, vector_case):
        data, result = vector_case
        res = report.compute_residuals(data, result)
        ax = report.figure_residual_histogram(res, result.noise_floor).axes[0]
        floor = result.noise_floor * 1e9
        assert 'nT' in ax.get_xlabel() and ax.get_ylabel() == 'probability density [1/nT]'
        lo, hi = ax.get_xlim()
        assert lo == -hi and 3 * floor < hi < 10 * floor
        curve = _lines(ax)[0].get_xydata()
        assert_allclose(curve[:, 1].max(), 1 / (floor * math.sqrt(2 * math.pi)), rtol=1e-3)
        heights = np.array([p.get_height() for p in ax.patches])
        widths = np.array([p.get_width() for p in ax.patches])
        assert_allclose(np.sum(heights * widths), 1.0, rtol=1e-9)   # a density, all drawn
        assert str(3 * data.n_samples) in ax.get_legend().get_texts()[0].get_text()

    def test_histogram_area_is_the_fraction_drawn(self, vector_case):
        data, result = vector_case
        res = report.compute_residuals(data, result)
        values = res.values.copy()
        values[:6, 0] = 1e-6   # six wild residuals of 1000 nT
        wild = report.Residuals('vector', values, res.calibrated, res.field, res.directions)
        ax = report.figure_residual_histogram(wild, result.noise_floor).axes[0]
        area = sum(p.get_height() * p.get_width() for p in ax.patches)
        assert_allclose(area, 1.0 - 6 / values.size, rtol=1e-9)
        assert '6 beyond' in ax.get_title()

    def test_histogram_without_noise_floor_draws_no_curve(self, scalar_case):
        data, result = scalar_case
        res = report.compute_residuals(data, result)
        ax = report.figure_residual_histogram(res, math.nan).axes[0]
        assert all(len(line.get_xydata()) == 0 for line in ax.get_lines())
        assert 'unknown' in ax.get_legend().get_texts()[1].get_text()

    def test_residual_against_time_and_temperature(self, vector_case, scalar_case):
        data, result = vector_case
        res = report.compute_residuals(data, result)
        ax = report.figure_residual_against(data.time, 'time [s]', res,
                                            result.noise_floor).axes[0]
        series = [line for line in ax.get_lines() if 'component' in line.get_label()]
        assert len(series) == 3
        for i, line in enumerate(series):
            assert_allclose(line.get_xydata(), np.column_stack([data.time,
                                                                res.values[:, i] * 1e9]))
        floors = sorted(line.get_ydata()[0] for line in ax.get_lines()
                        if line.get_linestyle() == '--')
        assert_allclose(floors, [-result.noise_floor * 1e9, result.noise_floor * 1e9])
        assert ax.get_xlabel() == 'time [s]'
        data, result = scalar_case
        res = report.compute_residuals(data, result)
        temperature = np.linspace(10.0, 30.0, data.n_samples)
        ax = report.figure_residual_against(temperature, 'sensor temperature [degC]', res,
                                            result.noise_floor).axes[0]
        line = _lines(ax, '|calibrated| - F')[0]
        assert_allclose(line.get_xdata(), temperature)
        assert ax.get_ylim()[1] >= np.max(np.abs(res.values * 1e9)) * 0.999

    def test_coverage_map_counts_the_48_cells(self, vector_case):
        data, _ = vector_case
        north = data.reference_vector[data.reference_vector[:, 2] > 0]
        figure = report.figure_coverage(north)
        ax = figure.axes[0]
        mesh = ax.collections[0]
        counts = np.ma.filled(mesh.get_array(), 0).reshape(6, 8)
        assert_allclose(counts, cell_counts(north))
        assert counts.sum() == len(north)
        assert np.all(counts[:3] == 0) and np.all(counts[3:] > 0)
        assert '24/48' in ax.get_title()
        assert ax.get_xlim() == (-180.0, 180.0) and ax.get_ylim() == (-90.0, 90.0)
        labels = sorted(int(t.get_text()) for t in ax.texts)
        assert labels == sorted(cell_counts(north).ravel().tolist())

    def test_correlation_matrix_of_the_covariance(self, vector_case):
        _, result = vector_case
        ax = report.figure_correlation(result).axes[0]
        image = ax.get_images()[0].get_array()
        p = len(result.parameter_names)
        assert image.shape == (p, p)
        assert_allclose(np.diag(image), 1.0)
        sd = np.sqrt(np.diag(result.covariance))
        assert_allclose(image, result.covariance / np.outer(sd, sd), atol=1e-12)
        assert [t.get_text() for t in ax.get_xticklabels()] == result.parameter_names
        assert image.min() >= -1.0 and image.max() <= 1.0

    def test_no_covariance_no_correlation_figure(self, vector_case):
        _, result = vector_case
        import dataclasses
        assert report.figure_correlation(dataclasses.replace(result, covariance=None)) is None


class TestCoefficients:

    def test_human_units_beside_si(self, vector_case):
        _, result = vector_case
        rows = {row.name: row for row in report.coefficient_rows(result)}
        assert rows['b_x'].unit == 'T' and rows['b_x'].human_unit == 'nT'
        assert_allclose(rows['b_x'].human_value, result.parameter('b_x') * 1e9)
        assert_allclose(rows['b_x'].human_value, 300.0, atol=5.0)
        assert_allclose(rows['b_x'].human_crlb, rows['b_x'].crlb * 1e9)
        assert rows['M_xx'].human_unit == 'ppm (M-1)'
        assert_allclose(rows['M_xx'].human_value, (result.parameter('M_xx') - 1) * 1e6)
        assert_allclose(rows['M_xy'].human_std, rows['M_xy'].std * 1e6)

    def test_counts_offset_as_a_field(self):
        data = _data(reference=False, temperatures=False)
        counts = CalibrationData(data.raw / 1e-8, units='counts')   # 10 nT per count
        result = fit(counts, field=FIELD)
        value, std = report.offset_field_equivalent(result)
        assert_allclose(value, np.asarray(result.to_json_dict()['offset_T']), rtol=1e-12)
        assert_allclose(np.linalg.norm(value), np.linalg.norm(MATRIX @ OFFSET), rtol=0.1)
        assert np.all(std > 0) and np.all(std < 5e-9)
        rows = {row.name: row for row in report.coefficient_rows(result)}
        assert rows['b_x'].human_unit == 'count' and rows['M_xx'].human_unit == 'nT/count'
        assert_allclose(rows['M_xx'].human_value, 10.0, rtol=0.01)

    def test_orsted_angles_in_arcsec(self):
        data = _data()
        result = fit(data, model='orsted9')
        rows = {row.name: row for row in report.coefficient_rows(result)}
        assert rows['u_1'].unit == 'rad' and rows['u_1'].human_unit == 'arcsec'
        assert_allclose(rows['u_1'].human_value, result.parameter('u_1') * 206264.80624709636)
        assert rows['S0_1'].human_unit == 'ppm (S-1)'

    def test_tables_round_each_value_to_its_sigma(self):
        """A 40 uT offset: fixed-point nT in the human columns, exponent form in the SI ones."""
        data = _data(reference=False, temperatures=False)
        shifted = CalibrationData(data.raw + np.array([40e-6, -25e-6, 0.0]))
        result = fit(shifted, field=FIELD)
        assert result.success, result.message
        for table, name in ((page._table(result), 'b_x'),
                            (page._derived_table(result), 'offset x')):
            row = table.split(f'<td class="name">{name}</td>')[1].split('</tr>')[0]
            cells = [c.split('</td>')[0] for c in row.split('<td>')[1:]]
            human = cells[3:5] if name == 'b_x' else cells[0:2]
            value, sigma = human
            assert 'e' not in value and '.' in sigma
            assert len(value.split('.')[1]) == len(sigma.split('.')[1])
            assert len(sigma.replace('.', '').lstrip('0')) == 2
            unit = 10.0 ** -len(sigma.split('.')[1])
            assert abs(float(value) - result.parameter('b_x') * 1e9) <= 0.5 * unit + 1e-9
            assert abs(float(value) - (40e-6 + OFFSET[0]) * 1e9) < 5.0
            if name == 'b_x':   # SI: tesla, the mantissa ending at the sigma's second digit
                assert re.fullmatch(r'\d\.\de-10', cells[1])   # sigma 0.1 nT .. 1 nT
                assert re.fullmatch(r'4\.03\d{4}e-05', cells[0])   # to 1e-11 T, as sigma


# --------------------------------------------------------------------------------------------
# the page and the command line


def _check_page(out):
    text = (out / 'index.html').read_text(encoding='utf-8')
    parsed = _links(text)
    assert parsed.links, 'the page links no figure'
    for link in parsed.links:
        assert '://' not in link and not link.startswith('/')
        assert (out / link).is_file(), link
    assert 'script' not in parsed.tags and 'link' not in parsed.tags
    assert not [p for p in out.iterdir() if p.name.endswith('.tmp')]
    return text, parsed


class TestCommandLine:

    def test_report_with_every_column(self, tmp_path, capsys):
        path = _csv(tmp_path / 'samples.csv')
        out = tmp_path / 'new' / 'report'
        assert main(['report', path, '--units', 'uT', '--out', str(out), '--dpi', '20']) == 0
        assert 'index.html' in capsys.readouterr().out
        text, parsed = _check_page(out)
        for name in FIGURES:
            assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n', name
            assert name in parsed.links
        assert 'class="absent"' not in text   # every figure drawn
        assert 'nT' in text and 'ppm' in text and 'CRLB' in text
        assert 'method <b>vector</b>' in text
        assert '0 .. 119.5 s' in text   # the data table: the time span of 240 samples at 2 Hz

    def test_calibration_file_and_no_temperatures(self, tmp_path, capsys, vector_case):
        path = _csv(tmp_path / 'samples.csv', temperatures=False, n=120)
        cal = tmp_path / 'cal.yaml'
        save_calibration(cal, vector_case[1])
        out = tmp_path / 'report'
        out.mkdir()
        (out / 'index.html').write_text('an older report')
        (out / 'residual_temperature_sensor.png').write_bytes(b'stale')
        (out / 'notes.txt').write_text('mine')
        assert main(['report', path, '--units', 'uT', '--calibration', str(cal),
                     '--out', str(out), '--dpi', '20']) == 0
        printed = capsys.readouterr().out
        text, parsed = _check_page(out)
        assert text.startswith('<!DOCTYPE html>')   # replaced
        for name in ('residual_temperature_sensor.png', 'residual_temperature_electronics.png'):
            assert not (out / name).exists() and name not in parsed.links
        assert text.count('<p class="absent">') == 2
        assert 'sensor temperature not in this data' in text
        assert 'electronics temperature not in this data' in printed
        assert (out / 'residual_time.png').is_file()
        assert not (out / 'residual_temperature_sensor.png').exists()   # stale: removed
        assert (out / 'notes.txt').read_text() == 'mine'
        assert 'fitted to other samples' in text   # vector_case had temperature columns
        assert 'calibration read from' in text and str(cal) in text
        assert main(['report', path, '--calibration', str(cal), '--model', 'orsted',
                     '--out', str(out)]) == 1
        assert 'with --calibration' in capsys.readouterr().err

    def test_a_failed_fit_still_shows_the_raw_data(self, tmp_path, capsys):
        rng = np.random.default_rng(1)
        cap = np.column_stack([0.05 * rng.standard_normal((40, 2)), np.ones(40)])
        cap *= 50.0 / np.linalg.norm(cap, axis=1)[:, None]
        path = tmp_path / 'cap.csv'
        np.savetxt(path, np.column_stack([np.arange(40.0), cap]), delimiter=',',
                   header='t,bx,by,bz', comments='')
        out = tmp_path / 'report'
        code = main(['report', str(path), '--units', 'uT', '--field', '50uT', '--out',
                     str(out), '--dpi', '20'])
        assert code == 1
        assert 'FAILED' in capsys.readouterr().out
        text, parsed = _check_page(out)
        assert set(parsed.links) == {'sphere.png', 'modulus.png', 'coverage.png'}
        assert 'no usable calibration' in text and 'FAILED' in text

    @pytest.mark.parametrize('case', ['missing', 'directory', 'garbage', 'no_field'])
    def test_bad_file_is_a_one_line_error(self, tmp_path, capsys, case):
        if case == 'missing':
            path = str(tmp_path / 'nope.csv')
        elif case == 'directory':
            path = str(tmp_path)
        elif case == 'garbage':
            path = str(tmp_path / 'bad.csv')
            (tmp_path / 'bad.csv').write_text('a,b\n1,2\n')
        else:
            path = _csv(tmp_path / 'samples.csv', reference=False, n=30)
        out = tmp_path / 'report'
        assert main(['report', path, '--units', 'uT', '--out', str(out)]) == 1
        err = capsys.readouterr().err
        assert err.startswith('magcal report: error: ') and err.count('\n') == 1
        assert not out.exists()   # nothing created for a report that was not written

    def test_out_is_a_file_is_a_one_line_error(self, tmp_path, capsys):
        path = _csv(tmp_path / 'samples.csv', n=30)
        out = tmp_path / 'taken'
        out.write_text('not a folder')
        assert main(['report', path, '--units', 'uT', '--out', str(out)]) == 1
        err = capsys.readouterr().err
        assert 'not a directory' in err and err.count('\n') == 1
        assert out.read_text() == 'not a folder'
        assert main(['report', path, '--units', 'uT', '--out', str(out / 'sub')]) == 1
        err = capsys.readouterr().err
        assert 'cannot create the folder' in err and err.count('\n') == 1

    def test_bad_calibration_file_is_a_one_line_error(self, tmp_path, capsys):
        path = _csv(tmp_path / 'samples.csv', n=30)
        assert main(['report', path, '--calibration', str(tmp_path / 'none.yaml'),
                     '--out', str(tmp_path / 'r')]) == 1
        err = capsys.readouterr().err
        assert 'no such calibration file' in err and err.count('\n') == 1


# --------------------------------------------------------------------------------------------
# real data


class TestRealData:

    def test_every_figure_of_the_handheld_qmc5883l(self):
        data = load_samples(QMC, 'counts')
        data = CalibrationData(data.raw[::8], time=data.time[::8], units='counts')
        result = fit(data, field=FIELD)
        built = report.build_report(data, result, source=QMC)
        for name in FIGURES[:4] + FIGURES[6:]:
            assert built.figures[name] is not None, name
        assert built.figures['residual_temperature_sensor.png'] is None
        ax = built.figures['sphere.png'].axes[0]
        assert ax.get_xlabel() == 'x [count]'
        assert built.residuals.kind == 'scalar'
        # handheld rotation: every cell is hit, as the fit reports
        counts = np.ma.filled(built.figures['coverage.png'].axes[0].collections[0]
                              .get_array(), 0)
        assert np.count_nonzero(counts) == round(48 * result.coverage)

    def test_cave_survey_report_through_the_cli(self, tmp_path, capsys):
        out = tmp_path / 'cave'
        assert main(['report', CAVE, '--units', 'uT', '--field', '50uT', '--out', str(out),
                     '--dpi', '20']) == 0
        text, parsed = _check_page(out)
        assert text.count('<p class="absent">') == 3   # no t, no temperatures
        assert {'sphere.png', 'modulus.png', 'residual_histogram.png', 'coverage.png',
                'correlation.png'} <= set(parsed.links)
