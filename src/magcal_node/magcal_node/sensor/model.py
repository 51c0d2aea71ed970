"""Error model of a simulated three-axis fluxgate magnetometer (SI units, no ROS).

The forward model is the seed's eq. 3-7 (Orsted) read forwards. For a field ``B`` [T] in the
coil frame, sampled at sim time ``t`` [s] (seconds since sim time 0)::

    T_S = T_amb + (temperature_C - T_amb) * exp(-t / tau_S)
          + temperature_drift_C_per_s * t                               sensor [degC]
    T_A = T_amb + (electronics_temperature_C - T_amb) * exp(-t / tau_A)
          + electronics_temperature_drift_C_per_s * t                   electronics [degC]
    dS  = T_S - reference_temperature_C,   dA = T_A - reference_temperature_C

    S_i = sensitivity_i + SA_i dA + SS_i dS + St_i t                      eq. 7
    b_i = offset_T_i + bA_i dA + bt_i t                                   eq. 7

    y   = S P R B                                                         eq. 3-6
    raw = y + nonlinearity_T * (y / full_scale_T)**3 + b + n,   n ~ N(0, noise_T**2)
    raw = quantization_T * round(raw / quantization_T)        (when quantization_T > 0)

where ``T_amb`` is ``ambient_temperature_C`` and ``tau_S``, ``tau_A`` are
``temperature_time_constant_s`` and ``electronics_temperature_time_constant_s`` (a first-order
approach to the ambient; a time constant of 0 means none: the exponential term is then the
constant start offset). Temperatures that are affine in ``t`` make ``dS``, ``dA`` and ``t``
collinear, so to make the eq. 7 terms separable give the two time constants different values.
Further, ``S = diag(S_1, S_2, S_3)`` (raw tesla per tesla, 1 is ideal), ``P`` the eq. 6 matrix of
``nonorthogonality_rad`` = (u1, u2, u3) (:func:`~magcal_node.calibration.models.geometry.
nonorthogonality_matrix`) and ``R = Rz(rz) Ry(ry) Rx(rx)`` of ``misalignment_rad`` =
(rx, ry, rz) (:func:`~magcal_node.calibration.models.geometry.rotation_matrix_zyx`), which takes a
coil-frame vector into the sensor's orthonormal frame. ``SA`` is
``sensitivity_tempco_electronics_per_C``, ``SS`` ``sensitivity_tempco_per_C``, ``St``
``sensitivity_drift_per_s``, ``bA`` ``offset_tempco_T_per_C`` and ``bt``
``offset_drift_T_per_s``; the tempcos are absolute (added to ``S_i``, as in eq. 7), which
for ``S_i`` near 1 is the same as relative. The cubic non-linearity is ``nonlinearity_T`` [T]
at a full-scale component. The temperature readings are ``T_S`` and ``T_A`` plus white noise
of ``temperature_noise_C`` [degC] rms.

The noise of a reading is a function of ``rng_seed`` and the reading's sim time: independent
from one time to another, and the same whenever that time is read again. So what a driver
publishes does not depend on when it joined the simulation or which readings it saw before,
and a simulated session with a given rng_seed is reproducible.

Thermal chamber: :meth:`SensorModel.set_chamber` gives a zone (``'sensor'`` or
``'electronics'``) a program of chamber air setpoints, each from its stamp on. That zone's
temperature then approaches the piecewise-constant air temperature with its time constant,
starting from the config's start value at ``t = 0`` (the air before the first setpoint is
``T_amb``), instead of the fixed ``T_amb``; the linear drift is still added. A time constant of
0 keeps the zone decoupled (constant), as without a chamber.

The calibration truth (:func:`calibration_truth`) is the inverse in the calibration's form
``calibrated = M (raw - b)`` at the reference conditions (``t = 0``, ``T_S = T_A =
reference_temperature_C``), without noise and non-linearity::

    M = (S0 P R)^-1,   b = offset_T            (S0 = diag(sensitivity))

A scalar calibration cannot see ``R`` (``|R B| = |B|``); its truth is ``(S0 P)^-1``
(:attr:`CalibrationTruth.matrix_intrinsic`). The defaults (:data:`DEFAULT_CONFIG`, the same
as ``config/sensor_lemi011b.yaml``) are those of a LEMI-011B-class fluxgate.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
import math
import pathlib
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
import yaml

from ..calibration.errors import MagcalError
from ..calibration.models.geometry import nonorthogonality_matrix, rotation_matrix_zyx

Vector3 = tuple[float, float, float]


class SensorConfigError(MagcalError, ValueError):
    """A sensor configuration that is missing, malformed, or names an unknown key."""


def _vec(*values: float) -> Any:
    """Return a dataclass field defaulting to the 3-vector ``values``."""
    return field(default=tuple(float(v) for v in values))


@dataclass(frozen=True)
class SensorConfig:
    """Parameters of the simulated magnetometer; every key of a sensor YAML file is a field.

    Units are in the names: ``_T`` tesla, ``_rad`` radian, ``_C`` degree Celsius, ``_s``
    seconds; ``sensitivity`` is raw tesla per tesla (1 is ideal).
    """

    offset_T: Vector3 = _vec(150e-9, -90e-9, 60e-9)
    sensitivity: Vector3 = _vec(1.0012, 0.9991, 1.0005)
    nonorthogonality_rad: Vector3 = _vec(1.2e-3, -0.8e-3, 0.5e-3)
    misalignment_rad: Vector3 = _vec(1.0e-3, -2.0e-3, 1.5e-3)
    noise_T: float = 0.1e-9
    nonlinearity_T: float = 2.0e-9
    full_scale_T: float = 65e-6
    quantization_T: float = 10e-12
    offset_tempco_T_per_C: Vector3 = _vec(0.1e-9, -0.1e-9, 0.05e-9)
    sensitivity_tempco_per_C: Vector3 = _vec(20e-6, 15e-6, 25e-6)
    sensitivity_tempco_electronics_per_C: Vector3 = _vec(5e-6, -4e-6, 3e-6)
    offset_drift_T_per_s: Vector3 = _vec(0.0, 0.0, 0.0)
    sensitivity_drift_per_s: Vector3 = _vec(0.0, 0.0, 0.0)
    reference_temperature_C: float = 20.0
    temperature_C: float = 20.0
    electronics_temperature_C: float = 20.0
    temperature_drift_C_per_s: float = 0.0
    electronics_temperature_drift_C_per_s: float = 0.0
    ambient_temperature_C: float = 20.0
    temperature_time_constant_s: float = 0.0
    electronics_temperature_time_constant_s: float = 0.0
    temperature_noise_C: float = 0.01
    rng_seed: int = 0

    def __post_init__(self) -> None:
        """Check every value; raise :class:`SensorConfigError` naming the bad key."""
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == 'rng_seed':
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise SensorConfigError(f'sensor config: rng_seed must be an integer, '
                                            f'not {value!r}')
                object.__setattr__(self, 'rng_seed', int(value))
            elif isinstance(f.default, tuple):
                object.__setattr__(self, f.name, _as_vector(f.name, value))
            else:
                object.__setattr__(self, f.name, _as_number(f.name, value))
        for name in ('noise_T', 'nonlinearity_T', 'quantization_T', 'temperature_noise_C',
                     'temperature_time_constant_s', 'electronics_temperature_time_constant_s'):
            if getattr(self, name) < 0.0:
                raise SensorConfigError(f'sensor config: {name} must not be negative')
        if self.full_scale_T <= 0.0:
            raise SensorConfigError('sensor config: full_scale_T must be positive')
        if any(s == 0.0 for s in self.sensitivity):
            raise SensorConfigError('sensor config: a sensitivity of 0 makes an axis blind')
        _, u2, u3 = self.nonorthogonality_rad
        if math.sin(u2) ** 2 + math.sin(u3) ** 2 >= 1.0:
            raise SensorConfigError('sensor config: nonorthogonality_rad u2, u3 leave no room '
                                    'for a z axis (sin(u2)^2 + sin(u3)^2 must be < 1)')

    @classmethod
    def keys(cls) -> list[str]:
        """Return the keys a sensor YAML file may hold."""
        return [f.name for f in fields(cls)]

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None,
                     source: str = 'sensor config') -> SensorConfig:
        """Build a config from a mapping; keys left out keep their defaults."""
        if values is None:
            values = {}
        if not isinstance(values, Mapping):
            raise SensorConfigError(f'{source}: expected a mapping of keys to values, '
                                    f'not {type(values).__name__}')
        known = cls.keys()
        for key in values:
            if key not in known:
                raise SensorConfigError(f'{source}: unknown key {key!r}; known keys: '
                                        f'{", ".join(known)}')
        try:
            return cls(**dict(values))
        except SensorConfigError as err:
            raise SensorConfigError(str(err).replace('sensor config', source, 1)) from None

    def ideal(self) -> SensorConfig:
        """Return this config without noise, non-linearity and quantization (same rng_seed)."""
        return replace(self, noise_T=0.0, nonlinearity_T=0.0, quantization_T=0.0,
                       temperature_noise_C=0.0)


def _as_number(name: str, value: Any) -> float:
    """Return ``value`` as a finite float or raise naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise SensorConfigError(f'sensor config: {name} must be a number, not {value!r}')
    number = float(value)
    if not math.isfinite(number):
        raise SensorConfigError(f'sensor config: {name} must be finite, not {value!r}')
    return number


