"""The PNG figures of a calibration report (matplotlib's object-oriented API, Agg canvas).

No pyplot state, no ROS. Plots show fields in uT (raw counts as counts) and residuals in nT;
each figure is made from a :class:`~magcal_node.report.analysis.Residuals`.
"""

from __future__ import annotations

import math
from typing import Optional

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
import numpy as np
from numpy.typing import NDArray

from ..calibration import CalibrationData, CalibrationResult
from ..calibration.numerics.robust import robust_scale
from ..display import coverage_map
from .analysis import correlation_matrix, NT, Residuals, UT

#: Samples drawn at most in the scatter figures (an even stride through the data beyond).
MAX_POINTS = 4000
#: Default resolution of the PNG files [dots per inch].
DEFAULT_DPI = 100
#: Residual plots show +-this many robust scales (or noise floors, the larger) at most.
RESIDUAL_VIEW_SCALES = 6.0


def _stride(n: int, max_points: int = MAX_POINTS) -> slice:
    """Return the slice taking at most ``max_points`` of ``n`` samples, evenly spread."""
    return slice(None, None, max(1, int(math.ceil(n / max_points))))


def _marker_size(n: int) -> float:
    """Return a marker size [points] that keeps 20 samples visible and 20000 readable."""
    return float(np.clip(6.0 - 1.2 * math.log10(max(n, 1)), 1.5, 5.0))


