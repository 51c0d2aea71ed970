"""``fit``: validate, resolve the model and method once, dispatch, assemble the result.

The front door, in the shape of scipy's ``least_squares``: each estimator lives in a module
of its own and returns an :class:`~.estimate.Estimate`, which :func:`_assemble` turns into
the one :class:`CalibrationResult`.

Noise model: every raw component of sample i carries independent Gaussian noise of standard
deviation ``sigma_i`` (raw units): ``noise_std`` if given, else ``raw_std[i]`` if the data
have it, else one level estimated from the residuals.

vector (linear12)
    Closed-form weighted least squares of the forward model, :mod:`.vector`.
scalar (linear12)
    Gauss-Newton on the modulus from an ellipsoid start, M upper triangular,
    :mod:`.scalar`.
orsted (scalar with an Ørsted model, or method ``orsted``)
    The linearized robust least squares of seed eq. 9-11, on the modulus or (method
    ``vector``) on the reference vectors, :mod:`.estimators.orsted`.
thin_shell_bisection
    The seed's F'SATI interval halving, :mod:`.thin_shell`.

The input checks are in :mod:`.checks`, the Cramér-Rao bound in :mod:`.crlb`, the
observability analysis in :mod:`.observability`, the reference screening in
:mod:`.screening`.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from typing import Mapping, Optional

import numpy as np

from .errors import InputDataError
from .estimators.estimate import Estimate, STATUS_UNDETERMINED
from .estimators.orsted import fit_orsted
from .estimators.scalar import ellipsoid_start, fit_scalar
from .estimators.thin_shell import fit_thin_shell, sigma_eq2
from .estimators.vector import fit_vector
from .inputs.checks import check_arguments, prepare
from .inputs.context import FitContext
from .inputs.data import CalibrationData
from .metrology import observability as obs
from .metrology import screening
from .metrology.crlb import cramer_rao_bound
from .models.catalog import (default_parameter_names, is_orsted, parameter_units,
                             resolve_model_method)
from .numerics.robust import cell_coverage, coverage, direction_cells_of, rejection_cut
from .result import CalibrationResult
from .warning_codes import warning

__all__ = ['cramer_rao_bound', 'default_parameter_names', 'ellipsoid_start', 'fit',
           'resolve_model_method', 'STATUS_UNDETERMINED']


def fit(data: CalibrationData, model: str = 'linear12', method: str = 'auto',
        robust: bool = True, field=None, noise_std: Optional[float] = None,
        prior: Optional[Mapping[str, tuple[float, float]]] = None, *,
        intervals=None, reference_temperature_sensor: float = 20.0,
        reference_temperature_electronics: float = 20.0,
        reference_time: Optional[float] = None, rcond: float = obs.RCOND,
        max_iterations: int = 50, tolerance: float = 1e-3) -> CalibrationResult:
    """Fit a calibration model to ``data``; see the module docstring for the estimators.

    Parameters
    ----------
    data : CalibrationData
    model : 'linear12', 'orsted' or 'orsted9'
    method : 'auto', 'vector', 'scalar', 'thin_shell_bisection' or 'orsted'
        ``auto``: vector with reference vectors, else scalar (the Ørsted estimator for the
        Ørsted models). ``orsted`` with the default model fits ``orsted``.
    robust : bool
        Huber IRLS with a rejection cut (see :mod:`.robust`) and, for the scalar estimators,
        down-weighting of densely sampled directions.
    field : float [T] or str ('50uT') or None
        Constant modulus for scalar fits (overrides ``reference_scalar``). Without it, scalar
        fits use ``reference_scalar`` or the modulus of ``reference_vector``.
    noise_std : float or None
        Raw noise std per component (raw units); None: ``raw_std`` or estimated.
    prior : {name: (value, std)} or None
        A priori values ``m_p`` with weights ``W_p = 1/std^2`` (scalar and Ørsted fits).
    intervals : {eq. 1 name: (k_min, k_max)} or (12, 2) array, thin_shell_bisection only.
    reference_temperature_sensor, reference_temperature_electronics : degC (Tref of eq. 7)
    reference_time : s, default the first sample's time.
    rcond : normalized-information eigenvalue below which a direction is undetermined.

    Returns a :class:`CalibrationResult`; a fit that cannot determine its parameters or does
    not converge has ``success=False``. Bad input raises :class:`InputDataError`.
    """
    check_arguments(data, model, method)
    model, method = resolve_model_method(model, method, data.reference_vector is not None)
    ctx = prepare(data, model, method, robust, field, noise_std, prior, intervals,
                  reference_temperature_sensor, reference_temperature_electronics,
                  reference_time, rcond, max_iterations, tolerance)
    if data.raw.nbytes >= BACKGROUND_DIGEST_BYTES:
        ctx.digest = _BackgroundDigest(ctx.data)
    return _screened(ctx)


#: Data of at least this size (raw bytes) are hashed in a thread beside the fit.
BACKGROUND_DIGEST_BYTES = 1 << 22


class _BackgroundDigest:
    """``data.digest()`` computed in a thread while the fit runs (hashlib releases the GIL).

    Called with the data it was started on, it waits for that thread; with other data (a
    screened subset) it hashes them in the caller.
    """

    def __init__(self, data: CalibrationData) -> None:
        self.data = data
        self.value: Optional[str] = None
        self.thread = threading.Thread(target=self._run, name='magcal-digest', daemon=True)
        self.thread.start()

    def _run(self) -> None:
        self.value = self.data.digest()

    def __call__(self, data: CalibrationData) -> str:
        if data is not self.data:
            return data.digest()
        self.thread.join()
        return self.value if self.value is not None else data.digest()


def _dispatch(ctx: FitContext) -> CalibrationResult:
    """Run the estimator of the context's model and method; return its assembled result."""
    if ctx.method == 'thin_shell_bisection':
        estimate = fit_thin_shell(ctx)
    elif is_orsted(ctx.model):
        estimate = fit_orsted(ctx, vector=ctx.method == 'vector')
    elif ctx.method == 'vector':
        estimate = fit_vector(ctx)
    else:
        estimate = fit_scalar(ctx)
    return _assemble(ctx, estimate)


