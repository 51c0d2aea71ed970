"""The calibration report: PNG figures of a calibration and one self-contained HTML page.

Pure (numpy and matplotlib's object-oriented API on the Agg canvas; no pyplot state, no ROS).
Everything is computed from a :class:`~magcal_node.calibration.CalibrationData` and the
:class:`~magcal_node.calibration.CalibrationResult` applied to it:

* ``sphere.png``: raw and calibrated samples, three orthogonal projections and a 3-D view;
* ``modulus.png``: the field modulus of each sample before and after calibration;
* ``residual_histogram.png``: the residuals against a normal curve of the noise floor;
* ``residual_time.png``, ``residual_temperature_sensor.png``,
  ``residual_temperature_electronics.png``: the residuals against time and the two
  temperatures, each only when the data has that column (the page says so otherwise);
* ``coverage.png``: the 48 equal-area direction cells of the fit as a latitude/longitude map
  with the hit count of each;
* ``correlation.png``: the parameter correlation matrix from the fit's covariance.

Residuals are those the fit minimises: for a vector fit (reference vectors) the components of
``calibrated - reference`` [T], otherwise the modulus error ``|calibrated| - F`` [T]. Plots
show fields in uT and residuals in nT. :func:`write_report` writes every file atomically
(temporary file and rename) into one folder; :func:`build_report` makes the figures and the
page in memory.
"""

from __future__ import annotations

import dataclasses
import datetime
import html
import math
import os
from pathlib import Path
from typing import Callable, Optional

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
import numpy as np
from numpy.typing import NDArray

from . import coverage_map
from .calibration import atomic_file, CalibrationData, CalibrationResult, format_summary
from .calibration.errors import InputDataError, MagcalError
from .calibration.models import describe_parameter, is_orsted, linear_from_parameters
from .calibration.precision import (angle_unit, estimate_parts, format_sigma, format_value,
                                    NOT_AVAILABLE)
from .calibration.robust import robust_scale
from .calibration.summary import derived_quantities, derived_values

#: Samples drawn at most in the scatter figures (an even stride through the data beyond).
MAX_POINTS = 4000
#: Default resolution of the PNG files [dots per inch].
DEFAULT_DPI = 100
#: Residual plots show +-this many robust scales (or noise floors, the larger) at most.
RESIDUAL_VIEW_SCALES = 6.0

UT = 1e6   # uT per T
NT = 1e9   # nT per T
ARCSEC = math.degrees(1.0) * 3600.0

#: Temperature columns: attribute, file stem, label, CSV column.
TEMPERATURES = (
    ('temperature_sensor', 'residual_temperature_sensor', 'sensor temperature', 'temp_sensor'),
    ('temperature_electronics', 'residual_temperature_electronics', 'electronics temperature',
     'temp_electronics'),
)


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


class ReportError(MagcalError):
    """An output folder or inputs the report cannot be written from (one-line message)."""


# --------------------------------------------------------------------------------------------
# residuals


@dataclasses.dataclass
class Residuals:
    """The calibrated samples and their residuals, as the report plots them.

    Attributes
    ----------
    kind : 'vector' or 'scalar'
        ``vector``: ``values`` (N, 3) = calibrated - reference [T]; ``scalar``: ``values`` (N,)
        = |calibrated| - F [T].
    values : array [T]
    calibrated : (N, 3) array [T]
    field : (N,) array [T]
        The reference modulus F of each sample.
    directions : (N, 3) array
        The directions the fit's coverage counts: the reference vectors for a vector fit, else
        the calibrated field.
    """

    kind: str
    values: NDArray[np.float64]
    calibrated: NDArray[np.float64]
    field: NDArray[np.float64]
    directions: NDArray[np.float64]

    @property
    def usable(self) -> bool:
        """True when the calibration gave a finite field for every sample."""
        return bool(np.all(np.isfinite(self.calibrated)))

    @property
    def flat(self) -> NDArray[np.float64]:
        """Every residual value as one 1-D array [T] (3N components for a vector fit)."""
        return np.ravel(self.values)


def compute_residuals(data: CalibrationData, result: CalibrationResult,
                      field: Optional[float] = None) -> Residuals:
    """Apply ``result`` to ``data`` and return the residuals the report shows.

    A vector residual needs reference vectors and a vector fit (a scalar fit does not know the
    sensor's rotation, so comparing its output with reference vectors would show that
    rotation). The reference modulus F is, first to last: ``field`` [T], the data's
    ``reference_scalar``, the modulus of its ``reference_vector``, the field the fit used.
    A failed fit (NaN parameters) gives NaN calibrated values (``usable`` False) and the
    directions of the reference vectors, or else of the raw readings.
    """
    if data.units != result.units:
        raise InputDataError(
            f'the calibration is for raw readings in {result.units} but the data were read '
            f'in {data.units} (use --units {"counts" if result.units == "counts" else "T"} '
            'or a unit such as uT)')
    calibrated = result.calibrate(data.raw, time=data.time,
                                  temperature_sensor=data.temperature_sensor,
                                  temperature_electronics=data.temperature_electronics)
    if field is not None:
        modulus = np.full(data.n_samples, float(field))
    elif data.reference_scalar is not None:
        modulus = data.reference_scalar
    elif data.reference_vector is not None:
        modulus = np.linalg.norm(data.reference_vector, axis=1)
    elif result.field:
        modulus = np.full(data.n_samples, float(result.field))
    else:
        raise InputDataError('no reference field in the data or the calibration: give the '
                             'field modulus with --field (e.g. --field 50uT)')
    if data.reference_vector is not None and result.method == 'vector':
        return Residuals('vector', calibrated - data.reference_vector, calibrated, modulus,
                         data.reference_vector)
    values = np.linalg.norm(calibrated, axis=1) - modulus
    directions = calibrated
    if not np.all(np.isfinite(calibrated)):
        directions = data.reference_vector if data.reference_vector is not None else data.raw
    return Residuals('scalar', values, calibrated, modulus, directions)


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


