"""A fit in operation's reference errors as the caller states them, and what the fit found.

The priors of :mod:`.nuisance` from :class:`~.data.OperationData`
(:func:`attitude_bias`), the nuisance model a fit estimates (:func:`reference_model`) and its
figures in the result's ``operation`` mapping (:func:`reference_figures`).
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from ..errors import InputDataError
from .data import OperationData
from .estimate import _noise_level as noise_level, Problem, start
from .nuisance import FRAMES, knot_spacing, Nuisance
from .report import attitude_std_from_residual
from .solver import design


def attitude_bias(data: OperationData) -> tuple[NDArray[np.float64], float, str]:
    """Return the attitude bias's 1-sigma per axis (3,) [rad], time constant [s] and frame."""
    value = getattr(data, 'attitude_bias_std_rad', 0.0)
    try:
        std = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as err:
        raise InputDataError(f'attitude_bias_std_rad must be numbers, got {value!r}') from err
    if std.size not in (1, 3) or not np.all(np.isfinite(std)) or np.any(std < 0.0):
        raise InputDataError('attitude_bias_std_rad must be one or three finite numbers '
                             f'>= 0 [rad], got {value!r}')
    time = getattr(data, 'attitude_bias_time_s', math.inf)
    try:
        time = float(time)
    except (TypeError, ValueError) as err:
        raise InputDataError(f'attitude_bias_time_s must be a number, got {time!r}') from err
    if not time > 0.0:
        raise InputDataError(f'attitude_bias_time_s must be positive (inf: a constant bias), '
                             f'got {time!r}')
    frame = getattr(data, 'attitude_bias_frame', 'world')
    if frame not in FRAMES:
        raise InputDataError(f"attitude_bias_frame must be 'world' or 'body', got {frame!r}")
    return np.broadcast_to(std, (3,)).copy(), time, frame


def reference_model(prob: Problem, prep, bias_std: NDArray[np.float64],
                    bias_time: float, bias_frame: str, estimate: bool) -> None:
    """Set ``prob``'s nuisance model of the reference's correlated errors (in place).

    ``prep``: the validated arrays (``operation_fit.Prepared``: attitude, field_world, ref,
    time, raw).

    ``estimate``: a constant field-model error with prior ``prob.model_std`` (then no longer
    white in the weights) and the attitude bias, estimated with the rest; what the knots
    of the bias cannot follow stays in the weights as white attitude error. A constant
    body-frame bias, and every bias without ``estimate``, is a budget term of the matrix's
    covariance instead (``prob.bias_budget``).
    """
    budget = not estimate or (bias_frame == 'body' and not math.isfinite(bias_time))
    if np.any(bias_std > 0.0) and budget:
        prob.bias_budget = bias_std
    if not estimate:
        return
    bias = np.zeros(3) if budget else bias_std
    spacing = (knot_spacing(prep.time, prep.raw, prep.ref, prob.noise_std, prob.attitude_std,
                            bias, bias_time) if np.any(bias > 0.0) else math.inf)
    nuis = Nuisance.of(prep.attitude, prep.field_world, prep.ref, prep.time, prob.model_std,
                       bias, bias_time, bias_frame, spacing)
    if nuis is None:
        return
    prob.nuisance = nuis
    prob.model_std = 0.0
    prob.attitude_std = math.sqrt(prob.attitude_std ** 2 + nuis.bridge_variance())


def reference_figures(nuis: Optional[Nuisance], post, s2: float) -> dict:
    """Return the nuisance's estimates for ``operation``: dB_w [T] ENU, the bias [rad]."""
    if nuis is None:
        return {}
    cov = post.field_covariance(max(s2, 1e-300)) if nuis.n_field else np.zeros((0, 0))
    out: dict = {'attitude_bias_knots': int(nuis.knots.size),
                 'attitude_bias_frame': nuis.frame}
    if nuis.n_field:
        out['field_model_error_T'] = nuis.field_error.tolist()
        out['field_model_error_std_T'] = np.sqrt(np.clip(np.diag(cov), 0.0,
                                                         None)).tolist()
        # along the field it is a gain of the model's modulus: only its prior bounds it
        mean = np.mean(nuis.field_world, axis=0)
        unit = mean / max(float(np.linalg.norm(mean)), 1e-300)
        along2 = float(unit @ cov @ unit)
        out['field_model_error_along_std_T'] = math.sqrt(max(along2, 0.0))
        out['field_model_error_across_std_T'] = math.sqrt(max(float(np.trace(cov)) - along2,
                                                              0.0) / 2.0)
    if nuis.knots.size:
        out['attitude_bias_rms_rad'] = np.sqrt(np.mean(nuis.bias_knots ** 2,
                                                       axis=0)).tolist()
        out['attitude_bias_spacing_s'] = nuis.spacing()
    return out


def stated_white_exceeds(prob: Problem) -> Optional[float]:
    """Return the white attitude error [rad] the start's residual shows, or None.

    None unless the stated white error explains more than the whole residual (the raw
    noise would be floored).

    From the plain least-squares start (no delays, the reference as given): its residual
    holds every error of the reference, so a stated white error above it is overstated.
    """
    weight = np.ones(prob.raw.shape[0])
    theta = start(prob, weight)
    x = design(prob.ref, prob.channels, prob.time, np.zeros(len(prob.channels)))
    _, floored = noise_level(prob, x, theta, weight, x.shape[1])
    if not floored:
        return None
    matrix = np.linalg.inv(theta[:, :3])
    calibrated = prob.ref + (prob.raw - x @ theta.T) @ matrix.T
    return attitude_std_from_residual(calibrated, prob.ref, np.zeros((3, 3)))