def _view_limit(values: NDArray[np.float64], floor: float) -> float:
    """Return the half-width [same unit] of the residual axis: robust, wide enough for all."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return 1.0
    scale = robust_scale(finite - np.median(finite))
    wide = RESIDUAL_VIEW_SCALES * max(scale, floor if math.isfinite(floor) else 0.0)
    extent = float(np.max(np.abs(finite)))
    limit = min(extent, wide) if wide > 0.0 else extent
    return limit * 1.05 if limit > 0.0 else 1.0


def _figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), layout='constrained')
    FigureCanvasAgg(figure)
    return figure


def _raw_scale(data: CalibrationData) -> tuple[float, str]:
    """Return (factor, unit) in which to plot raw readings: uT for tesla, else counts."""
    return (1.0, 'count') if data.is_counts else (UT, 'uT')


def figure_sphere(data: CalibrationData, residuals: Residuals, result: CalibrationResult,
                  max_points: int = MAX_POINTS) -> Figure:
    """Plot raw (top row) and calibrated (bottom row) samples: x-y, x-z, y-z and 3-D.

    Raw readings are in uT (or counts), the calibrated field in uT; the calibrated projections
    carry the circle of the median reference modulus, the raw ones the fitted offset (+).
    Without a usable calibration only the raw row is drawn.
    """
    factor, unit = _raw_scale(data)
    take = _stride(data.n_samples, max_points)
    rows = [('raw', data.raw[take] * factor, unit)]
    if residuals.usable:
        rows.append(('calibrated', residuals.calibrated[take] * UT, 'uT'))
    radius = float(np.median(residuals.field)) * UT
    offset = np.asarray(result.offset, float) * factor
    size = _marker_size(len(rows[0][1]))
    figure = _figure(13.0, 3.3 * len(rows))
    pairs = ((0, 1), (0, 2), (1, 2))
    names = 'xyz'
    for r, (label, points, u) in enumerate(rows):
        for c, (i, j) in enumerate(pairs):
            ax = figure.add_subplot(len(rows), 4, 4 * r + c + 1)
            ax.plot(points[:, i], points[:, j], '.', ms=size, alpha=0.5,
                    color='tab:red' if r == 0 else 'tab:blue', label=f'{label} samples')
            if r == 0 and np.all(np.isfinite(offset)):
                ax.plot([offset[i]], [offset[j]], '+', ms=12, mew=2, color='k',
                        label='fitted offset')
            if r == 1:
                angle = np.linspace(0.0, 2.0 * np.pi, 361)
                ax.plot(radius * np.cos(angle), radius * np.sin(angle), '-', lw=1, color='k',
                        label='reference modulus')
            ax.set_xlabel(f'{names[i]} [{u}]')
            ax.set_ylabel(f'{names[j]} [{u}]')
            ax.set_aspect('equal', adjustable='datalim')
            ax.set_title(f'{label}: {names[i]}-{names[j]}', fontsize=10)
            ax.grid(True, lw=0.3)
        ax3 = figure.add_subplot(len(rows), 4, 4 * r + 4, projection='3d')
        ax3.scatter(points[:, 0], points[:, 1], points[:, 2], s=size ** 2 * 0.5,
                    color='tab:red' if r == 0 else 'tab:blue', alpha=0.4, depthshade=False)
        centre = 0.5 * (np.nanmax(points, axis=0) + np.nanmin(points, axis=0))
        half = 0.5 * float(np.nanmax(np.nanmax(points, axis=0) - np.nanmin(points, axis=0)))
        half = half if half > 0.0 else 1.0
        ax3.set_xlim(centre[0] - half, centre[0] + half)
        ax3.set_ylim(centre[1] - half, centre[1] + half)
        ax3.set_zlim(centre[2] - half, centre[2] + half)
        ax3.set_box_aspect((1.0, 1.0, 1.0), zoom=0.85)   # room for the z label
        ax3.set_xlabel(f'x [{u}]', fontsize=8)
        ax3.set_ylabel(f'y [{u}]', fontsize=8)
        ax3.set_zlabel(f'z [{u}]', fontsize=8)
        ax3.tick_params(labelsize=6)
        ax3.set_title(f'{label}: 3-D', fontsize=10)
    handles = [Line2D([], [], ls='', marker='.', ms=8, color='tab:red', label='raw samples')]
    if np.all(np.isfinite(offset)):
        handles.append(Line2D([], [], ls='', marker='+', ms=8, mew=2, color='k',
                              label='fitted offset'))
    if residuals.usable:
        handles += [Line2D([], [], ls='', marker='.', ms=8, color='tab:blue',
                           label='calibrated samples'),
                    Line2D([], [], ls='-', lw=1, color='k',
                           label=f'reference modulus |F| = {radius:.4g} uT')]
    figure.legend(handles=handles, loc='outside lower center', ncols=4, fontsize=8)
    shown = len(range(data.n_samples)[take])
    figure.suptitle(f'samples on the sphere ({shown} of {data.n_samples} shown)', fontsize=11)
    return figure


def _abscissa(data: CalibrationData) -> tuple[NDArray[np.float64], str]:
    """Return (x, label): the sample time [s] when known, else the sample index."""
    if data.time is not None:
        return data.time, 'time [s]'
    return np.arange(data.n_samples, dtype=float), 'sample index'


def figure_modulus(data: CalibrationData, residuals: Residuals,
                   max_points: int = MAX_POINTS * 5) -> Figure:
    """Plot the modulus of each sample before (raw units) and after (uT) against time.

    The bottom panel carries the reference modulus F. Titles give the spread: the raw
    modulus's std in % of its mean, the calibrated modulus's rms error in nT and ppm of F.
    Without a usable calibration only the raw panel is drawn.
    """
    factor, unit = _raw_scale(data)
    x, xlabel = _abscissa(data)
    take = _stride(data.n_samples, max_points)
    raw_modulus = np.linalg.norm(data.raw, axis=1) * factor
    cal_modulus = np.linalg.norm(residuals.calibrated, axis=1) * UT
    figure = _figure(10.0, 5.6 if residuals.usable else 3.0)
    panels = figure.subplots(2 if residuals.usable else 1, 1, sharex=True, squeeze=False)
    top = panels[0, 0]
    spread = 100.0 * float(np.std(raw_modulus) / np.mean(raw_modulus))
    size = _marker_size(len(x[take]))
    top.plot(x[take], raw_modulus[take], '.', ms=size, color='tab:red', label='raw |B|')
    top.set_ylabel(f'raw modulus [{unit}]')
    top.set_title(f'before: std {spread:.3g} % of the mean', fontsize=10)
    top.grid(True, lw=0.3)
    top.legend(fontsize=8, loc='upper right', markerscale=6.0 / size)
    if not residuals.usable:
        top.set_xlabel(xlabel)
        return figure
    bottom = panels[1, 0]
    error = np.linalg.norm(residuals.calibrated, axis=1) - residuals.field
    rms = float(np.sqrt(np.mean(error ** 2)))
    ppm = 1e6 * rms / float(np.median(residuals.field))
    bottom.plot(x[take], cal_modulus[take], '.', ms=size, color='tab:blue',
                label='calibrated |B|')
    bottom.plot(x[take], residuals.field[take] * UT, '-', lw=1, color='k',
                label='reference F')
    bottom.set_ylabel('calibrated modulus [uT]')
    bottom.set_xlabel(xlabel)
    bottom.set_title(f'after: rms error {rms * NT:.4g} nT ({ppm:.4g} ppm of F)', fontsize=10)
    bottom.grid(True, lw=0.3)
    bottom.legend(fontsize=8, loc='upper right', markerscale=6.0 / size)
    return figure


def _residual_label(residuals: Residuals) -> str:
    if residuals.kind == 'vector':
        return 'residual calibrated - reference (x, y, z) [nT]'
    return 'residual |calibrated| - F [nT]'


def figure_residual_histogram(residuals: Residuals, noise_floor: float) -> Figure:
    """Plot the residuals' histogram (density per nT) with N(0, noise floor) over it.

    The axis spans the bulk of the residuals (+-6 robust scales or noise floors); residuals
    beyond it are counted in the title (and not in the bars: their area is the fraction
    drawn). Without a finite noise floor no curve is drawn.
    """
    values = residuals.flat * NT
    floor = noise_floor * NT
    limit = _view_limit(values, floor)
    inside = np.abs(values) <= limit
    figure = _figure(8.0, 4.6)
    ax = figure.subplots()
    bins = int(np.clip(np.sqrt(np.count_nonzero(inside)), 10, 120))
    # density over all residuals: those beyond the axis keep their share of the area
    width = 2.0 * limit / bins
    ax.hist(values[inside], bins=bins, range=(-limit, limit),
            weights=np.full(int(np.count_nonzero(inside)), 1.0 / (values.size * width)),
            color='tab:blue', alpha=0.6, label=f'residuals ({values.size})')
    rms = float(np.sqrt(np.mean(values ** 2)))
    if math.isfinite(floor) and floor > 0.0:
        grid = np.linspace(-limit, limit, 401)
        pdf = np.exp(-0.5 * (grid / floor) ** 2) / (floor * math.sqrt(2.0 * math.pi))
        ax.plot(grid, pdf, '-', color='k', lw=1.5,
                label=f'noise floor N(0, {floor:.4g} nT)')
    else:
        ax.plot([], [], ' ', label='noise floor unknown: no curve')
    ax.set_xlim(-limit, limit)
    ax.set_xlabel(_residual_label(residuals))
    ax.set_ylabel('probability density [1/nT]')
    outside = values.size - int(np.count_nonzero(inside))
    title = f'residual rms {rms:.4g} nT'
    if outside:
        title += f'; {outside} beyond +-{limit:.3g} nT not drawn'
    ax.set_title(title, fontsize=10)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    return figure


def figure_residual_against(x: NDArray[np.float64], xlabel: str, residuals: Residuals,
                            noise_floor: float, max_points: int = MAX_POINTS * 5) -> Figure:
    """Plot residuals [nT] against ``x`` (time [s] or a temperature [degC]), +-noise floor.

    A vector fit's residual components are drawn as three series (x, y, z). The residual axis
    is limited as in :func:`figure_residual_histogram`.
    """
    take = _stride(len(x), max_points)
    values = residuals.values * NT
    floor = noise_floor * NT
    size = _marker_size(len(x[take]))
    figure = _figure(10.0, 4.0)
    ax = figure.subplots()
    if residuals.kind == 'vector':
        for i, (axis, colour) in enumerate(zip('xyz', ('tab:red', 'tab:green', 'tab:blue'))):
            ax.plot(x[take], values[take, i], '.', ms=size, color=colour, alpha=0.6,
                    label=f'{axis} component')
    else:
        ax.plot(x[take], values[take], '.', ms=size, color='tab:blue', alpha=0.6,
                label='|calibrated| - F')
    if math.isfinite(floor) and floor > 0.0:
        for sign in (1.0, -1.0):
            ax.axhline(sign * floor, ls='--', lw=1, color='k',
                       label=f'+-noise floor {floor:.4g} nT' if sign > 0 else None)
    limit = _view_limit(np.ravel(values), floor)
    ax.set_ylim(-limit, limit)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(_residual_label(residuals))
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8, loc='upper right', markerscale=6.0 / size)
    return figure


def figure_coverage(directions: NDArray[np.float64],
                    max_points: int = MAX_POINTS) -> Figure:
    """Map the 48 equal-area direction cells in latitude/longitude with each cell's count.

    Colour: samples per cell (grey: empty); dots: the directions themselves. Latitude is
    asin(z / |v|) [deg], longitude atan2(y, x) [deg], as the library's cells.
    """
    counts = coverage_map.cell_counts(directions)
    figure = _figure(9.0, 4.8)
    ax = figure.subplots()
    masked = np.ma.masked_equal(counts, 0)
    cmap = matplotlib.colormaps['viridis'].with_extremes(bad='0.85')
    norm = LogNorm(vmin=1.0, vmax=max(float(counts.max()), 10.0))
    mesh = ax.pcolormesh(coverage_map.AZIMUTH_EDGES_DEG, coverage_map.LATITUDE_EDGES_DEG,
                         masked, cmap=cmap, norm=norm, edgecolors='w', linewidth=1.0)
    figure.colorbar(mesh, ax=ax, label='samples in the cell (log scale)')
    finite = directions[np.isfinite(directions).all(axis=1)]
    length = np.linalg.norm(finite, axis=1)
    finite = finite[length > 0.0] / length[length > 0.0, None]
    if finite.shape[0]:
        take = _stride(finite.shape[0], max_points)
        lon = np.degrees(np.arctan2(finite[take, 1], finite[take, 0]))
        lat = np.degrees(np.arcsin(np.clip(finite[take, 2], -1.0, 1.0)))
        ax.plot(lon, lat, '.', ms=1, color='k', alpha=0.25)
    lon_mid = 0.5 * (coverage_map.AZIMUTH_EDGES_DEG[:-1] + coverage_map.AZIMUTH_EDGES_DEG[1:])
    lat_mid = 0.5 * (coverage_map.LATITUDE_EDGES_DEG[:-1]
                     + coverage_map.LATITUDE_EDGES_DEG[1:])
    for b, lat in enumerate(lat_mid):
        for s, lon in enumerate(lon_mid):
            bright = counts[b, s] == 0 or norm(counts[b, s]) > 0.6
            ax.text(lon, lat, str(counts[b, s]), ha='center', va='center', fontsize=9,
                    color='k' if bright else 'w', fontweight='bold')
    ax.set_xlim(-180.0, 180.0)
    ax.set_ylim(-90.0, 90.0)
    ax.set_xticks(coverage_map.AZIMUTH_EDGES_DEG)
    ax.set_yticks(np.round(coverage_map.LATITUDE_EDGES_DEG, 1))
    ax.set_xlabel('longitude (azimuth of x, y) [deg]')
    ax.set_ylabel('latitude [deg]')
    hit = int(np.count_nonzero(counts))
    ax.set_title(f'direction coverage: {hit}/{coverage_map.N_CELLS} equal-area cells '
                 f'({100.0 * hit / coverage_map.N_CELLS:.0f} %)', fontsize=10)
    return figure


def figure_correlation(result: CalibrationResult) -> Optional[Figure]:
    """Plot the parameters' correlation matrix (from the covariance); None without one.

    Values are annotated for up to 15 parameters.
    """
    if result.covariance is None:
        return None
    corr = correlation_matrix(result.covariance)
    names = list(result.parameter_names)
    p = len(names)
    size = float(np.clip(0.45 * p + 2.5, 5.0, 12.0))
    figure = _figure(size + 1.2, size)
    ax = figure.subplots()
    image = ax.imshow(np.ma.masked_invalid(corr), cmap='RdBu_r', vmin=-1.0, vmax=1.0)
    figure.colorbar(image, ax=ax, label='correlation coefficient', shrink=0.8)
    ax.set_xticks(range(p), names, rotation=90, fontsize=8)
    ax.set_yticks(range(p), names, fontsize=8)
    if p <= 15:
        for i in range(p):
            for j in range(p):
                if math.isfinite(corr[i, j]):
                    ax.text(j, i, f'{corr[i, j]:.2f}', ha='center', va='center', fontsize=7,
                            color='w' if abs(corr[i, j]) > 0.6 else 'k')
    ax.set_title('parameter correlation (from the covariance)', fontsize=10)
    return figure
