"""The report page: one self-contained HTML file, and writing the report's files.

:func:`build_report` makes the figures and the page in memory; :func:`write_report` writes
every file atomically (temporary file and rename) into one folder.
"""

from __future__ import annotations

import dataclasses
import datetime
import html
import math
import os
from pathlib import Path
from typing import Callable, Optional, TYPE_CHECKING

from matplotlib.figure import Figure
import numpy as np

from ..calibration import CalibrationData, CalibrationResult, format_summary
from ..calibration.files import atomic_file
from ..calibration.models.catalog import is_orsted
from ..calibration.presentation.precision import (angle_unit, estimate_parts, format_sigma,
                                                  format_value, NOT_AVAILABLE)
from ..calibration.presentation.summary import (derived_budget, derived_quantities, derived_values,
                                                labelled_quantities)
from .analysis import (coefficient_rows, compute_residuals, NT, offset_field_equivalent,
                       ReportError, Residuals, TEMPERATURES, UT)
from .figures import (DEFAULT_DPI, figure_correlation, figure_coverage, figure_modulus,
                      figure_residual_against, figure_residual_histogram, figure_sphere)

if TYPE_CHECKING:
    from ..calibration.metrology.budget import Budget

#: Section title of each figure file on the page.
TITLES = {
    'sphere.png': 'Samples on the sphere',
    'modulus.png': 'Modulus before and after calibration',
    'residual_histogram.png': 'Residuals against the noise floor',
    'residual_time.png': 'Residual against time',
    'residual_temperature_sensor.png': 'Residual against sensor temperature',
    'residual_temperature_electronics.png': 'Residual against electronics temperature',
    'coverage.png': 'Sphere coverage',
    'correlation.png': 'Parameter correlation',
}


# --------------------------------------------------------------------------------------------
# the page


@dataclasses.dataclass
class Report:
    """A built report: figures by file name (None: not in this data), notes, the HTML page."""

    figures: dict[str, Optional[Figure]]
    captions: dict[str, str]
    html: str
    residuals: Residuals


def _cells(value: float, std: float, scientific: bool = False) -> str:
    """Return the value and 1-sigma cells, rounded together (:mod:`.calibration.precision`)."""
    value_text, std_text = estimate_parts(value, std, scientific)
    return f'<td>{_dash(value_text)}</td><td>{_dash(std_text)}</td>'


def _dash(text: str) -> str:
    return '&ndash;' if text in ('', NOT_AVAILABLE) else html.escape(text)


def _crlb(bound: float, scientific: bool = False) -> str:
    if scientific and math.isfinite(bound) and bound > 0.0:
        return _dash(f'{bound:.1e}')
    return _dash(format_sigma(bound))


_CSS = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1300px; color: #222;
       padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; }