# --------------------------------------------------------------------------------------------
# figures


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


def correlation_matrix(covariance: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the correlation matrix of a covariance (NaN where a variance is not positive)."""
    cov = np.asarray(covariance, dtype=float)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide='ignore', invalid='ignore'):
        corr = cov / np.outer(sd, sd)
    corr[~np.isfinite(corr)] = np.nan
    bad = ~(sd > 0.0)
    corr[bad, :] = np.nan
    corr[:, bad] = np.nan
    return np.clip(corr, -1.0, 1.0)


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


# --------------------------------------------------------------------------------------------
# coefficient table


@dataclasses.dataclass
class CoefficientRow:
    """One parameter in SI and in human units (``human_*`` NaN when there is no conversion)."""

    name: str
    description: str
    value: float
    std: float
    crlb: float
    unit: str
    human_value: float
    human_std: float
    human_crlb: float
    human_unit: str


def _human(name: str, counts: bool) -> tuple[float, float, str]:
    """Return (factor, shift, unit): human = (SI - shift) * factor for the parameter ``name``.

    Offsets in nT (counts stay counts), scales as ppm of their deviation from 1 (nT per count
    or counts per uT for counts), angles in arcsec, rates per degC or per hour.
    """
    group, _, index = name.partition('_')
    if group in ('b', 'b0'):
        return (1.0, 0.0, 'count') if counts else (NT, 0.0, 'nT')
    if group == 'M':
        if counts:
            return NT, 0.0, 'nT/count'
        diagonal = len(index) == 2 and index[0] == index[1]
        return 1e6, 1.0 if diagonal else 0.0, 'ppm (M-1)' if diagonal else 'ppm'
    if group == 'S0':
        return (1e-6, 0.0, 'count/uT') if counts else (1e6, 1.0, 'ppm (S-1)')
    if group == 'u':
        return ARCSEC, 0.0, 'arcsec'
    if group == 'bA':
        return (1.0, 0.0, 'count/degC') if counts else (NT, 0.0, 'nT/degC')
    if group == 'bt':
        return (3600.0, 0.0, 'count/h') if counts else (NT * 3600.0, 0.0, 'nT/h')
    if group in ('SA', 'SS'):
        return (1e-6, 0.0, 'count/uT/degC') if counts else (1e6, 0.0, 'ppm/degC')
    if group == 'St':
        return (1e-6 * 3600.0, 0.0, 'count/uT/h') if counts else (1e6 * 3600.0, 0.0, 'ppm/h')
    return math.nan, 0.0, ''


def coefficient_rows(result: CalibrationResult) -> list[CoefficientRow]:
    """Return the coefficient table: each parameter, its 1-sigma and CRLB, SI and human.

    Angles are in arcsec, in degrees when above about 1 degree.
    """
    counts = result.units == 'counts'
    rows = []
    for k, name in enumerate(result.parameter_names):
        factor, shift, unit = _human(name, counts)
        value, std, crlb = (float(result.parameters[k]), float(result.std[k]),
                            float(result.crlb_std[k]))
        if unit == 'arcsec':
            scale, unit = angle_unit([value * factor])
            factor *= scale
        rows.append(CoefficientRow(
            name=name, description=describe_parameter(name), value=value, std=std, crlb=crlb,
            unit=result.parameter_units[k] if k < len(result.parameter_units) else '',
            human_value=(value - shift) * factor, human_std=std * factor,
            human_crlb=crlb * factor, human_unit=unit))
    return rows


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


def offset_field_equivalent(result: CalibrationResult
                            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the offset as a field, ``M b`` [T], and its 1-sigma [T] (linear models).

    For raw counts this is the offset in tesla (``offset_T`` of ``magcal fit --json``); the
    1-sigma is propagated from the covariance (NaN without one).
    """
    p = np.asarray(result.parameters, dtype=float)
    names = result.parameter_names

    def field(q: NDArray[np.float64]) -> NDArray[np.float64]:
        matrix, offset = linear_from_parameters(q, names)
        return matrix @ offset

    value = field(p)
    if result.covariance is None:
        return value, np.full(3, math.nan)
    jac = np.empty((3, p.size))
    for k in range(p.size):   # exact: M b is bilinear, so central differences are exact
        step = max(abs(p[k]), 1e-30) * 1e-6
        up, down = p.copy(), p.copy()
        up[k] += step
        down[k] -= step
        jac[:, k] = (field(up) - field(down)) / (2.0 * step)
    cov = jac @ np.asarray(result.covariance, dtype=float) @ jac.T
    return value, np.sqrt(np.clip(np.diag(cov), 0.0, None))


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
                source: str = '', calibration_source: Optional[str] = None) -> str:
    """Return the HTML page (inline CSS, relative links to ``<name>.png`` of ``figures``).

    A figure that is None is shown as its caption in italics (e.g. a column not in the data).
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
    parts.append('<h2>Summary</h2><pre>' + html.escape(format_summary(result)) + '</pre>')
    parts.append('<h2>Coefficients</h2>' + _table(result) + _derived_table(result))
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
                 calibration_source: Optional[str] = None) -> Report:
    """Make every figure and the page for ``result`` applied to ``data`` (nothing written).

    ``field`` [T] overrides the reference modulus (see :func:`compute_residuals`). Figures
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
    page = render_html(data, result, residuals, figures, captions, source, calibration_source)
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