def _as_vector(name: str, value: Any) -> Vector3:
    """Return ``value`` as three finite floats or raise naming ``name``."""
    if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
        raise SensorConfigError(f'sensor config: {name} must be a list of 3 numbers, '
                                f'not {value!r}')
    if len(value) != 3:
        raise SensorConfigError(f'sensor config: {name} must have 3 values (x, y, z), '
                                f'not {len(value)}')
    x, y, z = (_as_number(f'{name}[{i}]', v) for i, v in enumerate(value))
    return (x, y, z)


#: The documented defaults (a LEMI-011B-class fluxgate); equal to config/sensor_lemi011b.yaml.
DEFAULT_CONFIG = SensorConfig()


def load_sensor_config(path: str | pathlib.Path | None) -> SensorConfig:
    """Load a sensor YAML file (``yaml.safe_load``); ``None`` or ``''`` gives the defaults."""
    if path is None or str(path) == '':
        return DEFAULT_CONFIG
    file = pathlib.Path(path)
    try:
        text = file.read_text(encoding='utf-8')
    except OSError as err:
        raise SensorConfigError(f'cannot read sensor config {str(file)!r}: '
                                f'{err.strerror or err}') from None
    try:
        values = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise SensorConfigError(f'sensor config {str(file)!r} is not valid YAML: {err}') \
            from None
    return SensorConfig.from_mapping(values, source=f'sensor config {str(file)!r}')


