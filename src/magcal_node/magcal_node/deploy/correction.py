"""Correct raw readings with a saved calibration, with the covariance they deserve (no ROS).

Shared by ``magnetometer_corrector``, the calibration node's ``magnetic_field/calibrated``
and ``magcal apply``, so the three give the same numbers bit for bit.

Output frames (``calibration.frames``: the polar split ``M = R K``):

- ``sensor`` applies ``b`` and ``K``: ``y = R^T B`` with ``B`` the model's calibrated field,
  which is ``K (raw - b)`` for ``linear12``. The readings keep their frame and axes.
- ``reference`` applies all of ``M``: ``y = B``, in the calibration's ``reference_frame_id``.
  Only a vector fit determines ``R``; a scalar fit (rotations unobservable) refuses it.

Covariance [T^2] of one reading: ``A Σ A^T + J P J^T`` with ``A = dy/draw`` (``R^T M`` at the
reading's temperatures), ``Σ`` the reading's covariance, ``P`` the calibration's parameter
covariance (order ``parameter_names``) and ``J = dy/dp`` at that reading (closed form; in the
sensor frame it includes how ``R`` moves with ``M``, from the derivative of the polar
decomposition). Ørsted terms take the temperatures [degC] and the time since the fit epoch
[s]; a temperature that is missing is taken at its reference value, and the covariance grows
by ``σ_T^2 (dy/dT)(dy/dT)^T`` with ``σ_T`` the stated temperature uncertainty.

Interference (a fit in operation, ``result.interference``): the model is applied to
``raw - sum_k c_k u_k(t - tau_k)``, the channels' values given per reading
(:mod:`magcal_node.deploy.regressors` finds them at ``t - tau_k``). ``P`` then covers the
coefficients ``c_<name>_x/y/z`` and the delays ``tau_<name>`` too, with
``dy/dc_k = -G u_k`` and ``dy/dtau_k = G c_k du_k/dt`` (``G = dy/draw``). A channel that is
stale or missing is taken at its term's ``reference_value`` and the covariance grows by
``value_std^2 (G c_k)(G c_k)^T``, the share ``|c_k| value_std`` of its spread over the fit.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import linalg

from ..calibration.errors import MagcalError
from ..calibration.models.catalog import is_orsted
from ..calibration.models.frames import polar_split
from ..calibration.models.linear12 import LINEAR12_NAMES
from ..calibration.models.orsted import (nonorthogonality_derivative, nonorthogonality_inverse,
                                         orsted_calibrate_jacobian, orsted_full, orsted_matrix,
                                         OrstedInputs)
from ..calibration.result import CalibrationResult
from .regressors import LatestRegressors

#: The output frames a correction can give.
OUTPUT_FRAMES = ('sensor', 'reference')
#: The temperature channels of an Ørsted calibration.
TEMPERATURES = ('sensor', 'electronics')
#: Defaults: a temperature this far [s] from a reading is stale; the 1-sigma [degC] of a
#: stale or missing one about the reference temperature.
TEMPERATURE_TIMEOUT_S = 5.0
TEMPERATURE_STD_C = 10.0


class CorrectionError(MagcalError):
    """A calibration that cannot correct this stream (says why)."""


@dataclasses.dataclass(frozen=True)
class Corrected:
    """Corrected readings: the field (N, 3) [T] and its covariance (N, 3, 3) [T^2]."""

    field: NDArray[np.float64]
    covariance: NDArray[np.float64]
    #: Per reading and interference term (N, K): whether the channel was stale or missing
    #: (its reference value stood in); None without interference terms.
    regressor_substituted: Optional[NDArray[np.bool_]] = None


#: The fits whose reference is a vector (a coil's, or the attitude-rotated field model's):
#: they measure the mounting rotation ``R``.
VECTOR_METHODS = ('vector', 'attitude')


def rotation_observable(result: CalibrationResult) -> bool:
    """Return whether a fit determines the mounting rotation ``R`` (a vector fit)."""
    return result.method in VECTOR_METHODS and not any(
        u.startswith('rotation about') for u in result.unobservable)


class Correction:
    """A calibration prepared to correct readings in one output frame (see the module)."""

    def __init__(self, result: CalibrationResult, output_frame: str = 'sensor',
                 temperature_std_C: float = TEMPERATURE_STD_C) -> None:
        """Check that ``result`` can correct tesla readings in ``output_frame``.

        Raises CorrectionError saying why not (a failed fit, counts, no parameter
        covariance, no reference frame for ``reference``).
        """
        if output_frame not in OUTPUT_FRAMES:
            raise CorrectionError(f'output_frame must be one of {", ".join(OUTPUT_FRAMES)}, '
                                  f'not {output_frame!r}')
        if not result.success:
            raise CorrectionError(f'the calibration is of a failed fit ({result.message})')
        if result.units != 'T':
            raise CorrectionError(f'the calibration was fitted from {result.units} readings; '
                                  'sensor_msgs/MagneticField carries tesla')
        names = list(result.parameter_names)
        cov = result.covariance
        if cov is None or np.shape(cov) != (len(names), len(names)) or not np.all(
                np.isfinite(cov)):
            raise CorrectionError('the calibration has no finite parameter covariance, so '
                                  'the corrected covariance cannot be honest')
        if not math.isfinite(temperature_std_C) or temperature_std_C < 0.0:
            raise CorrectionError(f'temperature_std_C must be >= 0 degC, not '
                                  f'{temperature_std_C}')
        if output_frame == 'reference':
            if not rotation_observable(result):
                raise CorrectionError(
                    f'output_frame reference needs a vector fit ({result.method} fits cannot '
                    'see the mounting rotation); use output_frame sensor')
            if not result.reference_frame_id:
                raise CorrectionError('output_frame reference needs the reference frame id, '
                                      'and the calibration has none (reference_frame_id)')
        self.result = result
        self.output_frame = output_frame
        self.temperature_std_C = float(temperature_std_C)
        self._prepare_interference(result, names)
        names = self._names
        self._covariance = np.asarray(cov, dtype=float)
        self._orsted = is_orsted(result.model)
        self._p_inv = None
        if self._orsted:
            u = orsted_full(self._params, names)[6:9]
            self._p_inv = nonorthogonality_inverse(u)
            if not np.isfinite(self._p_inv).all():
                raise CorrectionError('the non-orthogonality angles (u1, u2, u3) of the '
                                      'calibration give no sensor axes: not a usable one')
        matrix = (orsted_matrix(orsted_full(self._params, names))[0] if self._orsted
                  else np.asarray(result.matrix, dtype=float))
        try:
            split = polar_split(matrix)
        except ValueError as err:
            raise CorrectionError(f'cannot split the calibration matrix: {err}') from err
        if output_frame == 'sensor':
            self._to_output = split.rotation.T
            self._d_to_output = _polar_rotation_derivative(
                split.rotation, split.soft_iron, self._matrix_derivative(matrix))
        else:
            self._to_output = np.eye(3)
            self._d_to_output = None
        present = set(names)
        self.uses_temperature = {
            'sensor': any(f'SS_{i}' in present for i in (1, 2, 3)) and self._orsted,
            'electronics': any(f'{g}_{i}' in present for g in ('SA', 'bA') for i in (1, 2, 3))
            and self._orsted}
        self.uses_time = self._orsted and result.reference_time is not None and any(
            f'{g}_{i}' in present for g in ('bt', 'St') for i in (1, 2, 3))
        if not self._orsted:
            self._prepare_linear()

    def _prepare_interference(self, result: CalibrationResult, names: list[str]) -> None:
        """Split the parameters into the model's and the interference terms' (their indices).

        Raises CorrectionError for a term whose coefficients are not among the parameters
        (no covariance to propagate).
        """
        self.terms = list(result.interference)
        term_index, own = [], set()
        for term in self.terms:
            try:
                c_index = [names.index(f'c_{term.name}_{a}') for a in 'xyz']
            except ValueError:
                raise CorrectionError(
                    f'the interference term {term.name!r} has no parameters c_{term.name}_x/y/z '
                    'in the calibration, so its covariance cannot be propagated') from None
            tau = f'tau_{term.name}'
            tau_index = names.index(tau) if tau in names else None
            term_index.append((c_index, tau_index))
            own.update(c_index + ([] if tau_index is None else [tau_index]))
        self._all_names = names
        self._model_index = np.array([i for i in range(len(names)) if i not in own], dtype=int)
        self._term_index = term_index
        self._names = [names[i] for i in self._model_index]
        self._params = np.asarray(result.parameters, dtype=float)[self._model_index]
        self._coefficients = np.array([t.coefficient for t in self.terms],
                                      dtype=float).reshape(-1, 3)
        self._delays = np.array([t.delay_s for t in self.terms], dtype=float)
        self._references = np.array([t.reference_value for t in self.terms], dtype=float)
        self._value_std = np.array([t.value_std for t in self.terms], dtype=float)

    @property
    def delays_s(self) -> list[float]:
        """Return the delay [s] of each interference term, in order."""
        return [float(d) for d in self._delays]

    def _prepare_linear(self) -> None:
        """Tabulate the linear model's output Jacobian, affine in d = raw - b.

        The Jacobian of the output with respect to the parameters is ``J0 + G d`` and the
        gain ``T M`` is constant, so both are found once from the general terms at d = 0 and
        at the unit vectors; a reading then costs two small products (1 kHz streams).
        """
        offset = np.asarray(self.result.offset, dtype=float)
        probe = offset + np.vstack([np.zeros(3), np.eye(3)])
        field, d_p, d_raw, _ = self._linear_terms(probe)
        jac = np.einsum('ab,nbp->nap', self._to_output, d_p)
        if self._d_to_output is not None:
            jac += np.einsum('pab,nb->nap', self._d_to_output, field)
        self._jac0 = jac[0]
        self._jac_d = np.moveaxis(jac[1:] - jac[0], 0, -1)
        self._gain = self._to_output @ d_raw[0]
        self._offset = offset

    @property
    def frame_id(self) -> str:
        """Return the frame id of the output ('' : the readings' own)."""
        return self.result.reference_frame_id if self.output_frame == 'reference' else ''

    def _matrix_derivative(self, matrix: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return dM/dp (p, 3, 3) of the matrix at the reference conditions (closed form)."""
        d_m = np.zeros((len(self._names), 3, 3))
        if not self._orsted:
            for j, name in enumerate(self._names):
                if name.startswith('M_'):
                    k = LINEAR12_NAMES.index(name)
                    d_m[j, k // 3, k % 3] = 1.0
            return d_m
        # M = P^-1 S0^-1: dM/dS0_i = -M e_i e_i^T / S0_i, dM/du_j = -P^-1 (dP/du_j) M.
        m24 = orsted_full(self._params, self._names)
        p_inv = self._p_inv
        du = nonorthogonality_derivative(m24[6:9])
        for j, name in enumerate(self._names):
            group, _, index = name.partition('_')
            i = int(index) - 1
            if group == 'S0':
                d_m[j, :, i] = -matrix[:, i] / m24[3 + i]
            elif group == 'u':
                d_m[j] = -p_inv @ du[i] @ matrix
        return d_m

    def correct(self, raw: ArrayLike, covariance: Optional[ArrayLike] = None,
                time_s: Optional[ArrayLike] = None,
                temperature_sensor_C: Optional[ArrayLike] = None,
                temperature_electronics_C: Optional[ArrayLike] = None,
                regressors: Optional[ArrayLike] = None,
                regressor_slopes: Optional[ArrayLike] = None) -> Corrected:
        """Return the corrected field and covariance of readings ``raw`` (N, 3) [T].

        ``covariance`` (N, 3, 3) or (3, 3) [T^2] is the readings' (None: zero); ``time_s``
        their stamps [s]; a temperature given as None (or NaN for one reading) is missing:
        the reference value is used and the covariance widened (see the module docstring).
        ``regressors`` (N, K) is each interference term's channel at its reading's
        ``t - tau`` (in ``terms`` order), NaN where stale or missing, None for all missing;
        ``regressor_slopes`` (N, K) their rates [unit/s] there (None: 0, the delays'
        uncertainty then adds nothing).
        """
        raw = np.atleast_2d(np.asarray(raw, dtype=float))
        if raw.ndim != 2 or raw.shape[1] != 3:
            raise CorrectionError(f'raw must have shape (N, 3), got {raw.shape}')
        n = raw.shape[0]
        channels = self._channels(n, regressors, regressor_slopes)
        if channels is not None:
            raw = raw - channels.value @ self._coefficients
        if not self._orsted:
            return self._correct_linear(raw, covariance, channels)
        sigma = (np.zeros((n, 3, 3)) if covariance is None
                 else np.broadcast_to(np.asarray(covariance, dtype=float), (n, 3, 3)))
        field, d_p, d_raw, d_temps = self._orsted_terms(
            raw, time_s, temperature_sensor_C, temperature_electronics_C)
        out = field @ self._to_output.T
        jac = np.einsum('ab,nbp->nap', self._to_output, d_p)
        if self._d_to_output is not None:
            jac += np.einsum('pab,nb->nap', self._d_to_output, field)
        gain = np.einsum('ab,nbc->nac', self._to_output, d_raw)
        if channels is not None:
            jac = self._full_jacobian(jac, gain, channels)
        cov = gain @ sigma @ gain.transpose(0, 2, 1)
        cov += jac @ self._covariance @ jac.transpose(0, 2, 1)
        for d_temp in d_temps:
            d_out = d_temp @ self._to_output.T
            cov += self.temperature_std_C ** 2 * d_out[:, :, None] * d_out[:, None, :]
        return self._finish(out, cov, gain, channels)

    def _correct_linear(self, raw: NDArray[np.float64], covariance,
                        channels: Optional['_Channels']) -> Corrected:
        """Correct with the tabulated linear terms (see :meth:`_prepare_linear`)."""
        d = raw - self._offset
        jac = self._jac0 + np.einsum('apc,nc->nap', self._jac_d, d)
        if channels is not None:
            jac = self._full_jacobian(jac, self._gain, channels)
        n, p = d.shape[0], self._covariance.shape[0]
        spread = (jac.reshape(3 * n, p) @ self._covariance).reshape(n, 3, p)
        cov = np.einsum('nap,nbp->nab', spread, jac)
        if covariance is not None:
            sigma = np.asarray(covariance, dtype=float)
            gain = self._gain
            cov += (gain @ sigma @ gain.T if sigma.ndim == 2
                    else np.einsum('ab,nbc,dc->nad', gain, sigma, gain))
        return self._finish(d @ self._gain.T, cov, self._gain, channels)

    def _channels(self, n: int, regressors, slopes) -> Optional['_Channels']:
        """Return the channels' values at the readings, reference values where missing."""
        if not self.terms:
            return None
        k = len(self.terms)
        value = (np.full((n, k), np.nan) if regressors is None
                 else np.asarray(regressors, dtype=float))
        rate = np.zeros((n, k)) if slopes is None else np.asarray(slopes, dtype=float)
        try:
            if value.shape != (n, k):
                value = np.broadcast_to(value, (n, k))
            if rate.shape != (n, k):
                rate = np.broadcast_to(rate, (n, k))
        except ValueError:
            raise CorrectionError(f'regressors must have shape ({n}, {k}) (a column per '
                                  f'interference term), got {np.shape(regressors)}') from None
        missing = np.isnan(value)
        value = np.where(missing, self._references, value)
        rate = np.where(missing | np.isnan(rate), 0.0, rate)
        return _Channels(value, rate, missing)

    def _full_jacobian(self, jac: NDArray[np.float64], gain: NDArray[np.float64],
                       channels: '_Channels') -> NDArray[np.float64]:
        """Return dy/dp over all the parameters: the model's ``jac`` and the terms' columns.

        ``dy/dc_k = -G u_k``, ``dy/dtau_k = G c_k du_k/dt`` with ``G = gain`` (3, 3) or
        (N, 3, 3).
        """
        n = jac.shape[0]
        full = np.zeros((n, 3, len(self._all_names)))
        full[:, :, self._model_index] = jac
        for k, (c_index, tau_index) in enumerate(self._term_index):
            full[:, :, c_index] = -gain * channels.value[:, k, None, None]
            if tau_index is not None:
                full[:, :, tau_index] = ((gain @ self._coefficients[k])
                                         * channels.slope[:, k, None])
        return full

    def _finish(self, out: NDArray[np.float64], cov: NDArray[np.float64],
                gain: NDArray[np.float64], channels: Optional['_Channels']) -> Corrected:
        """Widen ``cov`` for the stale or missing channels; return the symmetric result."""
        if channels is None:
            return Corrected(out, 0.5 * (cov + cov.transpose(0, 2, 1)))
        for k in np.flatnonzero(channels.missing.any(axis=0)):
            shift = np.broadcast_to(gain @ self._coefficients[k], out.shape)
            weight = self._value_std[k] ** 2 * channels.missing[:, k]
            cov = cov + weight[:, None, None] * shift[:, :, None] * shift[:, None, :]
        return Corrected(out, 0.5 * (cov + cov.transpose(0, 2, 1)), channels.missing)

    def _linear_terms(self, raw):
        """Return B = M (raw - b), dB/dp, dB/draw and no temperature terms."""
        matrix = np.asarray(self.result.matrix, dtype=float)
        d = raw - np.asarray(self.result.offset, dtype=float)
        field = d @ matrix.T
        d_p = np.zeros((raw.shape[0], 3, len(self._names)))
        for j, name in enumerate(self._names):
            k = LINEAR12_NAMES.index(name)
            if k < 9:
                d_p[:, k // 3, j] = d[:, k % 3]
            else:
                d_p[:, :, j] = -matrix[:, k - 9]
        return field, d_p, np.broadcast_to(matrix, (raw.shape[0], 3, 3)), []

    def _orsted_terms(self, raw, time_s, temperature_sensor_C, temperature_electronics_C):
        """Return B, dB/dp, dB/draw and dB/dT of every missing temperature the model uses."""
        n = raw.shape[0]
        result = self.result
        given = {'sensor': _column(temperature_sensor_C, n),
                 'electronics': _column(temperature_electronics_C, n)}
        missing = {}
        for which, ref in (('sensor', result.reference_temperature_sensor),
                           ('electronics', result.reference_temperature_electronics)):
            column = given[which]
            lost = np.isnan(column)
            missing[which] = lost if self.uses_temperature[which] else np.zeros(n, bool)
            given[which] = np.where(lost, ref, column)
        time = None
        if result.reference_time is not None and time_s is not None:
            time = _column(time_s, n)
        inputs = OrstedInputs.from_columns(
            given['electronics'], given['sensor'], time,
            result.reference_temperature_electronics, result.reference_temperature_sensor,
            result.reference_time)
        terms = orsted_calibrate_jacobian(self._params, self._names, raw, inputs, self._p_inv)
        d_temps = []
        for which, d_temp in (('sensor', terms.temperature_sensor),
                              ('electronics', terms.temperature_electronics)):
            if np.any(missing[which]):
                d_temps.append(d_temp * missing[which][:, None])
        return terms.field, terms.parameters, terms.raw, d_temps


@dataclasses.dataclass(frozen=True)
class _Channels:
    """The interference channels at the readings (N, K): values, rates [unit/s], missing."""

    value: NDArray[np.float64]
    slope: NDArray[np.float64]
    missing: NDArray[np.bool_]


class LatestTemperatures:
    """The latest temperature of each channel, and whether it is fresh for a reading."""

    def __init__(self, timeout_s: float = TEMPERATURE_TIMEOUT_S) -> None:
        """Start with no temperatures; ``timeout_s`` [s] is how far from a reading is stale."""
        self.timeout_s = float(timeout_s)
        #: Channel -> (stamp [s], temperature [degC]) of the latest message, or None.
        self.latest: dict[str, Optional[tuple[float, float]]] = dict.fromkeys(TEMPERATURES)

    def update(self, which: str, stamp_s: float, value_C: float) -> None:
        """Take a temperature message (a non-finite value is ignored)."""
        if math.isfinite(value_C) and math.isfinite(stamp_s):
            self.latest[which] = (float(stamp_s), float(value_C))

    def age_s(self, which: str, stamp_s: float) -> Optional[float]:
        """Return how far [s] the latest temperature is from ``stamp_s`` (None: none yet)."""
        latest = self.latest[which]
        return None if latest is None else abs(stamp_s - latest[0])

    def fresh(self, which: str, stamp_s: float) -> Optional[float]:
        """Return the latest temperature [degC] within the timeout of ``stamp_s``, or None."""
        age = self.age_s(which, stamp_s)
        latest = self.latest[which]
        if age is None or latest is None or age > self.timeout_s:
            return None
        return latest[1]


def correct_stream(correction: Correction, raw: NDArray[np.float64],
                   covariance: NDArray[np.float64], stamps: NDArray[np.float64],
                   temperatures: LatestTemperatures,
                   regressors: Optional[LatestRegressors] = None
                   ) -> tuple[Corrected, NDArray[np.bool_]]:
    """Correct a batch of a stream's readings with the temperatures fresh at each stamp.

    ``raw`` (N, 3) [T], ``covariance`` (N, 3, 3) [T^2], ``stamps`` (N,) [s]. Return the
    corrected batch and, per reading, whether a temperature the model uses was missing (the
    reference value stood in for it and the covariance is widened). The interference
    terms' channels are taken from ``regressors`` at each ``stamp - tau`` (None, or a
    channel not in it: missing; the result's ``regressor_substituted`` says where). One
    call for the batch: the correction's cost is mostly per call, not per reading.
    """
    columns: dict[str, Optional[NDArray[np.float64]]] = dict.fromkeys(TEMPERATURES)
    substituted = np.zeros(len(stamps), dtype=bool)
    for which in TEMPERATURES:
        if correction.uses_temperature[which]:
            fresh = [temperatures.fresh(which, float(s)) for s in stamps]
            column = np.array([np.nan if t is None else t for t in fresh], dtype=float)
            columns[which] = column
            substituted |= np.isnan(column)
    values = slopes = None
    if correction.terms and regressors is not None:
        values, slopes = regressors.values(stamps, [t.name for t in correction.terms],
                                           correction.delays_s)
    out = correction.correct(raw, covariance, time_s=stamps,
                             temperature_sensor_C=columns['sensor'],
                             temperature_electronics_C=columns['electronics'],
                             regressors=values, regressor_slopes=slopes)
    return out, substituted


def _column(value, n: int) -> NDArray[np.float64]:
    """Return ``value`` as an (n,) float column (None: all NaN, i.e. missing)."""
    if value is None:
        return np.full(n, np.nan)
    column = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    return np.array(column, dtype=float)


def _polar_rotation_derivative(rotation: NDArray[np.float64], soft_iron: NDArray[np.float64],
                               d_matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return d(R^T)/dp (p, 3, 3) of the polar split ``M = R K`` from dM/dp (p, 3, 3).

    With ``Ω = R^T dR`` (antisymmetric) and ``X = R^T dM``: ``X - X^T = Ω K + K Ω``, a
    Sylvester equation; then ``d(R^T) = -Ω R^T``.
    """
    out = np.empty_like(d_matrix)
    for j, d_m in enumerate(d_matrix):
        x = rotation.T @ d_m
        omega = linalg.solve_sylvester(soft_iron, soft_iron, x - x.T)
        out[j] = -omega @ rotation.T
    return out
