"""The figures of a fit in operation: held-out residuals, heading error, the reference's share.

* ``heldout_rms_T``: the data cut into ``blocks`` consecutive time blocks; the model fitted
  on all but one block (the delays and weights of the whole fit) and its calibrated residual
  ``M_j (raw - model)`` scored on the block left out; rms per component over every block
  [T]. ``heldout_rms_without_interference_T`` the same without the channels' terms.
* ``heading_error_before_deg`` / ``after``: the rms difference between the heading of the
  measured field's horizontal part in the world frame (``atan2(B_e, B_n)``, the reading
  rotated by the attitude) and the field model's, for the raw readings taken as body-frame
  fields and for the calibrated field [deg].
* ``attitude_share_T``: the residual rms per component the attitude error alone leaves,
  ``sigma_att |B| sqrt(2/3)``; ``field_model_share_T`` the field model's, ``sigma_model``;
  ``noise_share_T`` the raw noise's through M.
* ``attitude_std_from_residual_rad``: the attitude error the residual itself shows (its
  variance across the field over that along it), a check of the ``attitude_std_rad`` given.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .estimate import Fit, Problem
from .solver import BLOCK, solve_linear


def heldout(prob: Problem, fit: Fit, columns) -> float:
    """Return the held-out calibrated residual rms per component [T] over the blocks."""
    nb = fit.normal.gram.shape[0]
    if nb < 2:
        return math.nan
    total, count = 0.0, 0.0
    for j in range(nb):
        try:
            theta, _, _ = solve_linear(fit.normal.total(exclude=j), columns)
            matrix = np.linalg.inv(theta[:, :3])
        except np.linalg.LinAlgError:
            return math.nan
        lo_b, hi_b = prob.edges[j], prob.edges[j + 1]
        for lo in range(lo_b, hi_b, BLOCK):
            hi = min(lo + BLOCK, hi_b)
            keep = fit.weight[lo:hi] > 0
            resid = prob.raw[lo:hi][keep] - fit.x[lo:hi][keep][:, columns] @ theta.T
            cal = resid @ matrix.T
            total += float(np.sum(cal * cal))
            count += 3.0 * float(np.count_nonzero(keep))
    return math.sqrt(total / count) if count else math.nan


def heading_rms(body: NDArray[np.float64], attitude: NDArray[np.float64],
                field_world: NDArray[np.float64]) -> float:
    """Return the rms heading error [deg] of body-frame fields rotated into the world frame."""
    world = Rotation.from_quat(attitude).apply(body)
    measured = np.arctan2(world[:, 0], world[:, 1])
    model = np.arctan2(field_world[:, 0], field_world[:, 1])
    error = (measured - model + math.pi) % (2.0 * math.pi) - math.pi
    return float(np.degrees(np.sqrt(np.mean(error ** 2))))


def attitude_std_from_residual(calibrated: NDArray[np.float64],
                               reference: NDArray[np.float64],
                               noise_cov: NDArray[np.float64]) -> float:
    """Return the attitude error per axis [rad] the residual's shape says, 0 if none.

    An attitude error moves the reference across the field only, ``-d x B``; the raw noise
    moves it every way (``noise_cov = sigma_n^2 M M^T`` [T^2] through the calibration). So
    the residual's variance across the field less its variance along it, per component,
    less the noise's own such difference, is ``sigma_att^2 |B|^2``.
    """
    resid = calibrated - reference
    modulus2 = np.einsum('ij,ij->i', reference, reference)
    along2 = np.einsum('ij,ij->i', resid, reference) ** 2 / modulus2
    across = (np.einsum('ij,ij->i', resid, resid) - along2) / 2.0
    noise_along = np.einsum('ij,jk,ik->i', reference, noise_cov, reference) / modulus2
    noise_across = (float(np.trace(noise_cov)) - noise_along) / 2.0
    excess = float(np.mean(across - along2) - np.mean(noise_across - noise_along))
    return math.sqrt(excess / float(np.mean(modulus2))) if excess > 0.0 else 0.0


def operation_figures(prob: Problem, fit: Fit, matrix: NDArray[np.float64],
                      calibrated: NDArray[np.float64], attitude: NDArray[np.float64],
                      field_world: NDArray[np.float64], blocks: int) -> dict[str, Any]:
    """Return the ``operation`` mapping of a fit (see the module docstring)."""
    p0 = fit.x.shape[1]
    accepted = fit.weight > 0
    with_terms = heldout(prob, fit, list(range(p0)))
    without = heldout(prob, fit, [0, 1, 2, 3]) if p0 > 4 else with_terms
    modulus2 = float(np.mean(np.einsum('ij,ij->i', prob.ref, prob.ref)))
    gain2 = float(np.trace(matrix @ matrix.T)) / 3.0
    return {
        'heldout_rms_T': with_terms,
        'heldout_rms_without_interference_T': without,
        'heldout_blocks': int(blocks) if blocks >= 2 else 0,
        'heading_error_before_deg': heading_rms(prob.raw[accepted], attitude[accepted],
                                                field_world[accepted]),
        'heading_error_after_deg': heading_rms(calibrated[accepted], attitude[accepted],
                                               field_world[accepted]),
        'attitude_share_T': prob.attitude_std * math.sqrt(2.0 * modulus2 / 3.0),
        'field_model_share_T': prob.model_std,
        'noise_share_T': fit.noise.raw * math.sqrt(gain2),
        'attitude_std_from_residual_rad': attitude_std_from_residual(
            calibrated[accepted], prob.ref[accepted], fit.noise.raw ** 2 * matrix @ matrix.T),
    }
