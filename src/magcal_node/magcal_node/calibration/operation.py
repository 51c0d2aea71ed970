"""Calibration in operation: the vehicle's attitude and a field model instead of a coil.

Model per reading i (raw units: tesla, or counts)::

    raw_i = A B_i + b + sum_k c_k u_k(t_i - tau_k) + e_i,      B_i = R(q_i)^T B_world_i

``q_i`` the attitude (body to world, x y z w) slerped at the reading's stamp, ``B_world`` the
field model in the world frame (ENU) [T], ``u_k`` a regressor channel (a current [A], a
throttle, any scalar) and ``tau_k`` its delay [s]. The result is the usual
:class:`CalibrationResult` with ``matrix M = A^-1`` and ``offset = b``, so
``calibrated = M (raw - b - sum_k c_k u_k(t - tau_k))``, ``method = 'attitude'``.

Estimator (:mod:`.operation_estimate`, :mod:`.operation_solver`): maximum likelihood with a
weight per reading from its residual covariance ``C_i = sigma_n^2 I + A cov(B_i) A^T``, where
the attitude's error ``sigma_att`` per axis gives ``cov(B_i) = sigma_att^2 (|B|^2 I - B B^T)``
(small angles) and the field model adds ``sigma_model^2 I``: a reading's weight does not
pretend that the attitude is exact. Given the delays the model is linear in (A, b, c) and is
solved in closed form; the delays by a 1-D search per channel and Gauss-Newton (variable
projection), their sigma from the Jacobian column ``-c_k du_k/dt``.

Caveat: an AHRS attitude's error is mostly a slow bias, and a field model's error (crustal
field, diurnal variation) is correlated over the whole flight, so neither is independent from
reading to reading as the weights assume. The weights are then an approximation, and the
1-sigma say so in three ways:

* the covariance is ``s^2 F^-1``, inflated by the residual (``s^2`` per degree of freedom,
  as the other estimators), with F the Fisher information; the Cramér-Rao bound is ``F^-1``
  at the given noise (``crlb_std``);
* residuals correlated in time (a drifting bias) are found by the scores ``J^T W r`` of 32
  consecutive time blocks (batch means): when the parameters' variances from them are on
  average above 1.5 times the model's (``operation['correlation_ratio']``), each 1-sigma
  is widened to its blocks' value (warning ``correlated_residual``), and the 1-sigma then
  exceed the bound, as they should;
* what is common to every reading does not show in the residual at all: a constant attitude
  bias turns the body frame, which the fit takes for the mounting (``attitude_bias_std_rad``
  of the data widens the matrix's covariance by it, not the bound), and a constant error of
  the field model goes into the offsets, gains and mounting. That belongs in the
  uncertainty budget, not in the fit's 1-sigma.

Model ``orsted`` fits the seed's temperature and time terms too (:mod:`.operation_orsted`).

What the data cannot determine is named: a channel that does not vary apart from the other
terms (its coupling is left out), a delay the load's changes do not determine (held at 0), and
attitudes that do not turn the field into enough directions (the fit fails, naming the
offsets and gains it cannot separate).
"""

from __future__ import annotations

from typing import Optional

from .operation_data import (body_reference, check_quaternions, MAX_GAP_S, OperationData,
                             slerp_attitude)
from .operation_fit import run
from .result import CalibrationResult

__all__ = ['body_reference', 'check_quaternions', 'fit_operation', 'MAX_GAP_S',
           'OperationData', 'slerp_attitude']


def fit_operation(data: OperationData, *, model: str = 'linear12', robust: bool = True,
                  estimate_delays: bool = True, max_delay_s: float = 1.0,
                  interference: bool = True, blocks: int = 5,
                  delay_step_s: Optional[float] = None,
                  mounting_convention: Optional[str] = None,
                  reference_temperature_sensor: float = 20.0,
                  reference_temperature_electronics: float = 20.0,
                  reference_time: Optional[float] = None,
                  estimate_attitude_std: bool = True) -> CalibrationResult:
    """Fit the model of the module docstring to ``data``; return a CalibrationResult.

    model : 'linear12'; 'orsted': the seed's temperature and time terms with the
        temperatures given (those absent or undetermined dropped and named), in the Ørsted
        gauge with the mounting apart (:mod:`.operation_orsted`); 'orsted9': its static
        part alone.
    robust : Huber weights on each reading's Mahalanobis distance, then the inliers refit.
    estimate_delays : search each channel's delay in [-max_delay_s, max_delay_s] [s] on a
        grid of ``delay_step_s`` (default: half the channel's median sample interval, at
        least 1/100 of the range), then refine; False holds every delay at 0.
    interference : False fits no channel (``data.regressors`` ignored).
    blocks : the time blocks of the held-out residual (fit on all but one, scored on it);
        below 2: none.
    mounting_convention : 'frd' or 'flu' (:mod:`.mounting`); None: from ``frame_id``.

    reference_temperature_sensor, reference_temperature_electronics : degC (Tref of eq. 7);
    reference_time : s, default the first reading's time.
    estimate_attitude_std : when the residual shows clearly more attitude error than
        ``data.attitude_std_rad`` (twice it, and a share above 0.3 of the noise's), refit
        with the residual's (warning ``attitude_std_estimated``); False keeps the given one.

    Parameters: the linear12 (or Ørsted) names, then per channel ``c_<name>_x/y/z`` [raw
    unit per unit] and, when its delay is estimated, ``tau_<name>`` [s]. Bad input raises
    :class:`InputDataError`; data that do not determine the model give ``success=False``
    with the undetermined terms named.
    """
    return run(data, model=model, robust=robust, estimate_delays=estimate_delays,
               max_delay_s=max_delay_s, interference=interference, blocks=blocks,
               delay_step_s=delay_step_s, mounting_convention=mounting_convention,
               reference_temperature_sensor=reference_temperature_sensor,
               reference_temperature_electronics=reference_temperature_electronics,
               reference_time=reference_time, estimate_attitude_std=estimate_attitude_std)
