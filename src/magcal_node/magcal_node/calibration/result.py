"""The outcome of a fit: :class:`CalibrationResult`."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputDataError
from .models.catalog import is_orsted
from .models.frames import polar_split
from .models.interference import InterferenceTerm
from .models.orsted import orsted_calibrate, orsted_full, OrstedInputs
from .warning_codes import FitWarning


@dataclasses.dataclass
class CalibrationResult:
    """Everything a fit reports. ``calibrated = matrix @ (raw - offset)`` [T].

    For the Ørsted models ``matrix`` and ``offset`` hold the model at the reference
    temperatures and time; :meth:`calibrate` applies the full model. Standard deviations are
    in the parameters' units (``parameter_units``); ``std`` comes from the fit's covariance
    with the estimated noise, ``crlb_std`` is the Cramér-Rao bound for this data set with the
    given noise (``noise_std`` or the samples' ``raw_std``) or else the estimated one.
    ``noise_std`` is that raw noise level (raw units), ``noise_floor`` the residual rms [T]
    expected from it. Residual figures are over the accepted (not rejected) samples.
    """

    success: bool
    status: int
    message: str
    model: str
    method: str
    parameter_names: list[str]
    parameters: NDArray[np.float64]
    parameter_units: list[str]
    covariance: Optional[NDArray[np.float64]]
    std: NDArray[np.float64]
    crlb_std: NDArray[np.float64]
    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    residual_rms: float
    sigma_eq2: float
    noise_floor: float
    n_samples: int
    n_rejected: int
    iterations: int
    converged: bool
    condition_number: float
    unobservable: list[str]
    coverage: float
    warnings: list[str]
    reference_temperature_sensor: float = 20.0
    reference_temperature_electronics: float = 20.0
    reference_time: Optional[float] = None
    frame_id: str = ''
    units: str = 'T'
    data_hash: str = ''
    noise_std: float = math.nan
    field: Optional[float] = None
    n_dropped: int = 0
    evaluations: int = 0
    source_units: Optional[str] = None
    time_span: Optional[tuple[float, float]] = None
    temperature_sensor_span: Optional[tuple[float, float]] = None
    temperature_electronics_span: Optional[tuple[float, float]] = None
    created: Optional[str] = None
    #: The reference (coil) frame a vector fit's ``matrix`` maps into ('' when unknown).
    reference_frame_id: str = ''
    #: The code of each of the ``warnings``, in order (:mod:`.warning_codes`); a result read
    #: from a file has none.
    warning_codes: list[str] = dataclasses.field(default_factory=list)
    #: The stray-field terms of a fit in operation (:mod:`.interference`), empty otherwise.
    interference: list[InterferenceTerm] = dataclasses.field(default_factory=list)
    #: A fit in operation's mounting (sensor to body): ``rotation``, ``rpy_deg``,
    #: ``ardupilot_orient``, ``px4_rot``, ``name``, ``angle_off_deg``, ``confidence_ratio``.
    mounting: Optional[dict[str, Any]] = None
    #: A fit in operation's figures: held-out residuals [T] with and without the
    #: interference, heading error before and after [deg], the attitude's and the field
    #: model's share of the residual [T].
    operation: Optional[dict[str, Any]] = None

    def add_warning(self, item: FitWarning) -> None:
        """Append a warning found after the fit (its text and its code)."""
        self.warnings.append(item.text)
        self.warning_codes.append(item.code)

    def parameter(self, name: str) -> float:
        """Return the value of the parameter ``name``."""
        try:
            return float(self.parameters[self.parameter_names.index(name)])
        except ValueError:
            raise KeyError(name) from None

    def calibrate(self, raw: ArrayLike, time: Optional[ArrayLike] = None,
                  temperature_sensor: Optional[ArrayLike] = None,
                  temperature_electronics: Optional[ArrayLike] = None,
                  regressors: Optional[ArrayLike] = None) -> NDArray[np.float64]:
        """Return the calibrated field (N, 3) [T] of raw readings in the fit's raw units.

        For the Ørsted models, missing temperatures or times are taken at the reference values
        (the temperature and time terms then contribute nothing). ``regressors`` (N, K) holds
        each :attr:`interference` term's channel at its reading's ``t - delay_s`` (a column
        per term, in order); ``raw - sum_k c_k u_k`` is then calibrated. A missing channel
        (None, or NaN) is taken at its term's ``reference_value``.
        """
        raw = np.asarray(raw, dtype=float)
        single = raw.ndim == 1
        raw = np.atleast_2d(raw)
        if raw.ndim != 2 or raw.shape[1] != 3:
            raise InputDataError(f'raw must have shape (N, 3), got {np.shape(raw)}')
        if self.interference:
            raw = raw - self._stray_field(raw.shape[0], regressors)
        if not is_orsted(self.model):
            out = (raw - self.offset) @ np.asarray(self.matrix).T
            return out[0] if single else out
        columns = []
        for name, value in (('time', time), ('temperature_sensor', temperature_sensor),
                            ('temperature_electronics', temperature_electronics)):
            if value is None:
                columns.append(None)
                continue
            value = np.atleast_1d(np.asarray(value, dtype=float))
            if value.shape != (raw.shape[0],):
                raise InputDataError(f'{name} must have shape ({raw.shape[0]},), '
                                     f'got {value.shape}')
            columns.append(value)
        inputs = OrstedInputs.from_columns(
            columns[2], columns[1], columns[0], self.reference_temperature_electronics,
            self.reference_temperature_sensor, self.reference_time)
        out = orsted_calibrate(orsted_full(self.parameters, self.parameter_names), raw, inputs)
        return out[0] if single else out

    def _stray_field(self, n: int, regressors: Optional[ArrayLike]) -> NDArray[np.float64]:
        """Return ``sum_k c_k u_k`` (N, 3) [raw units] of the interference terms."""
        k = len(self.interference)
        reference = np.array([term.reference_value for term in self.interference])
        value = (np.full((n, k), np.nan) if regressors is None
                 else np.asarray(regressors, dtype=float))
        if value.ndim == 1 and k == 1 and value.shape == (n,):
            value = value[:, None]
        if value.shape != (n, k):
            raise InputDataError(f'regressors must have shape ({n}, {k}) (a column per '
                                 f'interference term), got {value.shape}')
        value = np.where(np.isnan(value), reference, value)
        return value @ np.array([term.coefficient for term in self.interference])

    def to_json_dict(self) -> dict[str, Any]:
        """Return the ``magcal fit --json`` object (plain Python types, NaN as None).

        ``note`` says what the coefficients are relative to (no reference certificate: the
        callers that build a budget replace it).

        ``offset_T`` is the offset in tesla: ``offset`` itself for tesla readings, the
        field-equivalent ``matrix @ offset`` for counts (``offset`` keeps the counts).
        """
        offset_t = self.offset if self.units == 'T' else np.asarray(self.matrix) @ self.offset
        return {
            'note': relative_note(self),
            'success': bool(self.success),
            'status': int(self.status),
            'message': self.message,
            'model': self.model,
            'method': self.method,
            'n_samples': int(self.n_samples),
            'n_rejected': int(self.n_rejected),
            'n_dropped': int(self.n_dropped),
            'residual_rms_T': _num(self.residual_rms),
            'sigma_eq2': _num(self.sigma_eq2),
            'noise_floor_T': _num(self.noise_floor),
            'offset_T': [_num(v) for v in offset_t],
            'offset': [_num(v) for v in self.offset],
            'matrix': [[_num(v) for v in row] for row in np.asarray(self.matrix)],
            'parameters': {n: _num(v) for n, v in zip(self.parameter_names, self.parameters)},
            'std': {n: _num(v) for n, v in zip(self.parameter_names, self.std)},
            'crlb': {n: _num(v) for n, v in zip(self.parameter_names, self.crlb_std)},
            'parameter_units': dict(zip(self.parameter_names, self.parameter_units)),
            'unobservable': list(self.unobservable),
            'coverage': _num(self.coverage),
            'warnings': list(self.warnings),
            'warning_codes': list(self.warning_codes),
            'condition_number': _num(self.condition_number),
            'iterations': int(self.iterations),
            'units': self.units,
            'field_T': None if self.field is None else _num(self.field),
            'reference_time_s': None if self.reference_time is None
            else _num(self.reference_time),
            'reference_temperature_sensor_C': _num(self.reference_temperature_sensor),
            'reference_temperature_electronics_C': _num(self.reference_temperature_electronics),
            'frame_id': self.frame_id,
            'reference_frame_id': self.reference_frame_id,
            **self.frames(),
            **{key: _finite_or_none(value) for key, value in self.operation_keys().items()},
        }

    def operation_keys(self) -> dict[str, Any]:
        """Return the keys ``interference``, ``mounting``, ``operation`` this result has.

        A fit in operation has them; any other fit has none, so its files stay unchanged.
        """
        out: dict[str, Any] = {}
        if self.interference:
            out['interference'] = [term.to_dict() for term in self.interference]
        if self.mounting is not None:
            out['mounting'] = dict(self.mounting)
        if self.operation is not None:
            out['operation'] = dict(self.operation)
        return out

    def frames(self) -> dict[str, Any]:
        """Return the polar split ``matrix = R K`` as the calibration file writes it.

        ``soft_iron`` is ``K`` (symmetric, sensor frame; dimensionless, or tesla per count
        for counts), ``rotation`` is ``R`` (sensor to ``reference_frame_id``), also as a unit
        quaternion (x, y, z, w) and as roll, pitch, yaw [rad] (ROS fixed-axis xyz); those two
        are None when ``R`` is improper, and ``rotation_note`` says why (or that a scalar
        fit's ``R`` is no measurement). Every value is None for a matrix that is not finite
        or singular (a failed fit).
        """
        try:
            split = polar_split(self.matrix)
        except ValueError as err:
            return {'soft_iron': None, 'rotation': None, 'rotation_quaternion_xyzw': None,
                    'rotation_rpy_rad': None, 'rotation_note': f'no polar split: {err}'}
        quaternion, rpy = split.quaternion_xyzw, split.roll_pitch_yaw
        notes = []
        if not split.proper:
            notes.append('the rotation is improper (determinant -1: an axis is reversed '
                         'relative to the reference frame): it has no quaternion and no '
                         'roll/pitch/yaw')
        if self.method not in ('vector', 'attitude'):
            notes.append(f'a {self.method} fit does not determine the rotation: R is a gauge '
                         'choice, not the mounting')
        if self.method == 'attitude' and is_orsted(self.model):
            notes.append("an Ørsted fit in operation calibrates into the sensor's own "
                         'orthogonal frame (R here is that gauge): the mounting to the body '
                         'is the rotation under mounting')
        return {
            'soft_iron': [[_num(v) for v in row] for row in split.soft_iron],
            'rotation': [[_num(v) for v in row] for row in split.rotation],
            'rotation_quaternion_xyzw': None if quaternion is None
            else [_num(v) for v in quaternion],
            'rotation_rpy_rad': None if rpy is None else [_num(v) for v in rpy],
            'rotation_note': '; '.join(notes),
        }


def _finite_or_none(value: Any) -> Any:
    """Return ``value`` with every non-finite float replaced by None (lists, dicts within)."""
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _num(value) -> Optional[float]:
    value = float(value)
    return value if math.isfinite(value) else None


#: What the coefficients are relative to when no certificate is given, by reference kind.
RELATIVE_NOTE = {
    'coil': "offsets include the coil's residual field; scales are relative to the coil "
            'constants',
    'scalar': "scales are relative to the reference's accuracy (the scalar magnetometer's "
              'absolute error, or the field modulus given)',
}

_MODULUS_METHODS = ('scalar', 'thin_shell_bisection', 'orsted')


def reference_kind(result: CalibrationResult) -> str:
    """Return ``'coil'`` for a vector fit, ``'scalar'`` for a modulus fit."""
    return 'scalar' if result.method in _MODULUS_METHODS else 'coil'


#: What a fit in operation's coefficients are relative to.
ATTITUDE_NOTE = ('scales and the mounting are relative to the field model (its error: '
                 'crustal field, diurnal variation) and to the attitude (its bias); offsets '
                 "include the vehicle's static field")


def relative_note(result: CalibrationResult) -> str:
    """Return the plain statement of what an uncertified calibration is relative to."""
    if result.method == 'attitude':
        return 'the coefficients are relative to the reference: ' + ATTITUDE_NOTE
    return ('the coefficients are relative to the reference: '
            + RELATIVE_NOTE[reference_kind(result)])