.ok { color: #17692a; } .failed { color: #b00020; }
table { border-collapse: collapse; font-size: 0.9em; margin: 0.5em 0; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: right; }
th { background: #f0f0f0; } td.name, th.name { text-align: left; }
pre { background: #f7f7f7; padding: 0.7em; overflow-x: auto; font-size: 0.85em; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #444; }
p.absent { color: #666; font-style: italic; }
ul.warnings li { color: #8a5a00; }
"""


def _table(result: CalibrationResult) -> str:
    head = ('<tr><th class="name">parameter</th><th class="name">meaning</th>'
            '<th>value</th><th>1-sigma</th><th>CRLB</th><th class="name">unit</th>'
            '<th>value</th><th>1-sigma</th><th>CRLB</th><th class="name">unit</th>'
            '<th>1-sigma / CRLB</th></tr>')
    body = []
    for row in coefficient_rows(result):
        ratio = row.std / row.crlb if row.crlb > 0.0 else math.nan
        body.append(
            f'<tr><td class="name">{html.escape(row.name)}</td>'
            f'<td class="name">{html.escape(row.description)}</td>'
            f'{_cells(row.value, row.std, scientific=True)}'
            f'<td>{_crlb(row.crlb, scientific=True)}</td>'
            f'<td class="name">{html.escape(row.unit)}</td>'
            f'{_cells(row.human_value, row.human_std)}<td>{_crlb(row.human_crlb)}</td>'
            f'<td class="name">{html.escape(row.human_unit)}</td>'
            f'<td>{_dash(format_value(ratio, 3))}</td></tr>')
    return ('<table><thead><tr><th colspan="2"></th><th colspan="4">SI</th>'
            '<th colspan="4">human units</th><th></th></tr>' + head + '</thead><tbody>'
            + ''.join(body) + '</tbody></table>')


def _derived_table(result: CalibrationResult) -> str:
    """Sensor-axis scales and non-orthogonality angles of a linear model (1-sigma only)."""
    if is_orsted(result.model) or not np.all(np.isfinite(result.parameters)):
        return ''
    values, std = derived_values(result)
    body = []
    for label, unit, start, count in derived_quantities(result):
        axes = ('xy', 'xz', 'yz') if label.startswith('non-orthogonality') else 'xyz'
        label = label.split(' (')[0]
        factor = 1.0
        if unit == 'arcsec':
            factor, unit = angle_unit(values[start:start + count])
        for i in range(count):
            body.append(f'<tr><td class="name">{html.escape(label)} {axes[i]}</td>'
                        f'{_cells(values[start + i] * factor, std[start + i] * factor)}'
                        f'<td class="name">{html.escape(unit)}</td></tr>')
    if result.units == 'counts':
        value, std = offset_field_equivalent(result)
        for i, axis in enumerate('xyz'):
            body.append(f'<tr><td class="name">offset as field (M b) {axis}</td>'
                        f'{_cells(value[i] * NT, std[i] * NT)}<td class="name">nT</td></tr>')
    return ('<h3>Sensor axes (derived from M and b as in <code>magcal fit</code>; 1-sigma '
            'from the covariance)</h3><table><thead><tr>'
            '<th class="name">quantity</th><th>value</th><th>1-sigma</th>'
            '<th class="name">unit</th></tr></thead><tbody>' + ''.join(body)
            + '</tbody></table>')


def _budget_table(result: CalibrationResult, budget: Optional['Budget']) -> str:
    """Return the uncertainty budget's table: per derived quantity, each line, k=1 and k=k.

    The quantities, units and rounding of ``magcal fit``'s budget lines
    (:func:`.calibration.summary.format_budget`); empty without a budget.
    """
    if budget is None or not np.all(np.isfinite(result.parameters)):
        return ''
    values, lines = derived_budget(result, budget)
    combined = np.sqrt(sum(std ** 2 for std in lines.values()))
    k = budget.coverage_factor
    head = ('<tr><th class="name">quantity</th><th>value</th>'
            + ''.join(f'<th>{html.escape(line)}</th>' for line in lines)
            + f'<th>combined (k=1)</th><th>expanded (k={k:g})</th>'
            '<th class="name">unit</th></tr>')
    body = []
    for label, unit, start, axes in labelled_quantities(result):
        factor = 1.0
        if unit == 'arcsec':
            factor, unit = angle_unit(values[start:start + len(axes)])
        for i, axis in enumerate(axes):
            j = start + i
            value_text, _ = estimate_parts(values[j] * factor, combined[j] * factor)
            cells = ''.join(f'<td>{_dash(format_sigma(std[j] * factor))}</td>'
                            for std in lines.values())
            body.append(f'<tr><td class="name">{html.escape(f"{label} {axis}")}</td>'
                        f'<td>{_dash(value_text)}</td>{cells}'
                        f'<td>{_dash(format_sigma(combined[j] * factor))}</td>'
                        f'<td>{_dash(format_sigma(k * combined[j] * factor))}</td>'
                        f'<td class="name">{html.escape(unit)}</td></tr>')
    notes = ''.join(f'<li>{html.escape(note)}</li>' for note in budget.notes)
    return ('<h3>Uncertainty budget (GUM: the 1-sigma of each line, combined and expanded)'
            '</h3>'
            '<table><thead>' + head + '</thead><tbody>' + ''.join(body) + '</tbody></table>'
            + (f'<ul>{notes}</ul>' if notes else ''))


def _data_table(data: CalibrationData, residuals: Residuals) -> str:
    """List the samples and which optional columns the data has, with their ranges."""
    rows = [('samples', f'{data.n_samples} kept, {data.n_dropped} non-finite dropped'),
            ('raw readings', f'read in {data.source_units or data.units}'
             + (' (raw counts: the matrix carries tesla per count)' if data.is_counts else '')),
            ('residuals', 'calibrated - reference vector (per component)'
             if residuals.kind == 'vector' else '|calibrated| - reference modulus F')]
    f_lo, f_hi = float(np.min(residuals.field)), float(np.max(residuals.field))
    constant = f_hi - f_lo <= 1e-9 * abs(f_hi)
    rows.append(('reference modulus F', f'{f_lo * UT:.6g} uT' if constant else
                 f'{f_lo * UT:.6g} .. {f_hi * UT:.6g} uT'))
    spans = (('time', 'time', 's'), ('temperature_sensor', 'sensor temperature', 'degC'),
             ('temperature_electronics', 'electronics temperature', 'degC'))
    for attr, label, unit in spans:
        span = data.span(attr)
        rows.append((label, 'not in this data' if span is None else
                     f'{span[0]:.6g} .. {span[1]:.6g} {unit}'))
    for attr, label in (('reference_vector', 'reference vectors'),
                        ('reference_scalar', 'reference modulus column')):
        rows.append((label, 'present' if getattr(data, attr) is not None else
                     'not in this data'))
    body = ''.join(f'<tr><td class="name">{html.escape(k)}</td>'
                   f'<td class="name">{html.escape(v)}</td></tr>' for k, v in rows)
    return f'<h2>Data</h2><table><tbody>{body}</tbody></table>'


def _figure_block(name: str, caption: str, title: str) -> str:
    src = html.escape(name, quote=True)
    return (f'<figure><a href="{src}"><img src="{src}" alt="{html.escape(title, quote=True)}">'
            f'</a><figcaption>{html.escape(caption)}</figcaption></figure>')


def render_html(data: CalibrationData, result: CalibrationResult, residuals: Residuals,
                figures: dict[str, Optional[Figure]], captions: dict[str, str],
                source: str = '', calibration_source: Optional[str] = None,
                budget: Optional['Budget'] = None) -> str:
    """Return the HTML page (inline CSS, relative links to ``<name>.png`` of ``figures``).

    A figure that is None is shown as its caption in italics (e.g. a column not in the data).
    With an uncertainty ``budget`` (:mod:`.calibration.budget`) the summary carries its lines
    and the coefficients are followed by its table.
    """
    state = ('<span class="ok">success</span>' if result.success
             else '<span class="failed">FAILED</span>')
    if calibration_source:
        origin = f'calibration read from <code>{html.escape(calibration_source)}</code>'
        if result.data_hash and result.data_hash != data.digest():
            origin += ' (fitted to other samples: these residuals test it on new data)'
    else:
        origin = 'calibration fitted to these data'
    created = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
    rms_ppm = ''
    if math.isfinite(result.residual_rms):
        ppm = 1e6 * result.residual_rms / float(np.median(residuals.field))
        rms_ppm = f', {format_value(ppm, 4)} ppm'
    parts = [
        '<!DOCTYPE html>', '<html lang="en"><head><meta charset="utf-8">',
        f'<title>magcal report: {html.escape(source or "calibration")}</title>',
        f'<style>{_CSS}</style></head><body>',
        f'<h1>Magnetometer calibration report: {html.escape(source)}</h1>',
        f'<p>Calibration {state}: model <b>{html.escape(result.model)}</b>, method '
        f'<b>{html.escape(result.method)}</b>; {origin}. {data.n_samples} samples '
        f'({html.escape(data.source_units or data.units)}), {residuals.kind} residuals; '
        f'residual rms {_dash(format_value(result.residual_rms * NT, 4))} nT{rms_ppm} against '
        f'a noise floor of {_dash(format_value(result.noise_floor * NT, 4))} nT. '
        f'Written {html.escape(created)}.</p>',
    ]
    if result.warnings:
        parts.append('<ul class="warnings">' + ''.join(
            f'<li>{html.escape(w)}</li>' for w in result.warnings) + '</ul>')
    parts.append(_data_table(data, residuals))
    parts.append('<h2>Summary</h2><pre>' + html.escape(format_summary(result, budget))
                 + '</pre>')
    parts.append('<h2>Coefficients</h2>' + _table(result) + _derived_table(result)
                 + _budget_table(result, budget))
    parts.append('<h2>Figures</h2>')
    for name, figure in figures.items():
        title = TITLES.get(name, name.rsplit('.', 1)[0].replace('_', ' '))
        caption = captions.get(name, '')
        if figure is None:
            parts.append(f'<h3>{html.escape(title)}</h3>'
                         f'<p class="absent">{html.escape(caption)}</p>')
        else:
            parts.append(f'<h3>{html.escape(title)}</h3>' + _figure_block(name, caption, title))
    parts.append('</body></html>')
    return '\n'.join(parts) + '\n'


def build_report(data: CalibrationData, result: CalibrationResult,
                 field: Optional[float] = None, source: str = '',
                 calibration_source: Optional[str] = None,
                 budget: Optional['Budget'] = None) -> Report:
    """Make every figure and the page for ``result`` applied to ``data`` (nothing written).

    ``field`` [T] overrides the reference modulus (see :func:`compute_residuals`); a
    ``budget`` adds the uncertainty budget's table (:func:`render_html`). Figures
    whose column is absent are None and their caption says "not in this data".
    """
    residuals = compute_residuals(data, result, field)
    floor = float(result.noise_floor)
    figures: dict[str, Optional[Figure]] = {}
    captions: dict[str, str] = {}
    unit = 'counts' if data.is_counts else 'uT'
    usable = residuals.usable
    failed = f'no usable calibration (the fit failed: {result.message})'
    figures['sphere.png'] = figure_sphere(data, residuals, result)
    captions['sphere.png'] = (
        f'Raw readings ({unit}, red) and the calibrated field (uT, blue) in the x-y, x-z and '
        'y-z planes and in 3-D. A good calibration turns the raw ellipsoid into a sphere of '
        'radius F centred on zero (black circle).' if usable else
        f'Raw readings ({unit}) in the x-y, x-z and y-z planes and in 3-D; {failed}.')
    figures['modulus.png'] = figure_modulus(data, residuals)
    captions['modulus.png'] = ('Field modulus of each sample before (raw units) and after '
                               'calibration, against the reference modulus F.' if usable else
                               f'Modulus of the raw readings; {failed}.')
    if usable:
        figures['residual_histogram.png'] = figure_residual_histogram(residuals, floor)
        captions['residual_histogram.png'] = (
            'Distribution of the residuals; the curve is the normal distribution of the noise '
            'floor (the residual rms the sensor noise alone would give). Residuals much wider '
            'than the curve mean model error or disturbed data.')
    else:
        figures['residual_histogram.png'] = None
        captions['residual_histogram.png'] = f'Residuals: {failed}.'
    columns = [('time', 'residual_time', 'time', 't')] + list(TEMPERATURES)
    for attr, stem, label, column in columns:
        name = f'{stem}.png'
        values = getattr(data, attr)
        if values is None:
            figures[name] = None
            captions[name] = (f'Residual against {label}: {label} not in this data (in a '
                              f'CSV: no {column} column).')
        elif not usable:
            figures[name] = None
            captions[name] = f'Residual against {label}: {failed}.'
        else:
            xlabel = 'time [s]' if attr == 'time' else f'{label} [degC]'
            figures[name] = figure_residual_against(values, xlabel, residuals, floor)
            captions[name] = (
                'Residuals against time: drifts or steps show up as trends; dashed lines at '
                'plus/minus the noise floor.' if attr == 'time' else
                f'Residuals against the {label}: a slope means a temperature coefficient the '
                'model does not carry.')
    figures['coverage.png'] = figure_coverage(residuals.directions)
    captions['coverage.png'] = (
        'Field directions on the 48 equal-area cells the fit counts (6 latitude bands equal '
        'in z times 8 longitude sectors), with the samples in each cell; grey cells are '
        'empty. Empty cells leave scale and cross-axis terms poorly determined.')
    if not usable:
        captions['coverage.png'] += (' Without a calibration these are the directions of '
                                     'the reference vectors or else of the raw readings '
                                     '(offsets included).')
    has_cov = (result.covariance is not None
               and bool(np.all(np.isfinite(np.diag(result.covariance)))))
    figures['correlation.png'] = figure_correlation(result) if has_cov else None
    captions['correlation.png'] = (
        'Correlation of the fitted parameters (from the covariance): values near +-1 mean '
        'the data cannot tell those parameters apart.' if has_cov else
        'Parameter correlation: no covariance in this calibration.')
    page = render_html(data, result, residuals, figures, captions, source, calibration_source,
                       budget)
    return Report(figures, captions, page, residuals)


# --------------------------------------------------------------------------------------------
# writing


def check_output_dir(path: str | os.PathLike) -> Path:
    """Refuse an output folder ``path`` that exists as something else (creates nothing)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ReportError(f'{path}: exists and is not a directory (give --out a folder)')
    return path


def prepare_output_dir(path: str | os.PathLike) -> Path:
    """Create the folder ``path`` (and parents) if needed; refuse an existing non-directory."""
    path = check_output_dir(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ReportError(f'{path}: cannot create the folder: {err.strerror}') from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ReportError(f'{path}: folder is not writable')
    return path


def write_atomic(path: Path, write: Callable[[object], None], binary: bool = True) -> None:
    """Write a file through ``write(handle)`` into a temporary file beside it, then rename."""
    atomic_file.write_atomic(path, write, binary=binary, error=ReportError)


def write_report(report: Report, out_dir: str | os.PathLike,
                 dpi: int = DEFAULT_DPI) -> list[Path]:
    """Write every figure of ``report`` as PNG and then ``index.html`` into ``out_dir``.

    The folder is created if needed. A figure this report does not have (None) is removed if
    an earlier report left it there, so the folder holds what the page shows. Returns the
    paths written, ``index.html`` last.
    """
    out = prepare_output_dir(out_dir)
    written = []
    for name, figure in report.figures.items():
        if figure is None:
            try:
                (out / name).unlink()
            except FileNotFoundError:
                pass
            except OSError as err:
                raise ReportError(f'{out / name}: cannot remove a stale figure: '
                                  f'{err.strerror}') from None
            continue
        path = out / name
        write_atomic(path, lambda handle, fig=figure: fig.savefig(handle, format='png',
                                                                  dpi=dpi))
        written.append(path)
    index = out / 'index.html'
    write_atomic(index, lambda handle: handle.write(report.html), binary=False)
    written.append(index)
    return written
