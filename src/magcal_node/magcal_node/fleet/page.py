"""The fleet's HTML page: the flagged changes first, then a plot per vehicle of its history.

Each vehicle's plot shows its offsets [nT] and scales (``M_ii`` [ppm]) over time [days since
the fleet's first log] as changes since its first calibration (whose values the legend
gives: offsets in nT, scale errors ``M_ii - 1`` in ppm), with 1-sigma error bars, and a
vertical line at each flagged change. Figures are PNG files in ``OUT/plots/``
(matplotlib's object-oriented API on an Agg canvas, as :mod:`magcal_node.report` draws),
linked from ``OUT/index.html``.
"""

from __future__ import annotations

import datetime
import html
import os
import re
from pathlib import Path
from typing import Any, Optional, Sequence

from ..calibration.files.atomic_file import write_atomic, write_text_atomic
from ..calibration.presentation.precision import estimate_parts, format_value
from .discover import FleetError
from .history import Change

NT = 1e9
PPM = 1e6
DAY_S = 86_400.0
OFFSETS = ('b_x', 'b_y', 'b_z')
SCALES = ('M_xx', 'M_yy', 'M_zz')
_CSS = ('body{font-family:sans-serif;max-width:70em;margin:1em auto;padding:0 1em}'
        'table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 6px;'
        'text-align:right}th{background:#eee}td.l{text-align:left}.flag{color:#b00}'
        'img{max-width:100%}')


def human(value: float, std: Optional[float], unit: str) -> tuple[str, str, str]:
    """Return (value, 1-sigma, unit) in human units: nT for T, ppm for dimensionless."""
    human_units = {'T': (NT, 'nT'), '1': (PPM, 'ppm'), '': (PPM, 'ppm')}
    factor, shown = human_units.get(unit, (1.0, unit))
    std_value = float('nan') if std is None else std * factor
    text, sigma = estimate_parts(value * factor, std_value)
    return text, sigma, shown


def _file_name(vehicle: str) -> str:
    return 'vehicle_' + (re.sub(r'[^A-Za-z0-9_.-]', '_', vehicle) or '_') + '.png'


def _origin(histories: dict[str, Sequence[dict[str, Any]]]) -> Optional[float]:
    times = [r['time_s'] for h in histories.values() for r in h if r.get('time_s') is not None]
    return min(times) if times else None


def _x(records: Sequence[dict[str, Any]], origin: Optional[float]
       ) -> tuple[list[float], str]:
    """Return the abscissae (days since ``origin``, or the log's rank) and their label."""
    if origin is None or any(r.get('time_s') is None for r in records):
        return [float(i) for i in range(len(records))], 'log (in order; some have no time)'
    return [(r['time_s'] - origin) / DAY_S for r in records], 'time since the first log [days]'