@dataclass(frozen=True)
class CalibrationTruth:
    """What a perfect calibration of a :class:`SensorConfig` finds (see the module doc)."""

    #: ``(S0 P R)^-1``: raw minus offset to the field in the coil frame (dimensionless).
    matrix: NDArray[np.float64]
    #: ``b0`` [T].
    offset: NDArray[np.float64]
    #: ``(S0 P)^-1``: what a scalar calibration can see (sensor's orthonormal frame).
    matrix_intrinsic: NDArray[np.float64]
    #: ``R``: coil frame to the sensor's orthonormal frame.
    rotation: NDArray[np.float64]
    #: Reference temperature of sensor and electronics [degC] and reference epoch [s].
    reference_temperature_C: float
    reference_time_s: float
    #: The eq. 8 model vector by name (b0_i [T], S0_i [1], u_i [rad], bA_i [T/degC],
    #: bt_i [T/s], SA_i [1/degC], SS_i [1/degC], St_i [1/s]), i = 1..3.
    parameters: dict[str, float]

    def parameters_at(self, names: Sequence[str], reference_time_s: float) -> NDArray[np.float64]:
        """Return the eq. 8 parameters ``names`` referred to the epoch ``reference_time_s`` [s].

        A fit refers b0 and S0 to its own reference epoch, where the linear drifts bt and St
        have moved them (the temperature reference stays the sensor's).
        """
        values = []
        for name in names:
            group, axis = name.split('_')
            value = self.parameters[name]
            if group in ('b0', 'S0'):
                drift = 'bt' if group == 'b0' else 'St'
                value += self.parameters[f'{drift}_{axis}'] * (reference_time_s
                                                               - self.reference_time_s)
            values.append(value)
        return np.array(values)