def _screened(ctx: FitContext) -> CalibrationResult:
    """Fit robustly, leave out the samples whose reference the model contradicts, refit.

    The references are judged when they vary per sample (reference vectors, or a reference
    modulus column); a constant ``field`` cannot be wrong for one sample. A robust request
    with nothing contradicted returns the screening fit itself.
    """
    d = ctx.data
    vector = ctx.method == 'vector'
    if not vector and ctx.field_given:
        return _dispatch(ctx)
    method = 'scalar' if ctx.method == 'thin_shell_bisection' else ctx.method
    screen_ctx = dataclasses.replace(ctx, robust=True, method=method,
                                     warnings=list(ctx.warnings))
    first = _dispatch(screen_ctx)
    if not first.success:
        return first if screen_ctx.method == ctx.method and ctx.robust else _dispatch(ctx)
    calibrated = first.calibrate(d.raw, d.time, d.temperature_sensor,
                                 d.temperature_electronics)
    gain = math.sqrt(float(np.sum(np.asarray(first.matrix) ** 2)) / 3.0)
    noise_t = first.noise_std * ctx.rel * (gain if vector else ctx.modulus_gain(
        np.full(d.n_samples, gain)))
    cut = rejection_cut(d.n_samples * (3 if vector else 1))
    if vector:
        found = screening.screen_vectors(calibrated, d.reference_vector, noise_t, cut)
    else:
        found = screening.screen_moduli(calibrated, ctx.field, noise_t, cut)
    if not found.count:
        return first if screen_ctx.method == ctx.method and ctx.robust else _dispatch(ctx)
    if found.count > screening.MAX_FRACTION * d.n_samples:
        raise InputDataError(found.refusal(d.n_samples))
    keep = ~found.contradicted
    return _dispatch(dataclasses.replace(
        ctx, data=d.subset(keep), field=None if ctx.field is None else ctx.field[keep],
        reference_std_T=(None if ctx.reference_std_T is None else ctx.reference_std_T[keep]),
        warnings=ctx.warnings + found.fit_warnings()))


def _mean_square(values: np.ndarray) -> float:
    """Return ``np.mean(values ** 2)`` (the same sum and division; NaN for no values)."""
    if values.size == 0:
        return math.nan
    return float((values * values).sum() / values.size)


def _modulus_figures(cal: np.ndarray, f, cells: bool):
    """Return ((sum (|c| - F)^2, sum (|c|^2 - F^2)^2) [T^2, T^4], cells or None) of rows.

    ``cells``: also the direction cells of the rows (from the same moduli).
    """
    c0, c1, c2 = cal[:, 0], cal[:, 1], cal[:, 2]
    modulus2 = c0 * c0 + c1 * c1 + c2 * c2
    mod = np.sqrt(modulus2)
    resid = mod - f
    sum_r = float((resid * resid).sum()) if resid.size else math.nan  # (_mean_square's)
    out = direction_cells_of(cal, mod) if cells else None
    e = modulus2 - f * f
    return (sum_r, float(np.dot(e, e))), out


#: Beyond this many accepted samples the residual figures are summed in blocks of it.
FIGURE_BLOCK = 32768


def _modulus_sums(cal: np.ndarray, f, cells: bool):
    """Return :func:`_modulus_figures` summed over blocks (temporaries in the CPU cache)."""
    n = cal.shape[0]
    sum_r = sum_e = 0.0
    out = np.empty(n, dtype=np.intp) if cells else None
    per_sample = np.ndim(f) > 0
    for lo in range(0, n, FIGURE_BLOCK):
        hi = min(lo + FIGURE_BLOCK, n)
        (r, e), c = _modulus_figures(cal[lo:hi], f[lo:hi] if per_sample else f, cells)
        sum_r += r
        sum_e += e
        if cells:
            out[lo:hi] = c
    return (sum_r, sum_e), out


