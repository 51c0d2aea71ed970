"""The spacecraft of the orbit scenario: its sensors' readings as pure functions (SI units).

Built on :mod:`.orbit_model` (orbit, Sun, eclipses, field, attitude, frames) and on the
sensor config of :mod:`magcal_node.sensor.model` (eq. 3-7 of the seed). At each reading
``k`` (time ``start + k * period``):

- **Star camera**: the attitude, camera -> TEME, turned by a white rotation error of
  ``camera_noise_arcsec`` rms per axis in the camera frame: ``q_meas = q_true * exp(n)``.
- **Fluxgate** (raw, sensor frame [T])::

      B_cam = R(q_true)^T (B_igrf + B_crustal + B_external)
      raw   = S(t) P R B_cam + b(t) + C I(t) + d(t) + nonlinearity + noise, quantized

  with ``S(t)``, ``b(t)`` eq. 7 of the sensor config (temperatures below, ``t`` seconds
  since the session's start), ``R`` its ``misalignment_rad`` (the magnetometer-to-camera
  angles), ``C`` the magnetorquer coupling (3x3 [T/A], column k channel k), ``I(t)`` the
  three magnetorquer currents [A], and ``d(t) = drift_offset_T_per_s * (t - drift_start_s)``
  after ``drift_start_s`` (an injected drift; zero by default).
- **Overhauser** (``scalar_field``): ``|B_igrf + B_crustal + B_external| + noise`` (on its
  boom: no stray field, no attitude).
- **Temperatures**: the sensor head and the electronics follow the air of their zone with the
  sensor config's two time constants (first order); the air is ``sunlit_*_C`` in sunlight and
  ``eclipse_*_C`` in the Earth's shadow, so the temperatures cycle with the orbit's eclipses.
- **Magnetorquers**: three channels, each piecewise constant: a new level uniform in
  ``+-magnetorquer_max_A`` (zero one time in five) after a dwell uniform in
  ``magnetorquer_dwell_s``, seeded.

The noise of every stream is drawn in blocks of :data:`NOISE_BLOCK` readings, keyed by
``(rng_seed, stream, block)``: the same readings whatever chunks they are asked for in.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from magcal_node.calibration.models.geometry import nonorthogonality_matrix, rotation_matrix_zyx
from magcal_node.sensor.model import SensorConfig
from .orbit_model import OrbitModel

#: Readings per block of seeded noise.
NOISE_BLOCK = 3600
#: Noise streams.
FIELD, SCALAR, CAMERA, TEMPERATURE, CURRENT = range(5)
ARCSEC = math.pi / (180.0 * 3600.0)


@dataclass(frozen=True)
class SpacecraftConfig:
    """The spacecraft beyond its fluxgate: camera, Overhauser, thermal, magnetorquers, drift."""

    camera_noise_arcsec: float = 3.0
    scalar_noise_T: float = 0.1e-9
    magnetorquer_coupling_T_per_A: Sequence[float] = field(default_factory=lambda: (
        0.9e-6, -0.3e-6, 0.2e-6,
        0.4e-6, 1.2e-6, -0.5e-6,
        -0.2e-6, 0.6e-6, 0.8e-6))
    magnetorquer_max_A: float = 0.1
    magnetorquer_dwell_s: Sequence[float] = (10.0, 120.0)
    sunlit_sensor_C: float = 26.0
    eclipse_sensor_C: float = 6.0
    sunlit_electronics_C: float = 24.0
    eclipse_electronics_C: float = 14.0
    drift_start_s: float = 0.0
    drift_offset_T_per_s: Sequence[float] = (0.0, 0.0, 0.0)
    rng_seed: int = 0

    def __post_init__(self) -> None:
        """Check the values (ValueError naming the bad one)."""
        if len(self.magnetorquer_coupling_T_per_A) != 9:
            raise ValueError('magnetorquer_coupling_T_per_A needs 9 values (3x3, row-major)')
        if len(self.drift_offset_T_per_s) != 3:
            raise ValueError('drift_offset_T_per_s needs 3 values')
        lo, hi = self.magnetorquer_dwell_s
        if not 0.0 < lo <= hi:
            raise ValueError('magnetorquer_dwell_s must be 0 < min <= max [s]')
        for name in ('camera_noise_arcsec', 'scalar_noise_T', 'magnetorquer_max_A'):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f'{name} must not be negative')

    @property
    def coupling(self) -> NDArray[np.float64]:
        """Return the magnetorquer coupling matrix C (3x3) [T/A]."""
        return np.asarray(self.magnetorquer_coupling_T_per_A, dtype=float).reshape(3, 3)


@dataclass(frozen=True)
class OrbitReadings:
    """What the spacecraft measures at a run of readings, and the truth behind it."""

    time: NDArray[np.float64]                  # Unix time [s]
    raw: NDArray[np.float64]                   # (N, 3) fluxgate [T]
    scalar: NDArray[np.float64]                # (N,) Overhauser [T]
    attitude: NDArray[np.float64]              # (N, 4) star camera xyzw, camera -> TEME
    field_model: NDArray[np.float64]           # (N, 3) IGRF in TEME [T]
    temperature_sensor: NDArray[np.float64]    # (N,) [degC]
    temperature_electronics: NDArray[np.float64]
    current: NDArray[np.float64]               # (N, 3) magnetorquers [A]
    field_true: NDArray[np.float64]            # (N, 3) TEME [T]
    attitude_true: NDArray[np.float64]         # (N, 4)
    eclipse: NDArray[np.bool_]
    altitude_m: NDArray[np.float64]


def _block_noise(seed: int, stream: int, k0: int, k1: int, width: int) -> NDArray[np.float64]:
    """Return standard normal noise (k1 - k0, width) of readings k0..k1-1 of ``stream``."""
    out = np.empty((k1 - k0, width))
    block = k0 // NOISE_BLOCK
    while block * NOISE_BLOCK < k1:
        lo, hi = block * NOISE_BLOCK, (block + 1) * NOISE_BLOCK
        draws = np.random.default_rng([seed, stream, block]).standard_normal((NOISE_BLOCK,
                                                                              width))
        a, b = max(lo, k0), min(hi, k1)
        out[a - k0:b - k0] = draws[a - lo:b - lo]
        block += 1
    return out


def follow_air(times: NDArray[np.float64], start_C: float, tau_s: float,
               boundaries: NDArray[np.float64], air: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return a first-order approach to piecewise-constant air at ``times`` [s].

    ``air[j]`` holds on ``[boundaries[j], boundaries[j + 1])`` (the last to the end); the
    temperature is ``start_C`` at ``boundaries[0]``; ``tau_s = 0`` keeps it constant.
    """
    if tau_s <= 0.0:
        return np.full(times.shape, float(start_C))
    at_boundary = np.empty(len(boundaries))
    at_boundary[0] = start_C
    for j in range(1, len(boundaries)):
        span = boundaries[j] - boundaries[j - 1]
        at_boundary[j] = air[j - 1] + (at_boundary[j - 1] - air[j - 1]) * math.exp(-span / tau_s)
    seg = np.clip(np.searchsorted(boundaries, times, side='right') - 1, 0, len(boundaries) - 1)
    return air[seg] + (at_boundary[seg] - air[seg]) * np.exp(-(times - boundaries[seg]) / tau_s)