def calibration_truth(config: SensorConfig) -> CalibrationTruth:
    """Return the calibration truth of ``config`` at its reference conditions."""
    s0 = np.diag(config.sensitivity)
    p = nonorthogonality_matrix(config.nonorthogonality_rad)
    r = rotation_matrix_zyx(config.misalignment_rad)
    groups = (('b0', config.offset_T), ('S0', config.sensitivity),
              ('u', config.nonorthogonality_rad), ('bA', config.offset_tempco_T_per_C),
              ('bt', config.offset_drift_T_per_s),
              ('SA', config.sensitivity_tempco_electronics_per_C),
              ('SS', config.sensitivity_tempco_per_C), ('St', config.sensitivity_drift_per_s))
    parameters = {f'{name}_{i + 1}': float(v) for name, values in groups
                  for i, v in enumerate(values)}
    return CalibrationTruth(matrix=np.linalg.inv(s0 @ p @ r),
                            offset=np.array(config.offset_T),
                            matrix_intrinsic=np.linalg.inv(s0 @ p), rotation=r,
                            reference_temperature_C=config.reference_temperature_C,
                            reference_time_s=0.0, parameters=parameters)


@dataclass(frozen=True)
class Temperatures:
    """Temperature readings [degC] of the sensor head and the electronics."""

    sensor_C: float
    electronics_C: float


#: The simulation's noise streams (the second word of their generators' keys): the
#: magnetometer's field and temperature readings, and the scalar reference's.
FIELD_NOISE, TEMPERATURE_NOISE, SCALAR_REFERENCE_NOISE = 0, 1, 2


def noise_generator(rng_seed: int, stream: int, t_s: float) -> np.random.Generator:
    """Return the generator of ``stream``'s noise at sim time ``t_s`` [s] (to the ns).

    The one keying of the simulation's noise (module docstring): the same for the same rng_seed,
    stream and time, whatever was drawn before; independent from one time to another.
    """
    stamp_ns = int(round(t_s * 1e9)) % (1 << 64)
    return np.random.default_rng([rng_seed, stream, stamp_ns])


