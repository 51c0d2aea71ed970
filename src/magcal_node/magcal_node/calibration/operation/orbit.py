"""The in-flight Ørsted calibration: the scalar fit, then the vector fit (numpy, scipy only).

**Scalar** (:func:`fit_orbit_scalar`): the seed's 24-parameter eq. 3-8 model against the
Overhauser modulus ``F``, with linear interference columns: one 3-vector ``c_k`` [T/unit]
per regressor channel ``u_k`` (the magnetorquer currents), subtracted from the raw reading
before the model inverts it::

    r = |P^-1 S^-1 (E - b - sum_k c_k u_k)| - F

``d r / d c_jk = u_k d r / d b_j``: the interference columns are the offset columns scaled
by the channel, which is all the extension the Ørsted residual of :mod:`.models` needs.
Gauss-Newton from the ideal sensor (offsets of hundreds of nT on a 20-50 uT field converge
in a few iterations), covariance ``sigma^2 (J^T J)^-1`` with ``sigma`` the residual rms.

**Vector** (:func:`fit_orbit_vector`): the three angles ``(rx, ry, rz)`` of
``R = Rz(rz) Ry(ry) Rx(rx)`` between the camera frame and the fluxgate's orthonormal
frame, from the scalar-calibrated field ``B_s = P^-1 S^-1 (E - b - C u)`` against the field
model turned into the camera frame by the camera attitude, ``B_s = R R(q)^T B_model``. Its
residual is dominated by what the field model lacks (crustal and external fields), which is
correlated along the orbit: an ordinary least-squares sigma would be several times too
small. So the fit is a frequency-domain (Whittle) generalized least squares: each
component's residual spectrum is estimated (periodogram of the tapered residual, smoothed
over a band proportional to frequency) and every Fourier frequency of the tapered series
weighted by its inverse; the first pass is ordinary least squares, the covariance the
inverse of the last pass's information. (Cross-spectra between the components are left
out.) With the true error spectrum in place of the estimate,
:func:`whittle_information` is the asymptotic Cramér-Rao bound of the angles.

Why scalar first, then vector: the Overhauser is a reference of 0.1 nT where the field
model is one of several nT, so the 24 scalar parameters (and the couplings) come from the
scalar fit alone; a joint fit would let the model error leak into the sensitivities and
offsets. The vector fit then adds only what the modulus cannot see: the rotation.
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..errors import InputDataError
from ..inputs.checks import check_readings, check_value, VALUE_RANGE
from ..models.geometry import rotation_matrix_zyx
from ..models.orsted import ORSTED_NAMES, orsted_calibrate, orsted_scalar_residual, OrstedInputs
from .data import check_quaternions

#: The vector fit's parameters: the magnetometer-to-camera angles [rad].
ANGLE_NAMES = ('rx', 'ry', 'rz')
#: Temperatures [degC] a spacecraft's sensor or electronics can report; beyond: corrupt.
TEMPERATURE_RANGE_C = (-273.15, 1000.0)


@dataclasses.dataclass
class OrbitData:
    """A session's (or window's) readings, all at the fluxgate's stamps.

    ``raw`` (N, 3) [T] sensor frame; ``scalar`` (N,) [T]; ``attitude`` (N, 4) xyzw camera ->
    world; ``field_model`` (N, 3) [T] world frame; ``temperature_*`` (N,) [degC];
    ``regressors`` (N, K) [unit] with ``channels`` their K names; ``time`` (N,) [s].
    """

    time: NDArray[np.float64]
    raw: NDArray[np.float64]
    scalar: NDArray[np.float64]
    attitude: NDArray[np.float64]
    field_model: NDArray[np.float64]
    temperature_sensor: NDArray[np.float64]
    temperature_electronics: NDArray[np.float64]
    regressors: NDArray[np.float64]
    channels: Sequence[str] = ()

    def __post_init__(self) -> None:
        """Check shapes and finiteness (InputDataError naming the column)."""
        n = len(self.time)
        shapes = {'raw': (n, 3), 'scalar': (n,), 'attitude': (n, 4), 'field_model': (n, 3),
                  'temperature_sensor': (n,), 'temperature_electronics': (n,)}
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise InputDataError(f'{name} has shape {value.shape}, expected {shape}')
            if not np.all(np.isfinite(value)):
                raise InputDataError(f'{name} holds NaN or infinite values')
            setattr(self, name, value)
        self.regressors = np.asarray(self.regressors, dtype=float).reshape(n, -1)
        if len(self.channels) != self.regressors.shape[1]:
            raise InputDataError(f'{self.regressors.shape[1]} regressor columns but '
                                 f'{len(self.channels)} channel names')
        if n < 100:
            raise InputDataError(f'{n} readings: an orbit fit needs at least 100')
        if np.any(np.diff(self.time) < 0.0):
            raise InputDataError('reading times are not in increasing order')
        check_readings(np.ascontiguousarray(self.raw.T), 'T')
        if not np.all(self.scalar > 0.0):
            raise InputDataError('scalar (the reference modulus) must be positive: '
                                 f'{int(np.count_nonzero(self.scalar <= 0.0))} of {n} are not')
        check_value(float(self.scalar.max()), 'scalar (the reference modulus)', 'T')
        check_quaternions(self.attitude)
        modulus = np.sqrt(np.einsum('ij,ij->i', self.field_model, self.field_model))
        if not np.all(modulus > 0.0):
            raise InputDataError('field_model is zero for some readings')
        check_value(float(modulus.max()), 'field_model', 'T')
        for name in ('temperature_sensor', 'temperature_electronics'):
            value = getattr(self, name)
            if not np.all((value >= TEMPERATURE_RANGE_C[0]) & (value <= TEMPERATURE_RANGE_C[1])):
                raise InputDataError(f'{name} holds values outside {TEMPERATURE_RANGE_C[0]} to '
                                     f'{TEMPERATURE_RANGE_C[1]:g} degC: a corrupt column?')
        if self.regressors.size and float(np.abs(self.regressors).max()) > VALUE_RANGE[1]:
            raise InputDataError(f'regressors hold values beyond {VALUE_RANGE[1]:.0e}: a corrupt '
                                 'column?')

    def take(self, index) -> 'OrbitData':
        """Return the readings selected by ``index`` (a slice or an index array)."""
        return OrbitData(self.time[index], self.raw[index], self.scalar[index],
                         self.attitude[index], self.field_model[index],
                         self.temperature_sensor[index], self.temperature_electronics[index],
                         self.regressors[index], tuple(self.channels))


def coupling_names(channels: Sequence[str]) -> list[str]:
    """Return the interference parameter names ``c_<channel>_x/y/z`` of ``channels``."""
    return [f'c_{name}_{axis}' for name in channels for axis in 'xyz']


@dataclasses.dataclass
class ScalarFit:
    """The scalar fit: 24 Ørsted parameters, then 3 couplings per channel."""

    names: list[str]
    values: NDArray[np.float64]
    covariance: NDArray[np.float64]
    fisher_unit: NDArray[np.float64]     # J^T J [1/unit^2 per T^-2]
    residual_rms_T: float
    iterations: int
    converged: bool
    reference_time: float
    reference_temperature_C: float

    @property
    def std(self) -> NDArray[np.float64]:
        """Return the 1-sigma of each parameter (its units)."""
        return np.sqrt(np.diag(self.covariance))

    def bound_std(self, noise_T: float) -> NDArray[np.float64]:
        """Return the Cramér-Rao bound of each parameter for a residual noise ``noise_T``."""
        return noise_T * np.sqrt(np.diag(np.linalg.inv(self.fisher_unit)))

    @property
    def m24(self) -> NDArray[np.float64]:
        """Return the 24 Ørsted parameters."""
        return self.values[:24]

    @property
    def coupling(self) -> NDArray[np.float64]:
        """Return the coupling matrix (3, K) [T/unit], column k channel k."""
        return self.values[24:].reshape(-1, 3).T

    def inputs(self, data: OrbitData) -> OrstedInputs:
        """Return the eq. 7 deviations of ``data`` from this fit's reference."""
        ref = self.reference_temperature_C
        return OrstedInputs.from_columns(data.temperature_electronics, data.temperature_sensor,
                                         data.time, ref, ref, self.reference_time)

    def calibrate(self, data: OrbitData) -> NDArray[np.float64]:
        """Return ``B_s = P^-1 S^-1 (E - b - C u)`` (N, 3) [T], the sensor's orthonormal frame."""
        corrected = data.raw - data.regressors @ self.coupling.T
        return orsted_calibrate(self.m24, corrected, self.inputs(data))


