"""Calibration in operation: the vehicle's attitude and a field model instead of a coil.

Model per reading i (raw units: tesla, or counts)::

    raw_i = A B_i + b + sum_k c_k u_k(t_i - tau_k) + e_i,      B_i = R(q_i)^T B_world_i

``q_i`` the attitude (body to world, x y z w) slerped at the reading's stamp, ``B_world`` the
field model in the world frame (ENU) [T], ``u_k`` a regressor channel (a current [A], a
throttle, any scalar) and ``tau_k`` its delay [s]. The result is the usual
:class:`CalibrationResult` with ``matrix M = A^-1`` and ``offset = b``, so
``calibrated = M (raw - b - sum_k c_k u_k(t - tau_k))``, ``method = 'attitude'``.

Estimator (:mod:`.operation.estimate`, :mod:`.operation.solver`): maximum likelihood with a
weight per reading from its residual covariance ``C_i = sigma_n^2 I + A cov(B_i) A^T``, where
the attitude's white error ``sigma_att`` per axis gives ``cov(B_i) = sigma_att^2 (|B|^2 I -
B B^T)`` (small angles): a reading's weight does not pretend that the attitude is exact. Given
the delays the model is linear in (A, b, c) and is solved in closed form; the delays by a 1-D
search per channel and Gauss-Newton (variable projection), their sigma from the Jacobian
column ``-c_k du_k/dt``.

The reference's correlated errors (:mod:`.nuisance`) are nuisance parameters with
Gaussian priors, estimated jointly (MAP: Gauss-Newton with the linear parameters projected
out, the knots' banded block eliminated):

* a constant world-frame (ENU) error ``dB_w`` of the field model (a crustal field it lacks),
  prior ``field_model_std_T`` per component, ``B_i = R^T (B_world + dB_w)``. Its component
  along the field is a scale of the reference, which an isotropic gain of A takes exactly:
  a vector fit against a field model is only as good in scale as the model's modulus, so
  only the prior bounds it (``operation['field_model_error_along_std_T']``, the gains'
  sigma with it). Its part across the field turns with the attitudes and is determined by
  them (``..._across_std_T``);
* a slow attitude bias ``beta(t)`` (a Gauss-Markov process, ``attitude_bias_std_rad`` per
  axis, time constant ``attitude_bias_time_s``, frame ``attitude_bias_frame``) on knots
  with the process's prior: world frame by default (an AHRS's tilt relative to gravity and
  its heading, as the drone simulator applies its bias), ``B_i = R^T exp([beta]) B_world``;
  or body frame, ``exp([beta]) R^T B_world``. A constant body-frame bias is the mounting
  as the AHRS defines the body: the fit cannot tell it from the mounting, so it widens the
  matrix's covariance as a budget term (not the bound).

The white parts stay in the weights. The covariance of the parameters of interest is the
marginal of the inverse of ``J^T W J / s^2 + prior information`` (``s^2`` the weighted
residual per degree of freedom), and the Cramér-Rao bound (``crlb_std``) the same Bayesian
bound at the given noise and priors: an efficient estimator's sigma is at its bound. Residuals
still correlated in time (an error not modelled) are found by the scores ``J^T W r`` of 32
consecutive time blocks (batch means): when the parameters' variances from them are on
average above 1.5 times the model's (``operation['correlation_ratio']``), each 1-sigma is
widened to its blocks' value (warning ``correlated_residual``). ``estimate_reference_errors=
False``: the field model's error white in the weights, a stated bias a budget term only.

Model ``orsted`` fits the seed's temperature and time terms too (:mod:`.operation.orsted`).

What the data cannot determine is named: a channel that does not vary apart from the other
terms (its coupling is left out), a delay the load's changes do not determine (held at 0), and
attitudes that do not turn the field into enough directions (the fit fails, naming the
offsets and gains it cannot separate).
"""

from __future__ import annotations

from typing import Optional

from ..result import CalibrationResult
from .data import body_reference, check_quaternions, MAX_GAP_S, OperationData, slerp_attitude
from .steps import run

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
                  estimate_attitude_std: bool = True,
                  estimate_reference_errors: bool = True) -> CalibrationResult:
    """Fit the model of the module docstring to ``data``; return a CalibrationResult.

    model : 'linear12'; 'orsted': the seed's temperature and time terms with the
        temperatures given (those absent or undetermined dropped and named), in the Ørsted
        gauge with the mounting apart (:mod:`.operation.orsted`); 'orsted9': its static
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
    estimate_reference_errors : estimate the reference's correlated errors with the rest (the
        field model's constant error, prior ``data.field_model_std_T``; the attitude's slow
        bias, prior ``data.attitude_bias_std_rad`` and ``attitude_bias_time_s``); False: the
        field model's error is white in the weights and a stated bias widens the matrix's
        covariance only, as a budget term.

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
               reference_time=reference_time, estimate_attitude_std=estimate_attitude_std,
               estimate_reference_errors=estimate_reference_errors)