def _assemble(ctx: FitContext, est: Estimate) -> CalibrationResult:
    """Return the one result of an estimate: residuals [T], noise floor, coverage, warnings.

    Residual figures are over the accepted samples: the rms of the vector residual or of the
    modulus residual, seed eq. 2's sigma, and the residual rms the noise alone would leave.
    """
    d = ctx.data
    accepted, calibrated, directions = est.accepted, est.calibrated, est.directions
    matrix, names, sigma_raw = est.matrix, est.names, est.sigma_raw
    n_acc = int(np.count_nonzero(accepted))
    warnings = list(ctx.warnings) + est.warnings
    residual_rms = sig2 = floor = math.nan
    cov_cells = None
    if calibrated is not None:
        all_in = n_acc == d.n_samples
        cal = calibrated if all_in else calibrated[accepted]
        if est.vector:
            ref = d.reference_vector if all_in else d.reference_vector[accepted]
            residual_rms = float(np.sqrt(np.mean((cal - ref) ** 2)))
            sig2 = sigma_eq2(cal, np.sqrt(np.einsum('ij,ij->i', ref, ref)))
        else:
            f = ctx.field if all_in else ctx.field[accepted]
            cells = all_in and directions is None and est.coverage is None
            if n_acc > FIGURE_BLOCK:
                sums, cov_cells = _modulus_sums(cal, f, cells)
            else:
                sums, cov_cells = _modulus_figures(cal, f, cells)
            residual_rms = math.sqrt(sums[0] / n_acc) if n_acc else math.nan
            sig2 = float(np.sqrt(sums[1] / max(n_acc - 1, 1)))
        if directions is None:
            directions = calibrated
    if math.isfinite(sigma_raw) and calibrated is not None:
        if est.vector:
            rel = ctx.rel[accepted] if d.raw_std is not None else np.ones(1)
            gain2 = np.trace(np.asarray(matrix) @ np.asarray(matrix).T) / 3.0
            sigma_t = sigma_raw * math.sqrt(float(np.mean(rel ** 2)) * gain2)
            floor = sigma_t * math.sqrt(max(1.0 - len(names) / (3.0 * n_acc), 0.0))
        else:
            if d.raw_std is not None:
                gain_acc = est.gain[accepted] * ctx.rel[accepted]
            else:
                gain_acc = est.gain if n_acc == d.n_samples else est.gain[accepted]
            sigma_t = sigma_raw * math.sqrt(_mean_square(gain_acc))
            floor = sigma_t * math.sqrt(max(1.0 - len(names) / n_acc, 0.0))
    if est.coverage is not None:
        cov_frac = est.coverage
    elif cov_cells is not None:
        cov_frac = cell_coverage(cov_cells)
    else:
        cov_frac = coverage(directions) if directions is not None else math.nan
    if math.isfinite(cov_frac) and cov_frac < 0.25:
        warnings.append(warning('low_coverage', percent=100 * cov_frac))
    n_rejected = d.n_samples - n_acc
    if n_rejected > 0.1 * d.n_samples:
        warnings.append(warning('many_rejected', rejected=n_rejected, total=d.n_samples))
    return CalibrationResult(
        success=bool(est.success), status=int(est.status), message=est.message,
        model=est.model, method=ctx.method, parameter_names=list(names),
        parameters=np.asarray(est.params, float),
        parameter_units=parameter_units(names, d.is_counts), covariance=est.cov,
        std=np.asarray(est.std, float), crlb_std=np.asarray(est.crlb, float),
        matrix=np.asarray(matrix, float), offset=np.asarray(est.offset, float),
        residual_rms=residual_rms, sigma_eq2=sig2, noise_floor=floor, n_samples=d.n_samples,
        n_rejected=n_rejected, iterations=int(est.iterations), converged=bool(est.converged),
        condition_number=float(est.condition), unobservable=list(est.unobservable),
        coverage=cov_frac, warnings=[w.text for w in warnings],
        warning_codes=[w.code for w in warnings],
        reference_temperature_sensor=ctx.tref_sensor,
        reference_temperature_electronics=ctx.tref_electronics,
        reference_time=ctx.tref_time, frame_id=d.frame_id, units=d.units,
        data_hash=d.digest() if ctx.digest is None else ctx.digest(d), noise_std=float(sigma_raw),
        field=ctx.field_value if ctx.field is not None else None, n_dropped=d.n_dropped,
        evaluations=int(est.evaluations), source_units=d.source_units,
        time_span=d.span('time'), temperature_sensor_span=d.span('temperature_sensor'),
        temperature_electronics_span=d.span('temperature_electronics'),
        reference_frame_id=d.reference_frame_id)