def _scalar_residual(p, data: OrbitData, inputs: OrstedInputs, jacobian: bool):
    """Return (r, J) of the scalar model with interference columns (module docstring)."""
    coupling = p[24:].reshape(-1, 3).T
    corrected = data.raw - data.regressors @ coupling.T
    r, jac, _ = orsted_scalar_residual(p[:24], ORSTED_NAMES, corrected, data.scalar, inputs,
                                       jacobian)
    if not jacobian:
        return r, None
    columns = [jac[:, 0:3] * data.regressors[:, k:k + 1]
               for k in range(data.regressors.shape[1])]
    return r, np.concatenate([jac, *columns], axis=1)


def _solve(jac: NDArray[np.float64], r: NDArray[np.float64]):
    """Return (step, J^T J) of the scaled normal equations of ``jac`` step = -r."""
    scale = np.sqrt(np.einsum('ij,ij->j', jac, jac))
    if np.any(scale == 0.0):
        raise InputDataError('a parameter has no influence on the residual (a channel that '
                             'never varies, or a constant temperature)')
    js = jac / scale
    # einsum, not BLAS: the sums over the readings in one fixed order, so a fit gives the
    # same digits with one BLAS thread or many (a bag's offline fit equals the live one)
    normal = np.einsum('ni,nj->ij', js, js)
    step = -np.linalg.solve(normal, np.einsum('ni,n->i', js, r)) / scale
    return step, normal * np.outer(scale, scale)


