"""A simulated vehicle for fits in operation: attitudes, a field, a current and a sensor.

:func:`simulate_operation` returns an :class:`~.operation.fit.OperationData` and its truth. The
vehicle turns over many attitudes (yaw turning, roll and pitch swinging by tens of degrees,
or ``manoeuvre='level_yaw'``: yaw only), in a constant world field (ENU, IGRF-like by
default), with a current that steps between load levels (``current='steps'``), ramps
slowly (``'ramp'``: a delay it cannot determine) or stays constant (``'constant'``). The
sensor is ``raw = A B_body + b + c u(t - tau) + noise`` with ``A = M^-1``, ``M = R K``, ``R``
the mounting (an autopilot's standard orientation, in the ``'frd'`` convention of
:mod:`.mounting`, turned a little further by ``misalignment_deg``). The current's logged
samples (``current_rate_hz``) are the truth: the stray field is their linear interpolation at
``t - tau``, as the fit models it. The logged attitude carries a white error of
``attitude_std_rad`` per axis and, with ``attitude_bias_rad`` [rad] per axis, a body-frame
bias: constant, or with ``bias_period_s`` a slow sine of that amplitude and period.

The reference's correlated errors as a real flight has them (:mod:`.nuisance`), each
drawn from its prior and stated in the data as the fit's prior: ``field_error_std_T`` [T] a
constant world-frame (ENU) error of the field model per component (the field the sensor sees
is ``field_enu`` plus it, the data's field model ``field_enu``; ``field_error_T`` gives it
instead of drawing it), and ``gauss_markov_bias_rad`` [rad] per world axis a slow attitude
bias, an Ornstein-Uhlenbeck process of time constant ``gauss_markov_time_s`` [s] applied as
the drone simulator applies its AHRS bias, ``exp([e]) R`` with ``e`` world-frame. Their draws
come from a stream of their own, so a seed's other draws do not change. Pure numpy.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..models.interference import Regressor
from ..models.orientations import rotation_matrix
from .data import OperationData
from .mounting import to_body

#: A mid-latitude field in ENU [T] (east, north, up): 48 uT, inclination 65 deg.
FIELD_ENU = np.array([0.3e-6, 20.3e-6, -43.5e-6])


@dataclasses.dataclass
class OperationTruth:
    """The truth of a simulation: the calibration and the stray field's term."""

    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    coupling: NDArray[np.float64]
    delay_s: float
    mounting: NDArray[np.float64]
    mounting_name: str
    noise_std: float
    attitude: NDArray[np.float64]
    #: The Ørsted parameters (ORSTED_NAMES order) of a simulation with thermal terms.
    orsted: Optional[NDArray[np.float64]] = None
    #: The field model's constant world-frame error (3,) [T] and the world-frame attitude
    #: bias at each reading (N, 3) [rad].
    field_error: Optional[NDArray[np.float64]] = None
    attitude_bias: Optional[NDArray[np.float64]] = None

    @property
    def linear12(self) -> NDArray[np.float64]:
        """Return the truth's linear12 parameters (M row-major, b)."""
        return np.concatenate([self.matrix.ravel(), self.offset])