def figure_vehicle(vehicle: str, history: Sequence[dict[str, Any]],
                   changes: Sequence[Change], origin: Optional[float]):
    """Plot a vehicle's offsets [nT] and scale errors [ppm] in time, with 1-sigma bars."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(8.0, 4.5), layout='constrained')
    FigureCanvasAgg(figure)
    axes = figure.subplots(2, 1, sharex=True)
    x, label = _x(history, origin)
    for ax, names, factor, offset, unit in ((axes[0], OFFSETS, NT, 0.0, 'nT'),
                                            (axes[1], SCALES, PPM, 1.0, 'ppm')):
        for name in names:
            values = [r['fit']['parameters'].get(name) for r in history]
            if all(v is None for v in values):
                continue
            stds = [r['fit']['std'].get(name) for r in history]
            k = next(i for i, v in enumerate(values) if v is not None)
            first, first_std = values[k], stds[k]
            y = [float('nan') if v is None else (v - first) * factor for v in values]
            err = [float('nan') if s is None else s * factor for s in stds]
            text, sigma = estimate_parts((first - offset) * factor, float('nan')
                                         if first_std is None else first_std * factor)
            first_text = f'{text} ± {sigma}' if sigma else text
            ax.errorbar(x, y, yerr=err, marker='o', markersize=3, capsize=2,
                        label=f'{name} (first {first_text} {unit})')
        ax.set_ylabel(f'{"offset" if offset == 0.0 else "scale"} change [{unit}]')
        ax.legend(loc='best', fontsize='small')
        ax.grid(True, alpha=0.3)
    sources = [r['source'] for r in history]
    for change in changes:
        if change.source in sources:
            for ax in axes:
                ax.axvline(x[sources.index(change.source)], color='red', alpha=0.4)
    axes[1].set_xlabel(label)
    axes[0].set_title(f'vehicle {vehicle}: {len(history)} calibrations')
    return figure


def _changes_table(changes: Sequence[Change]) -> str:
    if not changes:
        return '<p>No parameter changed beyond the threshold.</p>'
    rows = ['<table><tr><th>vehicle</th><th>parameter</th><th>log</th><th>previous log</th>'
            '<th>change</th><th>combined 1-sigma</th><th>sigma</th></tr>']
    for c in changes:
        delta, combined, unit = human(c.delta, c.combined_std, c.unit)
        rows.append(f'<tr class="flag"><td class="l">{html.escape(c.vehicle)}</td>'
                    f'<td class="l">{html.escape(c.parameter)}</td>'
                    f'<td class="l">{html.escape(c.source)}</td>'
                    f'<td class="l">{html.escape(c.previous_source)}</td>'
                    f'<td>{delta} {unit}</td><td>{combined} {unit}</td>'
                    f'<td>{format_value(c.sigma, 3)}</td></tr>')
    return '\n'.join(rows) + '</table>'


def _failed_table(records: Sequence[dict[str, Any]]) -> str:
    failed = [r for r in records if not r.get('success')]
    if not failed:
        return ''
    rows = ['<h2>Logs not calibrated</h2><table><tr><th>vehicle</th><th>log</th>'
            '<th>error</th></tr>']
    rows += [f'<tr><td class="l">{html.escape(r.get("vehicle", ""))}</td>'
             f'<td class="l">{html.escape(r["source"])}</td>'
             f'<td class="l">{html.escape(r.get("error") or "")}</td></tr>' for r in failed]
    return '\n'.join(rows) + '</table>'


def write_page(out: str | os.PathLike, records: Sequence[dict[str, Any]],
               histories: dict[str, Sequence[dict[str, Any]]], changes: Sequence[Change],
               threshold: float, dpi: int = 80) -> Path:
    """Write ``OUT/index.html`` and ``OUT/plots/vehicle_<name>.png``; return the page."""
    out = Path(out)
    plots = out / 'plots'
    try:
        plots.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FleetError(f'{plots}: cannot create the folder: {err.strerror}') from err
    origin = _origin(histories)
    flagged = {c.vehicle for c in changes}
    order = sorted(histories, key=lambda v: (v not in flagged, v))
    ok = sum(1 for r in records if r.get('success'))
    created = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
    parts = ['<!DOCTYPE html>', '<html lang="en"><head><meta charset="utf-8">',
             f'<title>magcal fleet: {len(histories)} vehicles</title>',
             f'<style>{_CSS}</style></head><body>',
             f'<h1>Fleet: {len(histories)} vehicles, {len(records)} logs</h1>',
             f'<p>{ok} logs calibrated, {len(records) - ok} not. A change is flagged where a '
             "parameter differs from the same vehicle's previous calibration by more than "
             f'{format_value(threshold, 3)} times their combined 1-sigma '
             f'sqrt(s1<sup>2</sup> + s2<sup>2</sup>). Written {html.escape(created)}.</p>',
             f'<h2>Flagged changes ({len(changes)})</h2>', _changes_table(changes),
             _failed_table(records), '<h2>Vehicles</h2>']
    for vehicle in order:
        mine = [c for c in changes if c.vehicle == vehicle]
        figure = figure_vehicle(vehicle, histories[vehicle], mine, origin)
        name = _file_name(vehicle)
        write_atomic(plots / name, lambda handle, f=figure: f.savefig(handle, format='png',
                                                                      dpi=dpi),
                     binary=True, error=FleetError)
        note = (f' <span class="flag">changed: '
                f'{html.escape(", ".join(sorted({c.parameter for c in mine})))}</span>'
                if mine else '')
        src = html.escape(f'plots/{name}', quote=True)
        parts.append(f'<h3>{html.escape(vehicle)}{note}</h3><a href="{src}"><img src="{src}" '
                     f'alt="history of {html.escape(vehicle, quote=True)}"></a>')
    parts.append('</body></html>')
    page = out / 'index.html'
    write_text_atomic(page, '\n'.join(parts) + '\n', error=FleetError)
    return page