def fit_orbit_scalar(data: OrbitData, reference_time: Optional[float] = None,
                     reference_temperature_C: float = 20.0, max_iterations: int = 20,
                     tolerance: float = 1e-10) -> ScalarFit:
    """Fit the Ørsted model with interference columns to the Overhauser (module docstring).

    ``reference_time`` [s] is the epoch of b0 and S0 (default the first reading's);
    ``reference_temperature_C`` that of both temperatures.
    """
    t_ref = float(data.time[0]) if reference_time is None else float(reference_time)
    ref = float(reference_temperature_C)
    inputs = OrstedInputs.from_columns(data.temperature_electronics, data.temperature_sensor,
                                       data.time, ref, ref, t_ref)
    k = data.regressors.shape[1]
    p = np.concatenate([np.zeros(3), np.ones(3), np.zeros(18 + 3 * k)])
    converged = False
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        r, jac = _scalar_residual(p, data, inputs, True)
        step, normal = _solve(jac, r)
        p = p + step
        # converged when the step is a tiny fraction of each parameter's own sigma
        rms = float(np.sqrt(np.mean(r ** 2)))
        sigma = rms * np.sqrt(np.diag(np.linalg.inv(normal)))
        if np.all(np.abs(step) <= tolerance + 1e-3 * sigma):
            converged = True
            break
    r, jac = _scalar_residual(p, data, inputs, True)
    _, normal = _solve(jac, r)
    rms = float(np.sqrt(np.mean(r ** 2)))
    dof = max(len(r) - len(p), 1)
    sigma2 = float(np.sum(r ** 2)) / dof
    names = list(ORSTED_NAMES) + coupling_names(data.channels)
    return ScalarFit(names, p, sigma2 * np.linalg.inv(normal), normal, rms, iterations,
                     converged, t_ref, ref)


# -- the vector fit ------------------------------------------------------------------------

def taper(n: int, fraction: float = 0.1) -> NDArray[np.float64]:
    """Return a split-cosine taper of ``n`` points (``fraction`` of them in the two ramps).

    The Fourier sums treat a series as periodic; a day's field does not end where it began,
    and without a taper that jump leaks into every frequency of both the Jacobian and the
    residual (it biased the angles by tens of arcseconds).
    """
    w = np.ones(n)
    m = max(1, int(fraction * n / 2))
    ramp = 0.5 * (1.0 - np.cos(np.pi * (np.arange(m) + 0.5) / m))
    w[:m] = ramp
    w[n - m:] = ramp[::-1]
    return w


def smoothed_periodogram(series: NDArray[np.float64], relative_band: float = 0.1,
                         min_half_width: int = 2) -> NDArray[np.float64]:
    """Return the periodogram of each column of ``series`` (N, C), smoothed, at all N bins.

    Scaled so that white noise of variance s^2 gives s^2 at every frequency; bin k is the
    mean over ``k +- max(min_half_width, relative_band * k)`` (frequencies folded: bin k
    and N - k are the same frequency of a real series).
    """
    x = np.asarray(series, dtype=float)
    n = x.shape[0]
    power = np.abs(np.fft.rfft(x, axis=0)) ** 2 / n
    m = power.shape[0]
    cumulative = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(power, axis=0)])
    k = np.arange(m)
    half = np.maximum(min_half_width, np.floor(relative_band * k)).astype(int)
    lo = np.clip(k - half, 1, m - 1)      # the mean (bin 0) is not part of the error
    hi = np.clip(k + half + 1, 2, m)
    smooth = (cumulative[hi] - cumulative[lo]) / (hi - lo)[:, None]
    full = np.empty((n, x.shape[1]))
    full[:m] = smooth
    full[m:] = smooth[1:n - m + 1][::-1]
    return np.maximum(full, 1e-300)