def simulate_operation(n: int = 20000, rate_hz: float = 50.0, rng_seed: int = 1, *,
                       noise_std: float = 100e-9, attitude_std_rad: float = 0.002,
                       attitude_bias_rad: Optional[NDArray[np.float64]] = None,
                       bias_period_s: float = 0.0,
                       offset: NDArray[np.float64] = np.array([25e-6, -12e-6, 40e-6]),
                       soft_iron: Optional[NDArray[np.float64]] = None,
                       mounting_name: str = 'YAW_45', misalignment_deg: float = 1.5,
                       coupling: NDArray[np.float64] = np.array([0.6e-6, -0.3e-6, 0.9e-6]),
                       delay_s: float = 0.12, current: str = 'steps',
                       current_rate_hz: float = 10.0, manoeuvre: str = 'tumble',
                       field_enu: NDArray[np.float64] = FIELD_ENU,
                       channel: str = 'battery_current', frame_id: str = 'sensor_mag/0',
                       thermal: Optional[dict] = None, field_error_std_T: float = 0.0,
                       field_error_T: Optional[NDArray[np.float64]] = None,
                       gauss_markov_bias_rad: Optional[NDArray[np.float64]] = None,
                       gauss_markov_time_s: float = 30.0
                       ) -> tuple[OperationData, OperationTruth]:
    """Return (data, truth) of ``n`` readings at ``rate_hz`` (see the module docstring).

    ``noise_std`` [T] per raw component; ``offset`` [T]; ``soft_iron`` K (default gains off
    by a few percent with cross terms); ``coupling`` [T/A] in the sensor frame; ``delay_s``
    [s]; ``attitude_std_rad`` per axis is also what the data say it is.

    ``thermal``: the Ørsted temperature and time terms, ``{'bA': (3,) T/degC, 'bt': (3,)
    T/s, 'SA', 'SS': (3,) relative per degC, 'St': (3,) relative per s}`` (any subset),
    with temperatures swinging by 15 degC (sensor) and 10 degC (electronics) about 20 degC
    over the run; ``truth.orsted`` then holds the Ørsted parameters (ORSTED_NAMES order).
    """
    rng = np.random.default_rng(rng_seed)
    t = np.arange(n) / rate_hz
    span = t[-1] + 1.0 / rate_hz
    if manoeuvre == 'tumble':
        yaw = 2 * np.pi * t / 37.0 + 0.6 * np.sin(2 * np.pi * t / 53.0)
        pitch = np.radians(65.0) * np.sin(2 * np.pi * t / 23.0 + 0.3)
        roll = np.radians(80.0) * np.sin(2 * np.pi * t / 17.0 + 1.1)
    elif manoeuvre == 'level_yaw':
        yaw = 2 * np.pi * t / 37.0
        pitch = roll = np.zeros(n)
    else:
        raise ValueError(f'unknown manoeuvre {manoeuvre!r}')
    truth_att = Rotation.from_euler('ZYX', np.stack([yaw, pitch, roll], axis=1))
    field_world = np.broadcast_to(np.asarray(field_enu, float), (n, 3)).copy()
    errors = np.random.default_rng([rng_seed, 2])
    field_error = (np.asarray(field_error_T, float) if field_error_T is not None
                   else errors.normal(0.0, field_error_std_T, 3))
    body = truth_att.inv().apply(field_world + field_error)
    # the current, logged at current_rate_hz from before the first to after the last reading
    tc = np.arange(-2.0, span + 2.0, 1.0 / current_rate_hz)
    if current == 'steps':
        levels = rng.uniform(2.0, 35.0, size=int(np.ceil(tc.size / 20)) + 1)
        raw_levels = np.repeat(levels, 20)[:tc.size]
        kernel = np.exp(-np.arange(8) / 2.0)
        value = np.convolve(raw_levels, kernel / kernel.sum(), mode='same')
        value += rng.normal(0.0, 0.3, tc.size)
    elif current == 'ramp':
        value = 10.0 + 10.0 * (tc - tc[0]) / (tc[-1] - tc[0])
    elif current == 'constant':
        value = np.full(tc.size, 12.0)
    else:
        raise ValueError(f'unknown current {current!r}')
    u = np.interp(t - delay_s, tc, value)
    if soft_iron is None:
        soft_iron = np.array([[1.03, 0.012, -0.008], [0.012, 0.975, 0.015],
                              [-0.008, 0.015, 1.02]])
    misalign = Rotation.from_rotvec(np.radians(misalignment_deg)
                                    * np.array([0.6, -0.64, 0.48])).as_matrix()
    mounting = misalign @ to_body(rotation_matrix(mounting_name), 'frd')
    matrix = mounting @ soft_iron
    forward = np.linalg.inv(matrix)
    temperature_sensor = temperature_electronics = None
    rows = body @ forward.T
    extra = np.zeros((n, 3))
    orsted = None
    if thermal is not None:
        temperature_sensor = 20.0 + 15.0 * np.sin(2 * np.pi * t / span - 0.5)
        temperature_electronics = 20.0 + 10.0 * np.sin(2 * np.pi * t / span + 0.7)
        dt = t - t[0]
        zero = np.zeros(3)
        groups = ('bA', 'bt', 'SA', 'SS', 'St')
        coef = {g: np.asarray(thermal.get(g, zero), float) for g in groups}
        d_a = temperature_electronics - 20.0
        d_s = temperature_sensor - 20.0
        rel = (d_a[:, None] * coef['SA'] + d_s[:, None] * coef['SS']
               + dt[:, None] * coef['St'])
        extra = rel * rows + d_a[:, None] * coef['bA'] + dt[:, None] * coef['bt']
        from ..models.orsted import ORSTED_NAMES
        from .orsted import orsted_values
        phi = np.zeros((3, 9))
        phi[:, :3] = forward
        phi[:, 3] = offset
        for j, g in enumerate(groups):
            phi[:, 4 + j] = coef[g]
        orsted, _ = orsted_values(phi, list(groups), list(ORSTED_NAMES))
    raw = (rows + extra + offset + u[:, None] * np.asarray(coupling)[None, :]
           + rng.normal(0.0, noise_std, (n, 3)))
    error = rng.normal(0.0, attitude_std_rad, (n, 3))
    if attitude_bias_rad is not None:
        bias = np.broadcast_to(np.asarray(attitude_bias_rad, float), (3,))
        if bias_period_s:
            phase = np.array([0.0, 2.1, 4.2])
            error = error + bias * np.sin(2 * np.pi * t[:, None] / bias_period_s + phase)
        else:
            error = error + bias
    logged = truth_att * Rotation.from_rotvec(error)
    world_bias = np.zeros((n, 3))
    if gauss_markov_bias_rad is not None:
        scale = np.broadcast_to(np.asarray(gauss_markov_bias_rad, float), (3,))
        decay = np.exp(-np.diff(t, prepend=t[0]) / gauss_markov_time_s)
        steps = errors.normal(0.0, 1.0, (n, 3))
        world_bias[0] = scale * steps[0]
        for i in range(1, n):
            world_bias[i] = (decay[i] * world_bias[i - 1]
                             + scale * np.sqrt(1.0 - decay[i] ** 2) * steps[i])
        logged = Rotation.from_rotvec(world_bias) * logged
    data = OperationData(
        raw=raw, time=t, attitude=logged.as_quat(), field_world=field_world,
        regressors=[Regressor(channel, '/battery_state:current', 'A', tc, value)],
        attitude_std_rad=attitude_std_rad, frame_id=frame_id,
        field_model_std_T=float(field_error_std_T),
        attitude_bias_std_rad=(0.0 if gauss_markov_bias_rad is None
                               else np.broadcast_to(np.asarray(gauss_markov_bias_rad, float),
                                                    (3,)).copy()),
        attitude_bias_time_s=(math.inf if gauss_markov_bias_rad is None
                              else float(gauss_markov_time_s)),
        temperature_sensor=temperature_sensor, temperature_electronics=temperature_electronics)
    truth = OperationTruth(matrix=matrix, offset=np.asarray(offset, float),
                           coupling=np.asarray(coupling, float), delay_s=float(delay_s),
                           mounting=mounting, mounting_name=mounting_name,
                           noise_std=float(noise_std), attitude=truth_att.as_quat(),
                           orsted=orsted, field_error=field_error, attitude_bias=world_bias)
    return data, truth
