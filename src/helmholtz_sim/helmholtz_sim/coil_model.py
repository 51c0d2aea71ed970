"""Physics of a three-axis Helmholtz coil with an Earth-field compensation loop (SI units).

The field produced at the sensor, in the coil frame, at sim time ``t`` [s] is::

    B(t) = A c(t) + r(t) + n(t)                                      [T]

    A    = P_c^T diag(1 + 1e-6 * e)        coil constants and axes
    c(t) = command, lagged by the current loop (first order, time constant tau)
    r(t) = r0 + a * sin(2 pi t / T_r + phi) + w(t)    residual Earth field
    n(t) ~ N(0, sigma^2) per axis and tick            field noise

- ``e`` [ppm] are the coil-constant errors of the three axes: an axis commanded to 1 T
  makes ``1 + 1e-6 e`` T.
- ``P_c`` is the seed's eq. 6 matrix (:func:`magcal_node.calibration.models.geometry.
  nonorthogonality_matrix`) of the coil's small axis angles ``u_c`` [rad]. Its rows are the
  unit vectors of the three coil axes in the (orthonormal) coil frame, so a current pattern
  ``c`` makes ``P_c^T c``. The x axis defines the frame, the y axis lies in the xy plane.
- The current loop follows a new command exponentially: per tick of ``dt`` the commanded
  field moves by ``1 - exp(-dt / tau)`` of its distance to the command (``tau = 0``: at once).
- The compensation loop leaves a residual of the Earth field: a constant ``r0`` [T], a slow
  sinusoid of amplitude ``a`` [T] and period ``T_r`` [s] (phases 0, 2pi/3, 4pi/3 on x, y, z),
  and a random walk ``w`` of ``rho`` [T/sqrt(s)] that starts at zero.

Noise and the random walk come from one ``numpy`` generator seeded by ``rng_seed``, drawn in a
fixed order per tick, so a run is reproducible tick by tick. :meth:`CoilErrors.ideal` is the
exact coil: ``B(t) = command``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magcal_node.calibration.models.geometry import nonorthogonality_matrix

Vector3 = tuple[float, float, float]


#: The coil node's parameters of its errors: x, y, z vectors, then numbers.
ERROR_VECTOR_PARAMETERS = ('coil_constant_error_ppm', 'coil_nonorthogonality_rad',
                           'residual_field_T', 'residual_drift_amplitude_T')
ERROR_SCALAR_PARAMETERS = ('residual_drift_period_s', 'residual_random_walk_T_per_sqrt_s',
                           'field_noise_T', 'coil_time_constant_s')
#: Coil node parameters whose CoilErrors field has another name.
NODE_PARAMETER_FIELDS = {'coil_time_constant_s': 'time_constant_s'}


@dataclass(frozen=True)
class CoilErrors:
    """The imperfections of the simulated coil, SI units (ppm for the coil constants)."""

    #: Relative error of each axis' coil constant [ppm].
    coil_constant_error_ppm: Vector3 = (120.0, -80.0, 50.0)
    #: Angles u1..u3 of the coil axes (seed eq. 6) [rad].
    coil_nonorthogonality_rad: Vector3 = (2.0e-4, -1.0e-4, 1.5e-4)
    #: Constant part of the residual Earth field after compensation [T].
    residual_field_T: Vector3 = (3.0e-9, -2.0e-9, 5.0e-9)
    #: Amplitude of the residual's slow sinusoidal drift, per axis [T].
    residual_drift_amplitude_T: Vector3 = (1.0e-9, 1.0e-9, 1.0e-9)
    #: Period of the residual's sinusoidal drift [s].
    residual_drift_period_s: float = 300.0
    #: Random-walk strength of the residual, per axis [T / sqrt(s)].
    residual_random_walk_T_per_sqrt_s: float = 2.0e-11
    #: White field noise, rms per axis per tick [T].
    field_noise_T: float = 2.0e-11
    #: Time constant of the current loop [s] (0: the field follows the command at once).
    time_constant_s: float = 0.01

    @classmethod
    def ideal(cls) -> CoilErrors:
        """Return the exact coil: the produced field is the command, without noise or lag."""
        return cls(coil_constant_error_ppm=(0.0, 0.0, 0.0),
                   coil_nonorthogonality_rad=(0.0, 0.0, 0.0),
                   residual_field_T=(0.0, 0.0, 0.0),
                   residual_drift_amplitude_T=(0.0, 0.0, 0.0),
                   residual_random_walk_T_per_sqrt_s=0.0,
                   field_noise_T=0.0,
                   time_constant_s=0.0)

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, Any]) -> CoilErrors:
        """Return the errors the coil node's parameters of these names give (others: default).

        The node's names are the field names, except ``coil_time_constant_s`` for
        ``time_constant_s``; names of other parameters (timing, rng_seed, ...) are ignored.
        """
        names = {f.name for f in fields(cls)}
        chosen = {}
        for name, value in parameters.items():
            field_name = NODE_PARAMETER_FIELDS.get(name, name)
            if field_name in names:
                chosen[field_name] = tuple(value) if isinstance(value, (list, tuple)) else value
        return cls(**chosen)

    def __post_init__(self) -> None:
        """Check lengths and signs, and store the vectors as float tuples."""
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (int, float)):
                if not np.isfinite(value) or value < 0.0:
                    raise ValueError(f'{f.name} must be a finite non-negative number, '
                                     f'not {value}')
                object.__setattr__(self, f.name, float(value))
                continue
            vector = np.asarray(value, dtype=float)
            if vector.shape != (3,) or not np.all(np.isfinite(vector)):
                raise ValueError(f'{f.name} must be three finite numbers, not {value!r}')
            object.__setattr__(self, f.name, tuple(float(v) for v in vector))
        if self.residual_drift_period_s <= 0.0:
            raise ValueError('residual_drift_period_s must be positive')


class CoilModel:
    """The coil stepped tick by tick: command in, field at the sensor out (see module doc)."""

    def __init__(self, errors: CoilErrors, tick_s: float, rng_seed: int = 0) -> None:
        """Build the coil for ticks of ``tick_s`` [s], with noise seeded by ``rng_seed``."""
        if not tick_s > 0.0:
            raise ValueError(f'tick_s must be positive, not {tick_s}')
        self.errors = errors
        self.tick_s = float(tick_s)
        p_coil = nonorthogonality_matrix(errors.coil_nonorthogonality_rad)
        gains = 1.0 + 1e-6 * np.asarray(errors.coil_constant_error_ppm)
        #: Field [T] per commanded tesla: column i is what axis i makes.
        self.matrix: NDArray[np.float64] = p_coil.T @ np.diag(gains)
        tau = errors.time_constant_s
        self._follow = 1.0 if tau == 0.0 else -np.expm1(-self.tick_s / tau)
        self._rng = np.random.default_rng(rng_seed)
        self._walk = np.zeros(3)
        self._current = np.zeros(3)
        self._phases = np.array([0.0, 2.0, 4.0]) * np.pi / 3.0

    def static_field(self, command_T: ArrayLike) -> NDArray[np.float64]:
        """Return ``A command`` [T]: the settled field of a command, without the residual."""
        return self.matrix @ np.asarray(command_T, dtype=float)

    def residual_deterministic(self, t_s: float) -> NDArray[np.float64]:
        """Return the residual Earth field [T] at ``t_s`` without its random walk."""
        e = self.errors
        return (np.asarray(e.residual_field_T)
                + np.asarray(e.residual_drift_amplitude_T)
                * np.sin(2.0 * np.pi * t_s / e.residual_drift_period_s + self._phases))

    def step(self, command_T: ArrayLike, t_s: float) -> NDArray[np.float64]:
        """Advance one tick to sim time ``t_s`` [s] under ``command_T`` [T]; return B [T].

        Call once per tick, in order: the lag, the random walk and the noise have state.
        """
        command = np.asarray(command_T, dtype=float)
        self._current += self._follow * (command - self._current)
        e = self.errors
        if e.residual_random_walk_T_per_sqrt_s > 0.0:
            self._walk += self._rng.normal(
                0.0, e.residual_random_walk_T_per_sqrt_s * np.sqrt(self.tick_s), 3)
        field = self.matrix @ self._current + self.residual_deterministic(t_s) + self._walk
        if e.field_noise_T > 0.0:
            field += self._rng.normal(0.0, e.field_noise_T, 3)
        return field