class SensorModel:
    """The forward model of the module docstring, with seeded noise."""

    def __init__(self, config: SensorConfig = DEFAULT_CONFIG) -> None:
        """Precompute ``P R``; the noise is keyed by ``config.rng_seed`` (module docstring)."""
        self.config = config
        self._pr = (nonorthogonality_matrix(config.nonorthogonality_rad)
                    @ rotation_matrix_zyx(config.misalignment_rad))
        if config.rng_seed < 0:
            raise SensorConfigError(f'sensor config: rng_seed must not be negative, not '
                                    f'{config.rng_seed}')
        c = config
        self._s0 = np.array(c.sensitivity)
        self._ss = np.array(c.sensitivity_tempco_per_C)
        self._sa = np.array(c.sensitivity_tempco_electronics_per_C)
        self._st = np.array(c.sensitivity_drift_per_s)
        self._b0 = np.array(c.offset_T)
        self._ba = np.array(c.offset_tempco_T_per_C)
        self._bt = np.array(c.offset_drift_T_per_s)
        #: Chamber programs per zone: sorted (stamp [s], air setpoint [degC]).
        self._chamber: dict[str, list[tuple[float, float]]] = {'sensor': [], 'electronics': []}

    @property
    def field_variance_T2(self) -> float:
        """Return the variance of a raw reading per axis [T^2]: noise and quantization."""
        c = self.config
        return c.noise_T ** 2 + c.quantization_T ** 2 / 12.0

    @property
    def temperature_variance_C2(self) -> float:
        """Return the variance of a temperature reading [degC^2]."""
        return self.config.temperature_noise_C ** 2

    def set_chamber(self, zone: str, stamp_s: float, setpoint_C: float) -> None:
        """Set the chamber air of ``zone`` ('sensor' or 'electronics') [degC] from ``stamp_s``.

        Setpoints may come in any order; one at an existing stamp replaces it.
        """
        if zone not in self._chamber:
            raise ValueError(f"zone must be 'sensor' or 'electronics', not {zone!r}")
        program = [(t, v) for t, v in self._chamber[zone] if t != float(stamp_s)]
        program.append((float(stamp_s), float(setpoint_C)))
        program.sort()
        self._chamber[zone] = program

    def true_temperatures(self, t_s: float) -> Temperatures:
        """Return the true sensor and electronics temperatures at sim time ``t_s`` [s]."""
        c = self.config
        return Temperatures(
            _follow(c.temperature_C, c.ambient_temperature_C, c.temperature_time_constant_s,
                    self._chamber['sensor'], t_s) + c.temperature_drift_C_per_s * t_s,
            _follow(c.electronics_temperature_C, c.ambient_temperature_C,
                    c.electronics_temperature_time_constant_s, self._chamber['electronics'],
                    t_s)
            + c.electronics_temperature_drift_C_per_s * t_s)

    def sensitivity(self, t_s: float) -> NDArray[np.float64]:
        """Return ``S_i`` of eq. 7 at sim time ``t_s`` [s] (raw tesla per tesla)."""
        temps = self.true_temperatures(t_s)
        ref = self.config.reference_temperature_C
        return (self._s0 + self._sa * (temps.electronics_C - ref)
                + self._ss * (temps.sensor_C - ref) + self._st * t_s)

    def offset(self, t_s: float) -> NDArray[np.float64]:
        """Return ``b_i`` of eq. 7 at sim time ``t_s`` [s] [T]."""
        temps = self.true_temperatures(t_s)
        ref = self.config.reference_temperature_C
        return self._b0 + self._ba * (temps.electronics_C - ref) + self._bt * t_s

    def effective_calibration(self, t_s: float
                              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return ``(M, b)`` with ``B = M (raw - b)`` at sim time ``t_s`` (no noise)."""
        return np.linalg.inv(np.diag(self.sensitivity(t_s)) @ self._pr), self.offset(t_s)

    def raw(self, field_T: ArrayLike, t_s: float) -> NDArray[np.float64]:
        """Return one raw reading [T] of the field ``field_T`` [T] at sim time ``t_s`` [s].

        The noise (when ``noise_T > 0``) is the draw of ``rng_seed`` for time ``t_s``.
        """
        c = self.config
        y = self.sensitivity(t_s) * (self._pr @ np.asarray(field_T, dtype=float))
        raw = y + self.offset(t_s)
        if c.nonlinearity_T > 0.0:
            raw += c.nonlinearity_T * (y / c.full_scale_T) ** 3
        if c.noise_T > 0.0:
            raw += noise_generator(c.rng_seed, FIELD_NOISE, t_s).normal(0.0, c.noise_T, 3)
        if c.quantization_T > 0.0:
            raw = c.quantization_T * np.round(raw / c.quantization_T)
        return raw

    def temperatures(self, t_s: float) -> Temperatures:
        """Return the temperature readings at sim time ``t_s`` [s], with their noise."""
        true = self.true_temperatures(t_s)
        sigma = self.config.temperature_noise_C
        if sigma == 0.0:
            return true
        rng = noise_generator(self.config.rng_seed, TEMPERATURE_NOISE, t_s)
        ns, na = rng.normal(0.0, sigma, 2)
        return Temperatures(true.sensor_C + float(ns), true.electronics_C + float(na))


def _approach(start: float, ambient: float, tau: float, t_s: float) -> float:
    """Return a first-order approach from ``start`` to ``ambient`` (``tau = 0``: none)."""
    if tau == 0.0:
        return start
    return ambient + (start - ambient) * math.exp(-t_s / tau)


def _follow(start: float, ambient: float, tau: float, program: list[tuple[float, float]],
            t_s: float) -> float:
    """Return a first-order approach to a piecewise-constant air temperature at ``t_s``.

    The air is ``ambient`` until the first setpoint of ``program`` and each setpoint from its
    stamp on; the temperature is ``start`` at ``t = 0``. Without a program (or ``tau = 0``)
    this is :func:`_approach`.
    """
    if not program or tau == 0.0:
        return _approach(start, ambient, tau, t_s)
    temperature, since, air = start, 0.0, ambient
    for stamp, setpoint in program:
        if stamp >= t_s:
            break
        if stamp > since:
            temperature = air + (temperature - air) * math.exp(-(stamp - since) / tau)
            since = stamp
        air = setpoint
    return air + (temperature - air) * math.exp(-max(t_s - since, 0.0) / tau)


class SampleGrid:
    """Sample-and-hold resampling of a stamped signal onto the sim-time grid ``k * period``.

    The sample at grid time ``g`` takes the latest input value whose stamp is ``<= g``. Each
    :meth:`push` returns the grid samples that the new input completes: those after the
    previous input up to and including the new stamp.

    Holding is only right when no input is missing, so a gap between two inputs longer than
    1.5 times the shortest gap seen so far counts as lost input: the grid times strictly
    inside it get no sample (counted in :attr:`dropped`) rather than a stale value. A stamp
    earlier than the previous one (sim time restarted) starts the grid afresh (counted in
    :attr:`restarts`).
    """

    def __init__(self, period_ns: int) -> None:
        """Resample onto multiples of ``period_ns`` [ns]."""
        if period_ns <= 0:
            raise ValueError(f'the sample period must be positive, not {period_ns} ns')
        self.period_ns = int(period_ns)
        self.dropped = 0
        self.restarts = 0
        self._min_gap: int | None = None
        self._last_stamp: int | None = None
        self._last_value: Any = None
        self._next = 0

    def push(self, stamp_ns: int, value: Any) -> list[tuple[int, Any]]:
        """Feed an input sampled at ``stamp_ns`` [ns]; return ``[(grid_ns, value), ...]``."""
        p = self.period_ns
        first_at_or_after = -(-stamp_ns // p) * p
        if self._last_stamp is None or stamp_ns < self._last_stamp:
            if self._last_stamp is not None:
                self.restarts += 1
            self._next = first_at_or_after
        elif stamp_ns > self._last_stamp:
            gap = stamp_ns - self._last_stamp
            if self._min_gap is not None and 2 * gap > 3 * self._min_gap:
                self.dropped += max(0, (first_at_or_after - self._next) // p)
                self._next = first_at_or_after
            self._min_gap = gap if self._min_gap is None else min(self._min_gap, gap)
        out = []
        while self._next <= stamp_ns:
            out.append((self._next, value if self._next == stamp_ns else self._last_value))
            self._next += p
        self._last_stamp, self._last_value = stamp_ns, value
        return out
