"""``fit``: the estimators (vector, scalar, thin-shell bisection, Ørsted) and the CRLB.

Noise model: every raw component of sample i carries independent Gaussian noise of standard
deviation ``sigma_i`` (raw units): ``noise_std`` if given, else ``raw_std[i]`` if the data
have it, else one level estimated from the residuals.

vector (linear12)
    The forward model ``raw = A ref + c`` is linear in (A, c), and with the noise on the raw
    reading its weighted least squares is the exact maximum-likelihood estimate: one 4x4
    system per raw axis, solved in closed form (robust: Huber IRLS per component). Then
    ``M = A^-1``, ``b = c``; the covariance follows by the Jacobian of the inversion,
    ``d vec(M) = -(M kron M^T) d vec(A)`` (row-major).

scalar (linear12)
    Gauss-Newton on ``r_i = |M (raw_i - b)| - F_i`` weighted by ``1 / (sigma_i |M^T u_i|)^2``
    (the modulus measurement model: the noise of |M x| is ``sigma |M^T u|`` with u the unit
    calibrated direction), started from a linear least-squares quadric (ellipsoid) fit. The
    modulus cannot see a rotation of M, so M is parametrized upper triangular with a
    positive diagonal (the QR gauge); the three rotations are reported as unobservable.

orsted (scalar with an Ørsted model, or method ``orsted``)
    The linearized robust least squares of seed eq. 9-11 (see :mod:`.solver` for the sign of
    the prior term) on ``|B_CSC| - F``; with reference vectors and method ``vector`` the same
    iteration runs on the forward residual ``S P ref + b - E``. Temperature and time terms the
    data cannot determine (normalized Fisher information, :mod:`.observability`) are dropped
    and named.

thin_shell_bisection
    The seed's F'SATI interval halving, see :mod:`.thin_shell`.
"""

from __future__ import annotations

import dataclasses
import math
import warnings as _warnings
from typing import Any, Mapping, Optional

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from . import observability as obs
from . import screening
from .data import CalibrationData
from .errors import InputDataError
from .models import (
    full_linear_scalar_jacobian, is_orsted, LINEAR12_NAMES, linear_from_parameters,
    linear_parameters, METHODS, MODELS, ORSTED_NAMES, ORSTED_STATIC, ORSTED_VARIABLE,
    orsted_calibrate, orsted_from_forward, orsted_from_matrix, orsted_full, orsted_matrix,
    orsted_scalar_residual, orsted_vector_residual, OrstedInputs, parameter_units,
    SCALAR_LINEAR_NAMES, scalar_linear_residual, UPPER_INDEX, vector_forward_jacobian)
from .models import BlockScalarJacobian
from .result import CalibrationResult
from .robust import (
    balance_weights, coverage, huber_weights, REJECT_K, rejection_cut, robust_scale)
from .solver import (
    pinv_scaled, robust_gauss_newton, STATUS_CONVERGED, STATUS_MAX_ITERATIONS,
    STATUS_SINGULAR)
from .thin_shell import parse_intervals, sigma_eq2, thin_shell_bisection
from .units import parse_field

#: Status of a fit refused because the data do not determine the parameters.
STATUS_UNDETERMINED = -3
#: Times the inliers of a robust fit's plain refit are re-judged at most.
_REJUDGE_MAX = 3

_VARIABLE_LABEL = {'temperature_sensor': 'sensor temperature',
                   'temperature_electronics': 'electronics temperature', 'time': 'time'}


@dataclasses.dataclass
class _Context:
    data: CalibrationData
    model: str
    method: str
    robust: bool
    field: Optional[NDArray[np.float64]]
    field_value: float
    noise_std: Optional[float]
    prior: dict[str, tuple[float, float]]
    rcond: float
    max_iterations: int
    tolerance: float
    tref_sensor: float
    tref_electronics: float
    tref_time: Optional[float]
    intervals: Any
    warnings: list[str]
    #: Per-sample std of the scalar reference in raw units, when it adds to ``raw_std``.
    reference_raw_std: Optional[NDArray[np.float64]] = None
    #: True when the modulus is the constant ``field`` argument, not per-sample references.
    field_given: bool = False

    @property
    def rel(self) -> NDArray[np.float64]:
        """Per-sample residual noise std up to the common level (``raw_std`` or ones).

        With ``raw_std`` and a scalar reference of known std, both noises: the reference's
        enters a modulus residual with gain 1, the raw noise with a gain near 1.
        """
        d = self.data
        if d.raw_std is None:
            return np.ones(d.n_samples)
        if self.reference_raw_std is None:
            return d.raw_std
        return np.sqrt(d.raw_std ** 2 + self.reference_raw_std ** 2)

    @property
    def rounding_floor(self) -> float:
        """The lowest noise level the fit believes, in the units of ``raw / rel``.

        1e-12 of the raw readings' size: double precision resolves them to about 1e-16, so
        the residuals of exact data are rounding, while no magnetometer comes near 1e-12 (a
        fluxgate's 10 pT in 50 uT is 2e-7).
        """
        d = self.data
        size = float(np.median(np.linalg.norm(d.raw, axis=1)))
        if d.raw_std is None:
            return 1e-12 * size                  # rel is all ones: its median is exactly 1
        return 1e-12 * float(size / np.median(self.rel))

    @property
    def absolute_noise(self) -> Optional[float]:
        """The common noise level when it is known (raw_std counts as known with level 1)."""
        if self.noise_std is not None:
            return self.noise_std
        return 1.0 if self.data.raw_std is not None else None


def default_parameter_names(model: str, method: str) -> tuple[str, ...]:
    """Return the parameter names a method estimates for a model (before any dropping)."""
    if is_orsted(model):
        return MODELS[model]
    if method == 'scalar':
        return SCALAR_LINEAR_NAMES
    return LINEAR12_NAMES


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
    ctx = _prepare(data, model, method, robust, field, noise_std, prior, intervals,
                   reference_temperature_sensor, reference_temperature_electronics,
                   reference_time, rcond, max_iterations, tolerance)
    return _screened(ctx)


def resolve_model_method(model: str, method: str, has_vector: bool) -> tuple[str, str]:
    """Return the (model, method) a request fits: one resolution for fit() and the CRLB.

    ``orsted`` is the Ørsted estimator, the scalar fit of an Ørsted model (``orsted`` when
    the model is linear12); ``auto`` is vector with reference vectors, else scalar.
    """
    if method == 'orsted':
        model = 'orsted' if model == 'linear12' else model
        method = 'scalar'
    if method == 'auto':
        method = 'vector' if has_vector else 'scalar'
    return model, method


def _dispatch(ctx: _Context) -> CalibrationResult:
    if ctx.method == 'thin_shell_bisection':
        return _fit_thin_shell(ctx)
    if is_orsted(ctx.model):
        return _fit_orsted(ctx, vector=ctx.method == 'vector')
    if ctx.method == 'vector':
        return _fit_vector_linear(ctx)
    return _fit_scalar_linear(ctx)


def _screened(ctx: _Context) -> CalibrationResult:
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
    noise_t = first.noise_std * gain * ctx.rel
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
        reference_raw_std=(None if ctx.reference_raw_std is None
                           else ctx.reference_raw_std[keep]),
        warnings=ctx.warnings + found.warnings()))


# --------------------------------------------------------------------------------------------
# input checks

