"""The report of a calibration over time: each parameter per window with its error bar.

``parameters_over_time.png``: one small panel per parameter, the windows' values against
their mid times (days from the first) with 1-sigma error bars, the weighted trend as a line,
and a red marker on every window the drift check flagged; each panel relative to the first
window's value (in its title; sensitivities as ppm off unity). ``index.html`` lists the windows,
the trends and the warnings. Pure (matplotlib's object-oriented API on the Agg canvas).
"""

from __future__ import annotations

import html
import math
import os

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import numpy as np

from .page import prepare_output_dir, write_atomic

#: SI unit -> (factor, label) of the panels.
PANEL_UNITS = {'T': (1e9, 'nT'), 'T/degC': (1e9, 'nT/degC'), 'T/s': (86400e9, 'nT/day'),
               '1': (1e6, 'ppm'), '1/degC': (1e6, 'ppm/degC'), '1/s': (86400e6, 'ppm/day'),
               'rad': (180 * 3600 / math.pi, 'arcsec'), 'T/unit': (1e6, 'nT/mA')}


def figure_windows(result: dict) -> Figure:
    """Return the figure of every parameter over the windows of an orbit ``result``."""
    names, units = result['names'], result['units']
    windows = result['windows']
    mid = np.array([0.5 * (w['start_s'] + w['stop_s']) for w in windows])
    days = (mid - mid[0]) / 86400.0
    flagged = {(d['name'], d['window']) for d in result.get('drifts', [])}
    cols = 6
    rows = int(math.ceil(len(names) / cols))
    figure = Figure(figsize=(2.6 * cols, 1.9 * rows), layout='constrained')
    FigureCanvasAgg(figure)
    for j, (name, unit) in enumerate(zip(names, units)):
        axes = figure.add_subplot(rows, cols, j + 1)
        factor, label = PANEL_UNITS[unit]
        values = np.array([w['parameters'][name] for w in windows]) * factor
        std = np.array([w['std'][name] for w in windows]) * factor
        if unit == '1':
            values = values - 1e6           # sensitivities as ppm off unity
        axes.errorbar(days, values - values[0], yerr=std, fmt='o', ms=3, capsize=2)
        t = result['trends'][j]
        if len(windows) > 1 and math.isfinite(t['slope_per_s']):
            line = (t['intercept'] + t['slope_per_s'] * (mid - mid[0])) * factor
            if unit == '1':
                line = line - 1e6
            axes.plot(days, line - values[0], lw=1)
        for w in range(len(windows)):
            if (name, w) in flagged:
                axes.plot(days[w], values[w] - values[0], 'rx', ms=8)
        axes.set_title(f'{name} [{label}] from {values[0]:.6g}', fontsize=7)
        axes.tick_params(labelsize=6)
    figure.supxlabel('window mid time [days from the first]', fontsize=8)
    return figure


def _page(result: dict) -> str:
    """Return the HTML page: the figure, the windows, the trends and the warnings."""
    rows = ''.join(
        f'<tr><td>{i}</td><td>{w["readings"]}</td>'
        f'<td>{w["scalar_residual_rms_T"] * 1e9:.3f}</td>'
        f'<td>{", ".join(f"{v * 1e9:.2f}" for v in w["vector_residual_rms_T"])}</td></tr>'
        for i, w in enumerate(result['windows']))
    trends = ''.join(
        f'<tr><td>{html.escape(t["name"])}</td><td>{t["slope_per_s"]:.4g}</td>'
        f'<td>{t["slope_std"]:.2g}</td><td>{html.escape(u)}/s</td></tr>'
        for t, u in zip(result['trends'], result['units']))
    warnings = ''.join(f'<li>{html.escape(w)}</li>' for w in result['warnings']) or \
        '<li>none</li>'
    return ('<!DOCTYPE html><html><head><meta charset="utf-8"><title>magcal: orbit '
            'calibration over time</title></head><body><h1>Calibration over time</h1>'
            '<img src="parameters_over_time.png" alt="parameters over time" '
            'style="max-width:100%"><h2>Windows</h2><table><tr><th>window</th><th>readings'
            '</th><th>scalar residual [nT rms]</th><th>vector residual x, y, z [nT rms]</th>'
            f'</tr>{rows}</table><h2>Warnings</h2><ul>{warnings}</ul><h2>Trends</h2><table>'
            '<tr><th>parameter</th><th>slope</th><th>1-sigma</th><th>unit</th></tr>'
            f'{trends}</table></body></html>\n')


def write_windows_report(result: dict, out_dir: str | os.PathLike) -> list:
    """Write ``parameters_over_time.png`` and ``index.html`` into ``out_dir``; return paths."""
    out = prepare_output_dir(out_dir)
    figure = figure_windows(result)
    png = out / 'parameters_over_time.png'
    write_atomic(png, lambda handle: figure.savefig(handle, format='png', dpi=90))
    page = out / 'index.html'
    write_atomic(page, lambda handle: handle.write(_page(result)), binary=False)
    return [png, page]