def error_spectrum(series: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the smoothed periodogram (N, C) of a tapered error series (N, C) [T^2]."""
    x = np.asarray(series, dtype=float)
    return smoothed_periodogram(x * taper(x.shape[0])[:, None])


def _whittle_sums(jac, y, spectrum):
    """Return (information, right-hand side or None) of the tapered Whittle normal equations."""
    n, n_comp, n_par = jac.shape
    w_t = taper(n)
    info = np.zeros((n_par, n_par))
    rhs = np.zeros(n_par)
    for c in range(n_comp):
        x = np.fft.fft(jac[:, c, :] * w_t[:, None], axis=0)
        xw = x.conj() * (1.0 / (n * spectrum[:, c]))[:, None]
        info += np.real(np.einsum('ni,nj->ij', xw, x))
        if y is not None:
            rhs += np.real(np.einsum('ni,n->i', xw, np.fft.fft(y[:, c] * w_t)))
    return info, (rhs if y is not None else None)


def whittle_information(jac: NDArray[np.float64], spectrum: NDArray[np.float64]
                        ) -> NDArray[np.float64]:
    """Return the Whittle information of parameters with Jacobian (N, C, p), spectra (N, C).

    ``sum_c sum_w Re(X_c(w)^H X_c(w)) / (N f_c(w))`` of the tapered Jacobian, ``f`` from
    :func:`error_spectrum`: for white noise of variance s^2 about ``J^T J / s^2``; with the
    true error's spectrum the inverse is the asymptotic Cramér-Rao bound.
    """
    return _whittle_sums(jac, None, spectrum)[0]


def _whittle_step(jac, y, spectrum):
    """Return the frequency-domain GLS solution of y ~ jac theta (and the information)."""
    info, rhs = _whittle_sums(jac, y, spectrum)
    return np.linalg.solve(info, rhs), info


@dataclasses.dataclass
class VectorFit:
    """The vector fit: the angles (rx, ry, rz) [rad] of the sensor-to-camera rotation."""

    angles: NDArray[np.float64]
    covariance: NDArray[np.float64]
    residual_rms_T: NDArray[np.float64]       # per component (N,3) rms [T]
    jacobian: NDArray[np.float64]             # (N, 3, 3) d residual / d angles at the fit
    residual: NDArray[np.float64]             # (N, 3) [T]

    @property
    def std(self) -> NDArray[np.float64]:
        """Return the 1-sigma of each angle [rad]."""
        return np.sqrt(np.diag(self.covariance))

    def bound_std(self, true_error: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the Cramér-Rao bound of the angles for a known error series (N, 3) [T]."""
        info = whittle_information(self.jacobian, error_spectrum(true_error))
        return np.sqrt(np.diag(np.linalg.inv(info)))


def camera_field(data: OrbitData) -> NDArray[np.float64]:
    """Return the field model in the camera frame, ``R(q)^T B_model`` (N, 3) [T]."""
    return Rotation.from_quat(data.attitude).inv().apply(data.field_model)


def _angle_jacobian(angles: NDArray[np.float64], b_cam: NDArray[np.float64],
                    step: float = 1e-7) -> NDArray[np.float64]:
    """Return d(R(angles) b_cam)/d angles (N, 3, 3), central differences (R is smooth)."""
    cols = []
    for i in range(3):
        d = np.zeros(3)
        d[i] = step
        plus = b_cam @ rotation_matrix_zyx(angles + d).T
        minus = b_cam @ rotation_matrix_zyx(angles - d).T
        cols.append((plus - minus) / (2.0 * step))
    return np.stack(cols, axis=-1)


def fit_orbit_vector(data: OrbitData, scalar: ScalarFit, passes: int = 2) -> VectorFit:
    """Fit the sensor-to-camera angles against the field model (module docstring)."""
    calibrated = scalar.calibrate(data)
    b_cam = camera_field(data)
    angles = np.zeros(3)
    spectrum = np.ones((len(data.time), 3))          # the first pass: ordinary least squares
    info = np.eye(3)
    for _ in range(passes):
        for _ in range(3):                            # Gauss-Newton on this spectrum
            predicted = b_cam @ rotation_matrix_zyx(angles).T
            jac = _angle_jacobian(angles, b_cam)
            step, info = _whittle_step(jac, calibrated - predicted, spectrum)
            angles = angles + step
        residual = calibrated - b_cam @ rotation_matrix_zyx(angles).T
        spectrum = error_spectrum(residual)
    jac = _angle_jacobian(angles, b_cam)
    info = whittle_information(jac, spectrum)
    residual = calibrated - b_cam @ rotation_matrix_zyx(angles).T
    return VectorFit(angles, np.linalg.inv(info), np.sqrt(np.mean(residual ** 2, axis=0)),
                     jac, residual)


# -- the whole calibration, per window --------------------------------------------------------

@dataclasses.dataclass
class OrbitWindowFit:
    """One window's calibration: the scalar fit's parameters, then the three angles."""

    start: float                  # first reading's time [s]
    stop: float                   # last reading's time [s]
    n_readings: int
    scalar: ScalarFit
    vector: VectorFit

    @property
    def names(self) -> list[str]:
        """Return every parameter's name: 24 Ørsted, the couplings, then rx, ry, rz."""
        return self.scalar.names + list(ANGLE_NAMES)

    @property
    def values(self) -> NDArray[np.float64]:
        """Return every parameter's value (the units of :func:`orbit_parameter_units`)."""
        return np.concatenate([self.scalar.values, self.vector.angles])

    @property
    def std(self) -> NDArray[np.float64]:
        """Return every parameter's 1-sigma."""
        return np.concatenate([self.scalar.std, self.vector.std])

    @property
    def mid(self) -> float:
        """Return the window's mid time [s]."""
        return 0.5 * (self.start + self.stop)

    def at_epoch(self, epoch: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return every parameter and its 1-sigma with b0 and S0 referred to ``epoch`` [s].

        ``b0_i + bt_i (epoch - t_ref)`` and ``S0_i + St_i (epoch - t_ref)``, their variance
        from the scalar fit's covariance (correlations included).
        """
        values, std = self.values.copy(), self.std.copy()
        cov = self.scalar.covariance
        dt = float(epoch) - self.scalar.reference_time
        names = self.scalar.names
        for static, drift in (('b0', 'bt'), ('S0', 'St')):
            for axis in '123':
                i, k = names.index(f'{static}_{axis}'), names.index(f'{drift}_{axis}')
                values[i] += dt * values[k]
                std[i] = float(np.sqrt(cov[i, i] + dt * dt * cov[k, k] + 2 * dt * cov[i, k]))
        return values, std

    def to_dict(self) -> dict:
        """Return the window as plain JSON/YAML types (SI units)."""
        return {'start_s': self.start, 'stop_s': self.stop, 'readings': self.n_readings,
                'reference_time_s': self.scalar.reference_time,
                'reference_temperature_C': self.scalar.reference_temperature_C,
                'parameters': dict(zip(self.names, self.values.tolist())),
                'std': dict(zip(self.names, self.std.tolist())),
                'scalar_residual_rms_T': self.scalar.residual_rms_T,
                'vector_residual_rms_T': self.vector.residual_rms_T.tolist(),
                'scalar_iterations': self.scalar.iterations,
                'scalar_converged': self.scalar.converged}


def orbit_parameter_units(names: Sequence[str]) -> list[str]:
    """Return the unit of each orbit parameter name (raw in tesla, couplings T per unit)."""
    table = {'b0': 'T', 'S0': '1', 'u': 'rad', 'bA': 'T/degC', 'bt': 'T/s', 'SA': '1/degC',
             'SS': '1/degC', 'St': '1/s', 'c': 'T/unit', 'rx': 'rad', 'ry': 'rad', 'rz': 'rad'}
    return [table[name.split('_')[0]] for name in names]


def fit_orbit_window(data: OrbitData, reference_temperature_C: float = 20.0
                     ) -> OrbitWindowFit:
    """Fit one window: the scalar fit (epoch: the window's mid time), then the vector fit.

    At the mid time b0 and S0 are least correlated with their drifts bt and St, and a
    trend over windows compares each window's parameters where they are best known.
    """
    mid = 0.5 * (float(data.time[0]) + float(data.time[-1]))
    try:
        scalar = fit_orbit_scalar(data, reference_time=mid,
                                  reference_temperature_C=reference_temperature_C)
        vector = fit_orbit_vector(data, scalar)
    except np.linalg.LinAlgError as err:
        raise InputDataError('the readings do not determine the orbit fit (its normal '
                             'equations are singular): a channel constant or collinear with '
                             'another term, or an attitude that never turns') from err
    return OrbitWindowFit(float(data.time[0]), float(data.time[-1]), len(data.time), scalar,
                          vector)