class Spacecraft:
    """A session's spacecraft: readings ``k0..k1-1`` on demand (see the module docstring)."""

    def __init__(self, orbit: OrbitModel, sensor: SensorConfig, craft: SpacecraftConfig,
                 start_unix_s: float, readings: int, period_s: float = 1.0) -> None:
        """Prepare the session: its eclipses (thermal program) and magnetorquer program."""
        if readings < 1 or not period_s > 0.0:
            raise ValueError('a session needs at least one reading and a positive period')
        self.orbit, self.sensor, self.craft = orbit, sensor, craft
        self.start_unix_s, self.readings, self.period_s = start_unix_s, readings, period_s
        self._pr = (nonorthogonality_matrix(sensor.nonorthogonality_rad)
                    @ rotation_matrix_zyx(sensor.misalignment_rad))
        # The eclipses at 1 s over the session: the air's program of each zone.
        grid = np.arange(0.0, readings * period_s + 1.0, 1.0)
        dark = orbit.state(start_unix_s + grid).eclipse
        change = np.flatnonzero(np.diff(dark.astype(np.int8))) + 1
        self.boundaries = np.concatenate([[0.0], grid[change]])
        self.dark = dark[np.concatenate([[0], change])]
        self.eclipse_fraction = float(np.mean(dark))
        self._current_program = self._magnetorquer_program(readings * period_s)

    def _magnetorquer_program(self, duration_s: float):
        """Return per channel (switch times [s], levels [A]) over ``duration_s``."""
        craft = self.craft
        rng = np.random.default_rng([craft.rng_seed, 90 + CURRENT])
        programs = []
        lo, hi = craft.magnetorquer_dwell_s
        for _ in range(3):
            times, levels, t = [], [], 0.0
            while t <= duration_s:
                times.append(t)
                level = rng.uniform(-1.0, 1.0) * craft.magnetorquer_max_A
                levels.append(0.0 if rng.uniform() < 0.2 else level)
                t += rng.uniform(lo, hi)
            programs.append((np.array(times), np.array(levels)))
        return programs

    def true_temperatures(self, t_s: NDArray[np.float64]):
        """Return (sensor, electronics) true temperatures [degC] at session times ``t_s``."""
        s, c = self.sensor, self.craft
        air_s = np.where(self.dark, c.eclipse_sensor_C, c.sunlit_sensor_C)
        air_a = np.where(self.dark, c.eclipse_electronics_C, c.sunlit_electronics_C)
        ts = follow_air(t_s, s.temperature_C, s.temperature_time_constant_s, self.boundaries,
                        air_s) + s.temperature_drift_C_per_s * t_s
        ta = follow_air(t_s, s.electronics_temperature_C,
                        s.electronics_temperature_time_constant_s, self.boundaries, air_a) \
            + s.electronics_temperature_drift_C_per_s * t_s
        return ts, ta

    def currents(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the three channels (N, 3) [A] at session times ``t_s``."""
        out = np.empty((len(t_s), 3))
        for k, (times, levels) in enumerate(self._current_program):
            out[:, k] = levels[np.clip(np.searchsorted(times, t_s, side='right') - 1, 0,
                                       len(levels) - 1)]
        return out

    def readings_between(self, k0: int, k1: int) -> OrbitReadings:
        """Return readings ``k0 .. k1 - 1`` (0 <= k0 < k1 <= readings)."""
        if not 0 <= k0 < k1 <= self.readings:
            raise ValueError(f'readings {k0}..{k1} outside 0..{self.readings}')
        s, c = self.sensor, self.craft
        seed = c.rng_seed
        t_s = np.arange(k0, k1) * self.period_s
        unix = self.start_unix_s + t_s
        state = self.orbit.state(unix)
        model = self.orbit.field_model(state)
        true = model + self.orbit.model_error_field(state)
        q_true = self.orbit.attitude(state)
        rot_true = Rotation.from_quat(q_true)
        b_cam = rot_true.inv().apply(true)
        ts, ta = self.true_temperatures(t_s)
        ref = s.reference_temperature_C
        d_s, d_a = (ts - ref)[:, None], (ta - ref)[:, None]
        sens = (np.asarray(s.sensitivity) + np.asarray(s.sensitivity_tempco_electronics_per_C)
                * d_a + np.asarray(s.sensitivity_tempco_per_C) * d_s
                + np.asarray(s.sensitivity_drift_per_s) * t_s[:, None])
        offset = (np.asarray(s.offset_T) + np.asarray(s.offset_tempco_T_per_C) * d_a
                  + np.asarray(s.offset_drift_T_per_s) * t_s[:, None])
        offset = offset + np.outer(np.maximum(t_s - c.drift_start_s, 0.0),
                                   np.asarray(c.drift_offset_T_per_s, dtype=float))
        y = sens * (b_cam @ self._pr.T)
        current = self.currents(t_s)
        raw = y + offset + current @ c.coupling.T
        if s.nonlinearity_T > 0.0:
            raw = raw + s.nonlinearity_T * (y / s.full_scale_T) ** 3
        raw = raw + s.noise_T * _block_noise(seed, FIELD, k0, k1, 3)
        if s.quantization_T > 0.0:
            raw = s.quantization_T * np.round(raw / s.quantization_T)
        scalar = (np.linalg.norm(true, axis=1)
                  + c.scalar_noise_T * _block_noise(seed, SCALAR, k0, k1, 1)[:, 0])
        camera = (rot_true * Rotation.from_rotvec(
            c.camera_noise_arcsec * ARCSEC * _block_noise(seed, CAMERA, k0, k1, 3))).as_quat()
        temp_noise = s.temperature_noise_C * _block_noise(seed, TEMPERATURE, k0, k1, 2)
        return OrbitReadings(unix, raw, scalar, camera, model, ts + temp_noise[:, 0],
                             ta + temp_noise[:, 1], current, true, q_true, state.eclipse,
                             state.altitude_m)