def _check_arguments(data, model: str, method: str) -> None:
    """Refuse arguments of the wrong kind with an error naming the argument."""
    if not isinstance(data, CalibrationData):
        raise InputDataError(f'data must be a CalibrationData, got {type(data).__name__}')
    if model not in MODELS:
        raise InputDataError(f'model must be one of {", ".join(MODELS)}, got {model!r}')
    if method not in METHODS:
        raise InputDataError(f'method must be one of {", ".join(METHODS)}, got {method!r}')


def _prepare(data, model, method, robust, field, noise_std, prior, intervals, tref_s, tref_a,
             tref_t, rcond, max_iterations, tolerance) -> _Context:
    _check_arguments(data, model, method)
    has_vector = data.reference_vector is not None
    model, method = resolve_model_method(model, method, has_vector)
    if method == 'thin_shell_bisection' and is_orsted(model):
        raise InputDataError('method thin_shell_bisection fits the linear12 model only')
    if method == 'vector' and not has_vector:
        raise InputDataError("method 'vector' needs reference vectors "
                             '(reference_vector, or ref_x,ref_y,ref_z columns)')
    if noise_std is not None:
        noise_std = float(noise_std)
        if not (math.isfinite(noise_std) and noise_std > 0.0):
            raise InputDataError(f'noise_std must be positive and finite, got {noise_std}')
    warnings: list[str] = []
    _sanity_check(data)
    n = data.n_samples
    field_arr: Optional[NDArray[np.float64]] = None
    if method != 'vector':
        if field is not None:
            value = parse_field(field) if isinstance(field, str) else float(field)
            if not (math.isfinite(value) and value > 0.0):
                raise InputDataError(f'field must be positive and finite, got {field!r}')
            if data.reference_scalar is not None:
                warnings.append('field overrides the reference_scalar column')
            field_arr = np.full(n, value)
        elif data.reference_scalar is not None:
            field_arr = data.reference_scalar
        elif has_vector:
            field_arr = np.linalg.norm(data.reference_vector, axis=1)
        else:
            raise InputDataError('no reference: give the field modulus (field=, e.g. 50uT) or '
                                 'reference_scalar or reference_vector columns')
        field_value = float(np.median(field_arr))
    else:
        field_value = float(np.median(np.linalg.norm(data.reference_vector, axis=1)))
        if not field_value > 0.0:
            raise InputDataError('reference_vector is zero for most samples')
    if method == 'vector':
        needed = 5 if not is_orsted(model) else (len(ORSTED_STATIC) // 3 + 2)
    elif method == 'thin_shell_bisection':
        needed = 13
    else:
        needed = 10
    if n < needed:
        raise InputDataError(f'too few samples: {n} (method {method} of {model} needs at '
                             f'least {needed})')
    names = default_parameter_names(model, method)
    prior_dict: dict[str, tuple[float, float]] = {}
    if prior:
        if method == 'vector' and not is_orsted(model):
            raise InputDataError('prior: the closed-form vector fit of linear12 takes no '
                                 'priors (use the scalar or orsted estimators)')
        for name, spec in prior.items():
            if name not in names:
                raise InputDataError(f'prior: {name!r} is not a parameter of {model} '
                                     f'({method}); use {", ".join(names)}')
            try:
                value, std = (float(v) for v in spec)
            except (TypeError, ValueError):
                raise InputDataError(f'prior: {name!r} must be (value, std)') from None
            if not (math.isfinite(value) and math.isfinite(std) and std > 0.0):
                raise InputDataError(f'prior: {name!r} needs a finite value and std > 0')
            prior_dict[name] = (value, std)
    if data.time is not None and tref_t is None:
        tref_t = float(data.time[0])
    _units_check(data, field_value, warnings)
    reference_raw_std = None
    if (method != 'vector' and field is None and data.raw_std is not None
            and data.reference_scalar is not None and data.reference_std is not None):
        # The reference's std in raw units: tesla, or counts by the data's own scale.
        raw_per_tesla = 1.0 if not data.is_counts else float(
            np.median(np.linalg.norm(data.raw - data.raw.mean(axis=0), axis=1)) / field_value)
        reference_raw_std = data.reference_std * raw_per_tesla
    return _Context(data=data, model=model, method=method, robust=bool(robust),
                    field=field_arr, field_value=field_value, noise_std=noise_std,
                    prior=prior_dict, rcond=float(rcond), max_iterations=int(max_iterations),
                    tolerance=float(tolerance), tref_sensor=float(tref_s),
                    tref_electronics=float(tref_a), tref_time=tref_t, intervals=intervals,
                    warnings=warnings, reference_raw_std=reference_raw_std,
                    field_given=field is not None)


#: An axis whose spread is below this fraction of the largest axis spread is stuck.
STUCK_FRACTION = 1e-6
#: This many samples (or this fraction of them) at exactly an axis's extreme is saturation.
SATURATED_MIN, SATURATED_FRACTION = 3, 0.02


def _sanity_check(data: CalibrationData) -> None:
    """Refuse raw data with a stuck (constant) axis or readings clipped at the sensor's range."""
    raw = data.raw
    n = data.n_samples
    spread = np.ptp(raw, axis=0)
    # Without reference vectors that vary on every axis, a constant axis may be a planar
    # rotation: the fit then reports the axis unobservable.
    ref = data.reference_vector
    ref_spread = np.ptp(ref, axis=0) if ref is not None and n >= 3 else np.zeros(3)
    if n >= 3 and spread.max() > 0.0 and ref_spread.min() > 0.1 * ref_spread.max():
        for axis, name in enumerate('xyz'):
            if spread[axis] <= STUCK_FRACTION * spread.max():
                raise InputDataError(
                    f'axis {name} of the raw readings is stuck at {raw[0, axis]:.6g} (constant '
                    f'over all {n} samples while the others vary): a dead or disconnected '
                    'sensor axis cannot be calibrated')
    limit = max(SATURATED_MIN, int(np.ceil(SATURATED_FRACTION * n)))
    for axis, name in enumerate('xyz'):
        extremes = ((raw[:, axis].max(), 'largest'), (raw[:, axis].min(), 'smallest'))
        for extreme, which in extremes:
            count = int(np.count_nonzero(raw[:, axis] == extreme))
            if count >= limit and spread[axis] > 0.0:
                raise InputDataError(
                    f'{count} of {n} samples of axis {name} sit at exactly {extreme:.6g}, the '
                    f'{which} reading: saturated at the sensor range? Calibrate in a field '
                    'within the range, or leave those samples out')


def _units_check(data: CalibrationData, field: float, warnings: list[str]) -> None:
    """Warn when tesla readings look like microtesla, nanotesla or gauss."""
    if data.units != 'T':
        return
    sample = data.raw[::max(1, data.n_samples // 10000)]
    median = float(np.median(np.sqrt(np.einsum('ij,ij->i', sample, sample))))
    for low, high, unit in ((5.0, 1e3, 'uT'), (0.02, 5.0, 'G'), (2e3, 1e6, 'nT')):
        if low <= median < high:
            warnings.append(f'median |raw| = {median:.3g} read as tesla looks like {unit} '
                            f'(the expected field is {field:.3g} T): check the units '
                            f'(e.g. --units {unit})')
            return


# --------------------------------------------------------------------------------------------
# shared result assembly

def _nan_result(ctx: _Context, names, status: int, message: str, unobservable: list[str],
                iterations: int = 0, condition: float = math.inf,
                evaluations: int = 0) -> CalibrationResult:
    p = len(names)
    nan = np.full(p, math.nan)
    directions = ctx.data.reference_vector if ctx.data.reference_vector is not None else None
    return _assemble(ctx, success=False, status=status, message=message, model=ctx.model,
                     names=list(names), params=nan, cov=None, std=nan, crlb=nan,
                     matrix=np.full((3, 3), math.nan), offset=np.full(3, math.nan),
                     accepted=np.ones(ctx.data.n_samples, dtype=bool), calibrated=None,
                     directions=directions, vector=False, sigma_raw=math.nan,
                     gain=None, iterations=iterations, converged=False,
                     condition=condition, unobservable=unobservable, evaluations=evaluations)


def _assemble(ctx: _Context, *, success, status, message, model, names, params, cov, std,
              crlb, matrix, offset, accepted, calibrated, directions, vector, sigma_raw,
              gain, iterations, converged, condition, unobservable,
              evaluations=0) -> CalibrationResult:
    d = ctx.data
    n_acc = int(np.count_nonzero(accepted))
    warnings = list(ctx.warnings)
    residual_rms = sig2 = floor = math.nan
    if calibrated is not None:
        all_in = n_acc == d.n_samples
        cal = calibrated if all_in else calibrated[accepted]
        if vector:
            ref = d.reference_vector if all_in else d.reference_vector[accepted]
            residual_rms = float(np.sqrt(np.mean((cal - ref) ** 2)))
            sig2 = sigma_eq2(cal, np.sqrt(np.einsum('ij,ij->i', ref, ref)))
        else:
            f = ctx.field if all_in else ctx.field[accepted]
            c0, c1, c2 = cal[:, 0], cal[:, 1], cal[:, 2]
            modulus2 = c0 * c0 + c1 * c1 + c2 * c2
            residual_rms = float(np.sqrt(np.mean((np.sqrt(modulus2) - f) ** 2)))
            e = modulus2 - f * f
            sig2 = float(np.sqrt(np.dot(e, e) / max(n_acc - 1, 1)))
        if directions is None:
            directions = calibrated
    rel = ctx.rel[accepted] if d.raw_std is not None else np.ones(1)
    if math.isfinite(sigma_raw) and calibrated is not None:
        if vector:
            gain2 = np.trace(np.asarray(matrix) @ np.asarray(matrix).T) / 3.0
            sigma_t = sigma_raw * math.sqrt(float(np.mean(rel ** 2)) * gain2)
            floor = sigma_t * math.sqrt(max(1.0 - len(names) / (3.0 * n_acc), 0.0))
        else:
            gain_acc = gain[accepted] * (ctx.rel[accepted] if d.raw_std is not None else 1.0)
            sigma_t = sigma_raw * math.sqrt(float(np.mean(gain_acc ** 2)))
            floor = sigma_t * math.sqrt(max(1.0 - len(names) / n_acc, 0.0))
    cov_frac = coverage(directions) if directions is not None else math.nan
    if math.isfinite(cov_frac) and cov_frac < 0.25:
        warnings.append(f'field directions cover only {100 * cov_frac:.0f} % of the sphere')
    n_rejected = d.n_samples - n_acc
    if n_rejected > 0.1 * d.n_samples:
        warnings.append(f'{n_rejected} of {d.n_samples} samples rejected as outliers')
    return CalibrationResult(
        success=bool(success), status=int(status), message=message, model=model,
        method=ctx.method, parameter_names=list(names), parameters=np.asarray(params, float),
        parameter_units=parameter_units(names, d.is_counts), covariance=cov,
        std=np.asarray(std, float), crlb_std=np.asarray(crlb, float),
        matrix=np.asarray(matrix, float), offset=np.asarray(offset, float),
        residual_rms=residual_rms, sigma_eq2=sig2, noise_floor=floor, n_samples=d.n_samples,
        n_rejected=n_rejected, iterations=int(iterations), converged=bool(converged),
        condition_number=float(condition), unobservable=list(unobservable),
        coverage=cov_frac, warnings=warnings,
        reference_temperature_sensor=ctx.tref_sensor,
        reference_temperature_electronics=ctx.tref_electronics,
        reference_time=ctx.tref_time, frame_id=d.frame_id, units=d.units,
        data_hash=d.digest(), noise_std=float(sigma_raw),
        field=ctx.field_value if ctx.field is not None else None, n_dropped=d.n_dropped,
        evaluations=int(evaluations), source_units=d.source_units,
        time_span=d.span('time'), temperature_sensor_span=d.span('temperature_sensor'),
        temperature_electronics_span=d.span('temperature_electronics'),
        reference_frame_id=d.reference_frame_id)


def _std(cov: Optional[NDArray[np.float64]], p: int) -> NDArray[np.float64]:
    if cov is None:
        return np.full(p, math.nan)
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def _undetermined_message(names: list[str], directions) -> str:
    text = 'cannot determine ' + ', '.join(names)
    if directions is not None:
        geometry = obs.describe_geometry(directions)
        if geometry:
            text += f' ({geometry})'
    return text


# --------------------------------------------------------------------------------------------
# vector, linear12

def _wls_axes(design, raw, weights):
    """Solve the weighted least squares of each raw axis; weights (N, 3). Return theta, H.

    theta (4, 3) holds (A^T; c), H (3, 4, 4) the normal matrix of each axis.
    """
    xw = design[None, :, :] * weights.T[:, :, None]
    hess = np.matmul(xw.transpose(0, 2, 1), design)
    rhs = np.einsum('jni,nj->ji', xw, raw)
    theta = np.linalg.solve(hess, rhs[:, :, None])[:, :, 0].T
    return theta, hess


def _fit_vector_linear(ctx: _Context) -> CalibrationResult:
    d = ctx.data
    ref, raw = d.reference_vector, d.raw
    rel = ctx.rel
    w0 = 1.0 / rel ** 2
    undetermined, condition = obs.vector_design_analysis(ref, w0, ctx.field_value, ctx.rcond)
    if undetermined:
        return _nan_result(ctx, LINEAR12_NAMES, STATUS_UNDETERMINED,
                           _undetermined_message(undetermined, ref), undetermined,
                           condition=condition)
    design = np.concatenate([ref, np.ones((d.n_samples, 1))], axis=1)
    weights = np.ones((d.n_samples, 3))
    try:
        theta, hess = _wls_axes(design, raw, w0[:, None] * weights)
    except (np.linalg.LinAlgError, ValueError):
        return _nan_result(ctx, LINEAR12_NAMES, STATUS_SINGULAR,
                           'normal equations are singular', [], condition=condition)
    iterations = 1
    status, message = STATUS_CONVERGED, 'converged (closed form)'
    clean = True
    if ctx.robust:
        rounding = ctx.rounding_floor
        cut = rejection_cut(3 * d.n_samples)
        # The robust start takes the leverage of a large reference down to a typical one's,
        # min(1, (F / |ref|)^2): a reference commanded ten times too large would otherwise
        # pull the least squares onto itself and mask its own residual (a small one has
        # little leverage, and up-weighting it would let a wrong one lead).
        modulus = np.linalg.norm(ref, axis=1)
        level = np.minimum(1.0, (ctx.field_value / np.maximum(modulus, 1e-300)) ** 2)
        try:
            theta_start, _ = _wls_axes(design, raw, (w0 * level)[:, None] * weights)
        except (np.linalg.LinAlgError, ValueError):
            theta_start = theta
        # clean data cost nothing: the plain fit stands when every residual of the robust
        # start and of the plain fit is inside the cut
        for candidate in (theta_start, theta):
            z = (design @ candidate - raw) / rel[:, None]
            clean = clean and bool(np.all(np.abs(z) <= cut * _axis_scales(z, rounding)))
        if not clean:
            theta = theta_start
    if not clean:
        # Huber IRLS finds the outliers (at most half the iterations); then the inliers are
        # refit plainly (0/1 weights), re-judged on that fit's own noise until they settle.
        status, message = STATUS_MAX_ITERATIONS, 'robust iteration did not settle'
        # Each raw axis is its own regression, and a wrong reference may pull one axis only:
        # residuals are judged per axis, on that axis's own robust scale.
        for iterations in range(2, max(ctx.max_iterations // 2, 1) + 2):
            z = (design @ theta - raw) / rel[:, None]
            scale = _axis_scales(z, rounding)
            new_weights = huber_weights(z / scale, 1.0)
            if np.array_equal(new_weights, weights):
                break
            old = theta
            try:
                theta, hess = _wls_axes(design, raw, w0[:, None] * new_weights)
            except (np.linalg.LinAlgError, ValueError):
                break                      # too few samples left: the inliers decide
            weights = new_weights
            spread = scale * np.sqrt(np.diagonal(np.linalg.inv(hess), axis1=1, axis2=2).T)
            if np.all(np.abs(theta - old) <= ctx.tolerance * spread):
                break
        z = (design @ theta - raw) / rel[:, None]
        weights = (np.abs(z) <= cut * _axis_scales(z, rounding)).astype(float)
        for _ in range(_REJUDGE_MAX + 1):
            iterations += 1
            try:
                theta, hess = _wls_axes(design, raw, w0[:, None] * weights)
            except (np.linalg.LinAlgError, ValueError):
                return _nan_result(ctx, LINEAR12_NAMES, STATUS_SINGULAR,
                                   'normal equations of the inliers are singular', [],
                                   condition=condition)
            z = (design @ theta - raw) / rel[:, None]
            level = np.sqrt(np.sum(weights * z ** 2, axis=0)
                            / np.maximum(np.sum(weights, axis=0) - 4.0, 1.0))
            again = (np.abs(z) <= cut * np.maximum(level, rounding)).astype(float)
            if np.array_equal(again, weights):
                status, message = STATUS_CONVERGED, 'converged'
                break
            weights = again
    accepted_c = weights > 0.0
    accepted = accepted_c.all(axis=1)
    z = (design @ theta - raw) / rel[:, None]
    n_comp = int(np.count_nonzero(accepted_c))
    sigma = float(np.sqrt(np.sum(z[accepted_c] ** 2) / max(n_comp - 12, 1)))
    forward = theta[:3].T
    try:
        matrix = np.linalg.inv(forward)
    except np.linalg.LinAlgError:
        return _nan_result(ctx, LINEAR12_NAMES, STATUS_SINGULAR,
                           'the fitted response matrix is singular', [], iterations=iterations)
    offset = theta[3].copy()
    params = linear_parameters(matrix, offset)
    transform = _inversion_jacobian(matrix)
    cov_ac = np.zeros((12, 12))
    bread = np.linalg.inv(hess)
    if np.all(weights == 1.0):
        blocks = sigma ** 2 * bread
    else:
        meat = np.matmul((design[None, :, :] * (w0[None, :] * weights.T ** 2)[:, :, None])
                         .transpose(0, 2, 1), design)
        blocks = sigma ** 2 * bread @ meat @ bread
    for j in range(3):
        idx = [3 * j, 3 * j + 1, 3 * j + 2, 9 + j]
        cov_ac[np.ix_(idx, idx)] = blocks[j]
    cov = transform @ cov_ac @ transform.T
    noise = ctx.absolute_noise if ctx.absolute_noise is not None else sigma
    if np.all(weights == 1.0) and d.raw_std is None and ctx.absolute_noise is None:
        # Unit weights at the estimated noise: the bound's information matrix is the
        # covariance's inverse (same design, same noise), so the bound is its diagonal.
        crlb = _std(cov, 12)
    else:
        crlb = _vector_linear_crlb(matrix, ref[accepted], (rel * noise)[accepted])
    calibrated = (raw - offset) @ matrix.T
    return _assemble(ctx, success=status == STATUS_CONVERGED, status=status, message=message,
                     model='linear12', names=LINEAR12_NAMES, params=params, cov=cov,
                     std=_std(cov, 12), crlb=crlb, matrix=matrix, offset=offset,
                     accepted=accepted, calibrated=calibrated, directions=ref, vector=True,
                     sigma_raw=noise, gain=None, iterations=iterations,
                     converged=status == STATUS_CONVERGED, condition=condition,
                     unobservable=[])


def _axis_scales(z: NDArray[np.float64], floor: float) -> NDArray[np.float64]:
    """Return the robust scale of each column of ``z`` (N, 3), at least ``floor``."""
    return np.array([max(robust_scale(z[:, j]), floor) for j in range(z.shape[1])])


def _inversion_jacobian(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """Jacobian of (vec M, b) w.r.t. (vec A, c) for M = A^-1 (row-major vec)."""
    transform = np.eye(12)
    transform[:9, :9] = -np.kron(matrix, matrix.T)
    return transform


def _vector_linear_crlb(matrix, reference, noise) -> NDArray[np.float64]:
    design = np.concatenate([reference, np.ones((reference.shape[0], 1))], axis=1)
    info = (design / noise[:, None] ** 2).T @ design
    try:
        inv = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        inv = None
    if inv is None:
        return np.full(12, math.inf)
    cov_ac = np.zeros((12, 12))
    for j in range(3):
        idx = [3 * j, 3 * j + 1, 3 * j + 2, 9 + j]
        cov_ac[np.ix_(idx, idx)] = inv
    transform = _inversion_jacobian(matrix)
    return np.sqrt(np.diag(transform @ cov_ac @ transform.T))


# --------------------------------------------------------------------------------------------
# scalar, linear12

#: Samples per block of the quadric fit's normal equations.
_QUADRIC_BLOCK = 8192


def ellipsoid_start(raw: NDArray[np.float64], field: NDArray[np.float64],
                    weights: Optional[NDArray[np.float64]] = None):
    """Return (M upper triangular, b) of a linear least-squares quadric fit, or None.

    On centred, scaled data fits ``x^T Q x + 2 g^T x = F^2`` (9 unknowns, linear; with a
    constant term h added when F varies by more than 1 %), then ``b = -Q^-1 g``, rescales Q
    so that the quadric ``(x - b)^T Q (x - b)`` is F^2 at the data, and takes the Cholesky
    factor ``Q = M^T M``. None when Q is not positive definite. The normal equations are
    accumulated in blocks of samples, so memory stays a small multiple of the input.
    """
    n = raw.shape[0]
    centre = raw.mean(axis=0)
    field = np.broadcast_to(np.asarray(field, dtype=float), (n,))
    f0 = float(np.mean(field))
    w_all = None if weights is None else np.broadcast_to(weights, (n,))
    varying = float(np.std(field)) > 1e-2 * f0
    k = 10 if varying else 9
    gram = np.zeros((k, k))
    rhs = np.zeros(k)
    blocks = range(0, n, _QUADRIC_BLOCK)
    sum_sq = 0.0
    for lo in blocks:
        d = raw[lo:lo + _QUADRIC_BLOCK] - centre
        sum_sq += float(np.einsum('ij,ij->', d, d))
    scale = float(np.sqrt(sum_sq / n))
    if not (scale > 0.0 and f0 > 0.0):
        return None
    sum_w = 0.0
    sum_wf2 = 0.0
    design = np.empty((k, min(n, _QUADRIC_BLOCK)))
    for lo in blocks:
        # one block of centred, scaled samples as contiguous (3, B) rows, in the CPU cache
        x = np.ascontiguousarray(((raw[lo:lo + _QUADRIC_BLOCK] - centre) / scale).T)
        b = x.shape[1]
        f2 = (field[lo:lo + _QUADRIC_BLOCK] / f0) ** 2
        dsg = design[:, :b]
        np.multiply(x[0], x[0], out=dsg[0])
        np.multiply(x[1], x[1], out=dsg[1])
        np.multiply(x[2], x[2], out=dsg[2])
        np.multiply(x[0], x[1], out=dsg[3])
        np.multiply(x[0], x[2], out=dsg[4])
        np.multiply(x[1], x[2], out=dsg[5])
        dsg[3:6] *= 2.0
        np.multiply(x, 2.0, out=dsg[6:9])
        if varying:
            dsg[9] = 1.0
        if w_all is None:
            gram += dsg @ dsg.T
            rhs += dsg @ f2
            sum_w += float(b)
            sum_wf2 += float(np.sum(f2))
        else:
            w = w_all[lo:lo + _QUADRIC_BLOCK]
            dw = dsg * w
            gram += dw @ dsg.T
            rhs += dw @ f2
            sum_w += float(np.sum(w))
            sum_wf2 += float(np.dot(w, f2))
    # one warnings context for both solves (entering one costs as much as a 3x3 solve)
    with _warnings.catch_warnings():
        _warnings.simplefilter('ignore', linalg.LinAlgWarning)
        try:
            coef = linalg.solve(gram, rhs, assume_a='sym', check_finite=False)
        except (linalg.LinAlgError, ValueError):
            return None
        if not np.all(np.isfinite(coef)):
            return None
        q = np.array([[coef[0], coef[3], coef[4]], [coef[3], coef[1], coef[5]],
                      [coef[4], coef[5], coef[2]]])
        try:
            centre_n = -linalg.solve(q, coef[6:9])
        except (linalg.LinAlgError, ValueError):
            return None
    mean_f2 = sum_wf2 / sum_w
    level = mean_f2 + centre_n @ q @ centre_n - (coef[9] if varying else 0.0)
    if not level > 0.0:
        return None
    try:
        upper = linalg.cholesky(q * (mean_f2 / level), lower=False)
    except linalg.LinAlgError:
        return None
    return upper * (f0 / scale), centre + scale * centre_n


def robust_ellipsoid_start(raw: NDArray[np.float64], field: NDArray[np.float64],
                           weights: Optional[NDArray[np.float64]], start):
    """Return (start or None, kept): an ellipsoid start a few wrong moduli cannot spoil.

    The quadric fit is linear in F^2, so one sample whose reference says 500 uT among 50 uT
    ones can leave it not positive definite or far off. Without a start, the median modulus
    stands in for every reference (also when that start is much tighter than the plain one:
    wrong moduli pull the quadric's scale to a compromise); then samples whose relative
    modulus residual is beyond ``REJECT_K`` robust scales are left out of the start and it
    is fit again (at most three times). On clean data nothing is beyond and the start is the
    plain one. ``kept`` marks the samples the start was fit on.
    """
    field = np.broadcast_to(np.asarray(field, dtype=float), (raw.shape[0],))

    def spread(candidate):
        e = np.linalg.norm((raw - candidate[1]) @ candidate[0].T, axis=1) / field - 1.0
        return robust_scale(e)

    if np.ptp(field) > 0.0:
        # wrong moduli pull the plain quadric's scale to a compromise of both groups
        median = ellipsoid_start(raw, float(np.median(field)), weights)
        if start is None or (median is not None and spread(median) < 0.5 * spread(start)):
            start = median
    keep = np.ones(raw.shape[0], dtype=bool)
    for _ in range(_REJUDGE_MAX):
        if start is None:
            return None, keep
        e = np.linalg.norm((raw - start[1]) @ start[0].T, axis=1) / field - 1.0
        out = np.abs(e) > REJECT_K * max(robust_scale(e[keep]), 1e-12)
        if np.array_equal(~out, keep) or np.count_nonzero(~out) < 10:
            break
        keep = ~out
        again = ellipsoid_start(raw[keep], field[keep],
                                None if weights is None else weights[keep])
        if again is None:
            break
        start = again
    return start, keep


def _rough_start(raw, field_value):
    top, bottom = raw.max(axis=0), raw.min(axis=0)
    half = (top - bottom) / 2.0
    half = np.maximum(half, 1e-3 * max(float(half.max()), 1e-300))
    return np.diag(field_value / half), (top + bottom) / 2.0


def _linear_scales(matrix, field_value, index=None):
    s_m = float(np.sqrt(np.sum(matrix ** 2) / 3.0))
    scales = np.concatenate([np.full(9, s_m), np.full(3, field_value / s_m)])
    return scales if index is None else scales[list(index)]


def _scalar_index():
    return list(UPPER_INDEX) + [9, 10, 11]


#: Largest N for which the scalar fit stores its (9, N) Jacobian (beyond: block operator).
_STORED_JACOBIAN_MAX = 32768


def _fit_scalar_linear(ctx: _Context) -> CalibrationResult:
    d = ctx.data
    raw, field, rel = d.raw, ctx.field, ctx.rel
    raw_t = np.ascontiguousarray(raw.T)
    names = SCALAR_LINEAR_NAMES
    base = None
    weights0 = None if d.raw_std is None else 1.0 / rel ** 2
    start = ellipsoid_start(raw, field, weights0)
    if ctx.robust:
        start, kept = robust_ellipsoid_start(raw, field, weights0, start)
    if start is not None and ctx.robust:
        balance = balance_weights(_rows_calibrated(raw_t, *start).T)
        if np.any(balance < 1.0):
            start = ellipsoid_start(raw, field, balance * kept * (1.0 if weights0 is None
                                                                  else weights0)) or start
            base = balance_weights(_rows_calibrated(raw_t, *start).T)
        balance = None
    if start is None:
        matrix0, offset0 = _rough_start(raw, ctx.field_value)
    else:
        matrix0, offset0 = start
    index = _scalar_index()
    m0 = linear_parameters(matrix0, offset0, names)
    scales = _linear_scales(matrix0, ctx.field_value, index)
    rotations = ['rotation about x', 'rotation about y', 'rotation about z']
    # observability at the start, on at most ~20000 samples (geometry, not precision)
    step = max(1, d.n_samples // 20000)
    _, j0, g0 = scalar_linear_residual(m0, raw_t[:, ::step], field[::step], transposed=True)
    w0 = (1.0 if base is None else base[::step]) / (rel[::step] * g0) ** 2
    fisher = obs.normalized_fisher(j0, np.broadcast_to(w0, g0.shape), scales,
                                   ctx.field_value)
    fisher = fisher + _prior_information(ctx, names, scales)
    _, _, null, condition = obs.eigen_analysis(fisher, ctx.rcond)
    if null.shape[1] or start is None:
        undetermined = obs.name_null_space(
            null, obs.linear12_candidates(matrix0, scales, index)) if null.shape[1] else []
        message = (_undetermined_message(undetermined, raw - offset0) if undetermined else
                   'the ellipsoid fit is not positive definite: the readings do not lie on '
                   'an ellipsoid around the offset')
        return _nan_result(ctx, names, STATUS_UNDETERMINED, message,
                           rotations + undetermined, condition=condition)
    prior_mean, prior_weight = _prior_arrays(ctx, names)
    if d.n_samples > _STORED_JACOBIAN_MAX:
        # large N: the Jacobian is evaluated block by block into the normal equations
        def residual(m, jac):
            r, _, g = scalar_linear_residual(m, raw_t, field, False, transposed=True)
            if not jac:
                return r, None, g
            finite = bool(np.all(np.isfinite(g)) and np.all(np.isfinite(m)))
            return r, BlockScalarJacobian(m, raw_t, field, finite), g
    else:
        buffer = np.empty((9, d.n_samples))

        def residual(m, jac):
            return scalar_linear_residual(m, raw_t, field, jac, transposed=True, out=buffer)
    outcome = robust_gauss_newton(
        residual, m0,
        relative_std=None if d.raw_std is None else rel, noise_std=ctx.absolute_noise,
        base_weights=base, robust=ctx.robust, prior_mean=prior_mean,
        prior_weight=prior_weight, max_iterations=ctx.max_iterations,
        tolerance=ctx.tolerance, noise_floor=ctx.rounding_floor)
    # the Jacobian (9 N numbers, the largest array of the fit) is not needed any more
    residual = None
    outcome.jac = None
    m = outcome.m
    matrix, offset = linear_from_parameters(m, names)
    flip = np.sign(np.diag(matrix))
    flip[flip == 0] = 1.0
    matrix = flip[:, None] * matrix
    m = linear_parameters(matrix, offset, names)
    sign = np.concatenate([[flip[0]] * 3 + [flip[1]] * 2 + [flip[2]], np.ones(3)])
    flip2 = np.outer(sign, sign)
    cov = None if outcome.covariance is None else outcome.covariance * flip2
    accepted = outcome.weights > 0.0
    fisher_unit = outcome.fisher_unit * flip2
    scales = _linear_scales(matrix, ctx.field_value, index)
    unit_sum = float(np.sum(accepted / (rel * outcome.gain) ** 2))
    fisher = (fisher_unit * np.outer(scales, scales) / ctx.field_value ** 2 / unit_sum
              + _prior_information(ctx, names, scales))
    _, _, null, condition = obs.eigen_analysis(fisher, ctx.rcond)
    undetermined = obs.name_null_space(
        null, obs.linear12_candidates(matrix, scales, index)) if null.shape[1] else []
    noise = ctx.absolute_noise if ctx.absolute_noise is not None else outcome.sigma
    if (cov is not None and prior_weight is None and base is None and ctx.absolute_noise is None
            and np.all(outcome.weights == 1.0)):
        # Unit weights at the estimated noise: the sandwich collapses to the inverse of the
        # Fisher information the bound inverts, so the bound is the covariance's diagonal.
        crlb = _std(cov, 9)
    else:
        crlb = _crlb_from_info(fisher_unit / noise ** 2, prior_weight)
    calibrated = _rows_calibrated(raw_t, matrix, offset).T
    raw_t = None                           # the transposed copy of raw is not needed any more
    success = outcome.converged and not undetermined
    message = outcome.message if not undetermined else _undetermined_message(
        undetermined, calibrated)
    if success:
        message += '; M upper triangular (rotation not observable from the modulus)'
    return _assemble(ctx, success=success, status=(outcome.status if not undetermined
                                                   else STATUS_UNDETERMINED),
                     message=message, model='linear12', names=names, params=m, cov=cov,
                     std=_std(cov, 9), crlb=crlb, matrix=matrix, offset=offset,
                     accepted=accepted, calibrated=calibrated,
                     directions=d.reference_vector, vector=False, sigma_raw=noise,
                     gain=outcome.gain, iterations=outcome.iterations,
                     converged=outcome.converged, condition=condition,
                     unobservable=rotations + undetermined)


def _rows_calibrated(raw_t, matrix, offset) -> NDArray[np.float64]:
    """Return M (raw - b) as a (3, N) array from raw as (3, N) rows (fast for large N).

    In blocks of columns beyond :data:`_QUADRIC_BLOCK` samples (each column is its own
    3-term product, so the blocking does not change the values).
    """
    n = raw_t.shape[1]
    if n <= _QUADRIC_BLOCK:
        return matrix @ (raw_t - offset[:, None])
    out = np.empty((3, n))
    for lo in range(0, n, _QUADRIC_BLOCK):
        np.matmul(matrix, raw_t[:, lo:lo + _QUADRIC_BLOCK] - offset[:, None],
                  out=out[:, lo:lo + _QUADRIC_BLOCK])
    return out


def _crlb_from_info(info, prior_weight=None) -> NDArray[np.float64]:
    if prior_weight is not None:
        info = info + np.diag(prior_weight)
    inv = pinv_scaled(info)
    if inv is None:
        return np.full(info.shape[0], math.inf)
    return np.sqrt(np.clip(np.diag(inv), 0.0, None))


def _scalar_crlb(jac, noise, prior_weight=None) -> NDArray[np.float64]:
    info = (jac / noise[:, None] ** 2).T @ jac
    if prior_weight is not None:
        info = info + np.diag(prior_weight)
    inv = pinv_scaled(info)
    if inv is None:
        return np.full(jac.shape[1], math.inf)
    return np.sqrt(np.clip(np.diag(inv), 0.0, None))


def _prior_arrays(ctx: _Context, names):
    if not ctx.prior:
        return None, None
    mean = np.zeros(len(names))
    weight = np.zeros(len(names))
    for i, name in enumerate(names):
        if name in ctx.prior:
            mean[i], std = ctx.prior[name]
            weight[i] = 1.0 / std ** 2
    return mean, weight


def _prior_information(ctx: _Context, names, scales) -> NDArray[np.float64]:
    """Return a unit of normalized information on every parameter that has a prior."""
    return np.diag([1.0 if name in ctx.prior else 0.0 for name in names])


# --------------------------------------------------------------------------------------------
# thin shell

def _fit_thin_shell(ctx: _Context) -> CalibrationResult:
    d = ctx.data
    raw, field = d.raw, ctx.field
    bounds = parse_intervals(ctx.intervals, raw, ctx.field_value)
    outcome = thin_shell_bisection(raw, field, bounds)
    b_mat, a_vec = outcome.matrix, outcome.additive
    try:
        offset = -linalg.solve(b_mat, a_vec)
    except (linalg.LinAlgError, ValueError):
        return _nan_result(ctx, LINEAR12_NAMES, STATUS_SINGULAR,
                           'bisection ended with a singular matrix', [],
                           iterations=outcome.passes, evaluations=outcome.evaluations)
    matrix = b_mat
    params = linear_parameters(matrix, offset)
    jac, gain = full_linear_scalar_jacobian(matrix, offset, raw)
    rel = ctx.rel
    resid = np.linalg.norm((raw - offset) @ matrix.T, axis=1) - field
    z = resid / (gain * rel)
    sigma = float(np.sqrt(np.dot(z, z) / max(d.n_samples - 9, 1))) or 1e-300
    noise = ctx.absolute_noise if ctx.absolute_noise is not None else sigma
    scales = _linear_scales(matrix, ctx.field_value)
    fisher = obs.normalized_fisher(jac, 1.0 / (rel * gain) ** 2, scales, ctx.field_value)
    _, _, null, condition = obs.eigen_analysis(fisher, ctx.rcond)
    unobservable = obs.name_null_space(null, obs.linear12_candidates(matrix, scales))
    info = (jac / (rel * gain * sigma)[:, None] ** 2).T @ jac
    cov = _pinv_gauge(info)
    info_crlb = (jac / (rel * gain * noise)[:, None] ** 2).T @ jac
    crlb = np.sqrt(np.clip(np.diag(_pinv_gauge(info_crlb)), 0.0, None))
    rotations = {'rotation about x', 'rotation about y', 'rotation about z'}
    extra = [u for u in unobservable if u not in rotations]
    success = outcome.stopped and not extra
    if extra:
        message = _undetermined_message(extra, (raw - offset) @ matrix.T)
        status = STATUS_UNDETERMINED
    elif outcome.stopped:
        message = (f'sigma (eq. 2) stopped falling after {outcome.passes} passes '
                   f'({outcome.evaluations} cost evaluations)')
        status = STATUS_CONVERGED
    else:
        message = f'sigma still falling after {outcome.passes} passes'
        walked = [name for name in outcome.moving if name in outcome.at_edge]
        if walked:
            message += (': ' + ', '.join(walked) + ' walked out of their initial intervals '
                        'and were still moving')
        elif outcome.moving:
            message += ': ' + ', '.join(outcome.moving[:3]) + ' were still moving'
        geometry = obs.describe_geometry(d.reference_vector if d.reference_vector is not None
                                         else (raw - offset) @ matrix.T)
        if geometry:
            message += f' ({geometry})'
        status = STATUS_MAX_ITERATIONS
    if outcome.at_edge:
        ctx.warnings.append('bisection ended outside the initial interval of '
                            + ', '.join(outcome.at_edge) + ' (widen the intervals)')
    return _assemble(ctx, success=success, status=status, message=message, model='linear12',
                     names=LINEAR12_NAMES, params=params, cov=cov, std=_std(cov, 12),
                     crlb=crlb, matrix=matrix, offset=offset,
                     accepted=np.ones(d.n_samples, dtype=bool),
                     calibrated=(raw - offset) @ matrix.T, directions=d.reference_vector,
                     vector=False, sigma_raw=noise, gain=gain, iterations=outcome.passes,
                     converged=outcome.stopped, condition=condition,
                     unobservable=sorted(set(unobservable) & rotations) + extra,
                     evaluations=outcome.evaluations)


def _pinv_gauge(info: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pseudo-inverse with Jacobi scaling (the minimum-norm gauge of the rotations)."""
    diag = np.sqrt(np.clip(np.diag(info), 1e-300, None))
    scaled = info / np.outer(diag, diag)
    return linalg.pinvh(scaled, rtol=1e-10) / np.outer(diag, diag)


# --------------------------------------------------------------------------------------------
# orsted

def _orsted_scales(names, m24, field_raw, span_time):
    groups = m24.reshape(8, 3)
    out = []
    for name in names:
        group, _, index = name.partition('_')
        i = int(index) - 1
        s_b, s_s = field_raw, abs(groups[1][i])
        out.append({'b0': s_b, 'S0': s_s, 'u': 1.0, 'bA': s_b / obs.TEMPERATURE_SCALE,
                    'bt': s_b / span_time, 'SA': s_s / obs.TEMPERATURE_SCALE,
                    'SS': s_s / obs.TEMPERATURE_SCALE, 'St': s_s / span_time}[group])
    return np.array(out)


def _fit_orsted(ctx: _Context, vector: bool) -> CalibrationResult:
    d = ctx.data
    raw, rel = d.raw, ctx.rel
    inputs = OrstedInputs.from_columns(d.temperature_electronics, d.temperature_sensor, d.time,
                                       ctx.tref_electronics, ctx.tref_sensor, ctx.tref_time)
    active = list(ORSTED_STATIC)
    absent: dict[str, list[str]] = {}
    for name in MODELS[ctx.model][9:]:
        variable = ORSTED_VARIABLE[name.split('_')[0]]
        if getattr(d, variable) is None:
            absent.setdefault(variable, []).append(name)
        else:
            active.append(name)
    for variable, names_absent in absent.items():
        ctx.warnings.append(f'no {_VARIABLE_LABEL[variable]} in the data: dropped '
                            + ', '.join(names_absent))
    # start: the static model from a linear fit
    if vector:
        design = np.concatenate([d.reference_vector, np.ones((d.n_samples, 1))], axis=1)
        try:
            theta, _ = _wls_axes(design, raw, np.ones((d.n_samples, 3)) / rel[:, None] ** 2)
        except (np.linalg.LinAlgError, ValueError):
            theta = None
        static = None if theta is None else orsted_from_forward(theta[:3].T, theta[3])
        field_raw = float(np.median(np.linalg.norm(d.reference_vector @ theta[:3], axis=1))
                          ) if theta is not None else 1.0
    else:
        start = ellipsoid_start(raw, ctx.field, 1.0 / rel ** 2)
        if ctx.robust:
            start, _ = robust_ellipsoid_start(raw, ctx.field, 1.0 / rel ** 2, start)
        static = None
        if start is not None:
            try:
                static = orsted_from_matrix(*start)
            except (linalg.LinAlgError, ValueError):
                static = None
        field_raw = (ctx.field_value / float(np.sqrt(np.sum(start[0] ** 2) / 3.0))
                     if start is not None else 1.0)
    if static is None or not np.all(np.isfinite(static)):
        directions = d.reference_vector if vector else raw - raw.mean(axis=0)
        geometry = obs.describe_geometry(directions)
        message = ('cannot find a starting static model: the readings do not lie on an '
                   'ellipsoid' + (f' ({geometry})' if geometry else ''))
        return _nan_result(ctx, active, STATUS_UNDETERMINED, message, [])
    m24 = np.concatenate([static, np.zeros(15)])
    span_time = float(np.ptp(d.time)) if d.time is not None else 1.0
    span_time = span_time if span_time > 0.0 else 1.0
    base = np.ones(d.n_samples)
    if ctx.robust and not vector:
        base = balance_weights(orsted_calibrate(m24, raw, inputs))

    def residual(names):
        if vector:
            def fun(m, jac):
                r, j = orsted_vector_residual(m, names, raw, d.reference_vector, inputs, jac)
                return (r.ravel(), None if j is None else j.reshape(-1, len(names)),
                        np.ones(r.size))
        else:
            def fun(m, jac):
                return orsted_scalar_residual(m, names, raw, ctx.field, inputs, jac)
        return fun

    def fisher_of(names, m):
        r, jac, gain = residual(names)(m, True)
        scales = _orsted_scales(names, orsted_full(m, names), field_raw, span_time)
        weights = np.repeat(base / rel ** 2, 3) if vector else base / (rel * gain) ** 2
        reference = field_raw if vector else ctx.field_value
        info = obs.normalized_fisher(jac, weights / np.mean(weights), scales, reference)
        return info + _prior_information(ctx, names, scales), scales

    # drop the terms the data cannot determine, one at a time
    unobservable: list[str] = []
    m_active = orsted_full(m24, ORSTED_NAMES)[[ORSTED_NAMES.index(n) for n in active]]
    info, scales = fisher_of(active, m_active)
    keep = list(range(len(active)))
    condition = math.inf
    while True:
        sub = info[np.ix_(keep, keep)]
        values, vectors, null, condition = obs.eigen_analysis(sub, ctx.rcond)
        if not null.shape[1]:
            break
        vec = vectors[:, 0]
        loads = [(abs(vec[k]), k) for k in range(len(keep))
                 if active[keep[k]] not in ORSTED_STATIC and active[keep[k]] not in ctx.prior]
        if not loads or max(loads)[0] ** 2 < 0.05:
            sub_names = [active[k] for k in keep]
            undetermined = obs.name_null_space(
                null, obs.parameter_candidates(sub_names, scales[keep]))
            geometry_dirs = d.reference_vector if d.reference_vector is not None else None
            if geometry_dirs is None:
                matrix0, offset0 = orsted_matrix(m24)
                geometry_dirs = (raw - offset0) @ matrix0.T
            return _nan_result(ctx, sub_names, STATUS_UNDETERMINED,
                               _undetermined_message(undetermined, geometry_dirs),
                               unobservable + undetermined, condition=condition)
        _, k = max(loads)
        name = active[keep[k]]
        others = [active[keep[j]] for j in np.argsort(-np.abs(vec))
                  if j != k and abs(vec[j]) > 0.3][:2]
        unobservable.append(obs.describe_parameter(name))
        ctx.warnings.append(f'dropped {obs.describe_parameter(name)}: '
                            + _drop_reason(d, name, others))
        keep.pop(k)
    names = [active[k] for k in keep]
    m0 = m_active[keep]
    prior_mean, prior_weight = _prior_arrays(ctx, names)
    outcome = robust_gauss_newton(
        residual(names), m0, relative_std=np.repeat(rel, 3) if vector else rel,
        noise_std=ctx.absolute_noise,
        base_weights=np.repeat(base, 3) if vector else base, robust=ctx.robust,
        prior_mean=prior_mean, prior_weight=prior_weight,
        max_iterations=ctx.max_iterations, tolerance=ctx.tolerance,
        noise_floor=ctx.rounding_floor)
    m = outcome.m
    m_full = orsted_full(m, names)
    matrix, offset = orsted_matrix(m_full)
    weights = outcome.weights.reshape(-1, 3).min(axis=1) if vector else outcome.weights
    accepted = weights > 0.0
    noise = ctx.absolute_noise if ctx.absolute_noise is not None else outcome.sigma
    crlb = _crlb_from_info(outcome.fisher_unit / noise ** 2, prior_weight)
    model = 'orsted9' if len(names) == 9 else 'orsted'
    calibrated = orsted_calibrate(m_full, raw, inputs)
    message = outcome.message
    return _assemble(ctx, success=outcome.converged, status=outcome.status, message=message,
                     model=model, names=names, params=m, cov=outcome.covariance,
                     std=_std(outcome.covariance, len(names)), crlb=crlb, matrix=matrix,
                     offset=offset, accepted=accepted, calibrated=calibrated,
                     directions=d.reference_vector, vector=vector, sigma_raw=noise,
                     gain=None if vector else outcome.gain, iterations=outcome.iterations,
                     converged=outcome.converged, condition=condition,
                     unobservable=unobservable)


def _drop_reason(d: CalibrationData, name: str, others: list[str]) -> str:
    variable = ORSTED_VARIABLE[name.split('_')[0]]
    column = getattr(d, variable)
    label = _VARIABLE_LABEL[variable]
    unit = 's' if variable == 'time' else 'degC'
    std = float(np.std(column))
    if std == 0.0:
        return f'{label} does not vary'
    if variable != 'time' and std < 0.5:
        return f'{label} does not vary enough (std {std:.3g} {unit})'
    if others:
        return f'{label} varies, but not separably from {", ".join(others)}'
    return f'{label} does not vary enough (std {std:.3g} {unit})'


# --------------------------------------------------------------------------------------------
# Cramér-Rao bound

def cramer_rao_bound(data: CalibrationData, model: str, method: str, parameters,
                     noise_std=None, *, parameter_names: Optional[list[str]] = None,
                     field=None, reference_temperature_sensor: float = 20.0,
                     reference_temperature_electronics: float = 20.0,
                     reference_time: Optional[float] = None) -> NDArray[np.float64]:
    """Return the Cramér-Rao standard-deviation bound of each parameter for ``data``.

    ``parameters`` are the true values in the order of the method's parameter names
    (:func:`default_parameter_names`, or ``parameter_names`` for a subset of an Ørsted model).
    ``noise_std`` is the raw noise std per component (float or (N,) array, raw units);
    None uses ``data.raw_std``.

    * vector: Fisher information of ``raw = M^-1 ref + b`` with the noise on raw;
    * scalar / orsted: the modulus measurement model, ``var(f_i) = noise_std^2 |G^T u_i|^2``
      with G the linear map from raw to calibrated field and u_i the unit calibrated
      direction (exact after eliminating the unknown field directions);
    * thin_shell_bisection: the same modulus model for all 12 linear12 parameters, inverted
      in the minimum-norm gauge (rotations are unobservable; their bound is infinite).
    """
    _check_arguments(data, model, method)
    model, method = resolve_model_method(model, method, data.reference_vector is not None)
    names = (list(parameter_names) if parameter_names is not None
             else list(default_parameter_names(model, method)))
    p = np.asarray(parameters, dtype=float)
    if p.shape != (len(names),):
        raise InputDataError(f'parameters must have shape ({len(names)},), got {p.shape}')
    if noise_std is None:
        if data.raw_std is None:
            raise InputDataError('noise_std is required when the data have no raw_std')
        noise = data.raw_std
    else:
        noise = np.broadcast_to(np.asarray(noise_std, dtype=float), (data.n_samples,))
    if method == 'vector' and data.reference_vector is None:
        raise InputDataError("method 'vector' needs reference vectors")
    inputs = OrstedInputs.from_columns(
        data.temperature_electronics, data.temperature_sensor, data.time,
        reference_temperature_electronics, reference_temperature_sensor,
        reference_time if reference_time is not None or data.time is None
        else float(data.time[0]))
    if is_orsted(model):
        if method == 'vector':
            _, jac = orsted_vector_residual(p, names, data.raw, data.reference_vector, inputs)
            return _scalar_crlb(jac.reshape(-1, len(names)), np.repeat(noise, 3))
        f = _field_for_bound(data, field)
        _, jac, gain = orsted_scalar_residual(p, names, data.raw, f, inputs)
        return _scalar_crlb(jac, noise * gain)
    if method == 'vector':
        matrix, _ = linear_from_parameters(p, names)
        jac = vector_forward_jacobian(matrix, data.reference_vector)
        return _scalar_crlb(jac.reshape(-1, 12), np.repeat(noise, 3))
    if method == 'thin_shell_bisection':
        matrix, offset = linear_from_parameters(p, names)
        jac, gain = full_linear_scalar_jacobian(matrix, offset, data.raw)
        info = (jac / (noise * gain)[:, None] ** 2).T @ jac
        return np.sqrt(np.clip(np.diag(_pinv_gauge(info)), 0.0, None))
    f = _field_for_bound(data, field)
    _, jac, gain = scalar_linear_residual(p, data.raw, f)
    return _scalar_crlb(jac, noise * gain)


def _field_for_bound(data: CalibrationData, field):
    if field is not None:
        return parse_field(field) if isinstance(field, str) else float(field)
    if data.reference_scalar is not None:
        return data.reference_scalar
    if data.reference_vector is not None:
        return np.linalg.norm(data.reference_vector, axis=1)
    return 1.0
