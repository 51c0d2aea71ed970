"""The Cramér-Rao bound: :func:`cramer_rao_bound`, and the bounds the estimators report.

Every bound is the square root of the diagonal of the inverse Fisher information for the
noise on the raw readings (raw units; the bound is in the parameters' units).
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from ..errors import InputDataError
from ..inputs.checks import check_arguments
from ..inputs.data import CalibrationData
from ..models.catalog import default_parameter_names, is_orsted, resolve_model_method
from ..models.linear12 import (full_linear_scalar_jacobian, linear_from_parameters,
                               scalar_linear_residual, vector_forward_jacobian)
from ..models.orsted import orsted_scalar_residual, orsted_vector_residual, OrstedInputs
from ..numerics.solver import pinv_scaled
from ..units import parse_field


def cramer_rao_bound(data: CalibrationData, model: str, method: str, parameters,
                     noise_std=None, *, parameter_names: Optional[list[str]] = None,
                     field=None, reference_temperature_sensor: float = 20.0,
                     reference_temperature_electronics: float = 20.0,
                     reference_time: Optional[float] = None) -> NDArray[np.float64]:
    """Return the Cramér-Rao standard-deviation bound of each parameter for ``data``.

    ``parameters`` are the true values in the order of the method's parameter names
    (:func:`default_parameter_names`, or ``parameter_names`` for a subset of an Ørsted model).
    ``noise_std`` is the raw noise std per component (float or (N,) array, raw units);
    None uses ``data.raw_std``.

    * vector: Fisher information of ``raw = M^-1 ref + b`` with the noise on raw;
    * scalar / orsted: the modulus measurement model, ``var(f_i) = noise_std^2 |G^T u_i|^2``
      with G the linear map from raw to calibrated field and u_i the unit calibrated
      direction (exact after eliminating the unknown field directions);
    * thin_shell_bisection: the same modulus model for all 12 linear12 parameters, inverted
      in the minimum-norm gauge (rotations are unobservable; their bound is infinite).
    """
    check_arguments(data, model, method)
    model, method = resolve_model_method(model, method, data.reference_vector is not None)
    names = (list(parameter_names) if parameter_names is not None
             else list(default_parameter_names(model, method)))
    p = np.asarray(parameters, dtype=float)
    if p.shape != (len(names),):
        raise InputDataError(f'parameters must have shape ({len(names)},), got {p.shape}')
    if noise_std is None:
        if data.raw_std is None:
            raise InputDataError('noise_std is required when the data have no raw_std')
        noise = data.raw_std
    else:
        noise = np.broadcast_to(np.asarray(noise_std, dtype=float), (data.n_samples,))
    if method == 'vector' and data.reference_vector is None:
        raise InputDataError("method 'vector' needs reference vectors")
    inputs = OrstedInputs.from_columns(
        data.temperature_electronics, data.temperature_sensor, data.time,
        reference_temperature_electronics, reference_temperature_sensor,
        reference_time if reference_time is not None or data.time is None
        else float(data.time[0]))
    if is_orsted(model):
        if method == 'vector':
            _, jac = orsted_vector_residual(p, names, data.raw, data.reference_vector, inputs)
            return scalar_crlb(jac.reshape(-1, len(names)), np.repeat(noise, 3))
        f = _field_for_bound(data, field)
        _, jac, gain = orsted_scalar_residual(p, names, data.raw, f, inputs)
        return scalar_crlb(jac, noise * gain)
    if method == 'vector':
        matrix, _ = linear_from_parameters(p, names)
        jac = vector_forward_jacobian(matrix, data.reference_vector)
        return scalar_crlb(jac.reshape(-1, 12), np.repeat(noise, 3))
    if method == 'thin_shell_bisection':
        matrix, offset = linear_from_parameters(p, names)
        jac, gain = full_linear_scalar_jacobian(matrix, offset, data.raw)
        info = (jac / (noise * gain)[:, None] ** 2).T @ jac
        return np.sqrt(np.clip(np.diag(pinv_gauge(info)), 0.0, None))
    f = _field_for_bound(data, field)
    _, jac, gain = scalar_linear_residual(p, data.raw, f)
    return scalar_crlb(jac, noise * gain)


def _field_for_bound(data: CalibrationData, field):
    """Return the modulus [T] a modulus bound takes: ``field``, else the references, else 1."""
    if field is not None:
        return parse_field(field) if isinstance(field, str) else float(field)
    if data.reference_scalar is not None:
        return data.reference_scalar
    if data.reference_vector is not None:
        return np.linalg.norm(data.reference_vector, axis=1)
    return 1.0


def inversion_jacobian(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """Jacobian of (vec M, b) w.r.t. (vec A, c) for M = A^-1 (row-major vec)."""
    transform = np.eye(12)
    transform[:9, :9] = -np.kron(matrix, matrix.T)
    return transform


def vector_linear_crlb(matrix, reference, noise) -> NDArray[np.float64]:
    """Return the bound of linear12's (M, b) from a vector fit; ``noise`` (N,) raw units.

    Infinite when the reference vectors [T] do not determine the forward model.
    """
    design = np.concatenate([reference, np.ones((reference.shape[0], 1))], axis=1)
    info = (design / noise[:, None] ** 2).T @ design
    try:
        inv = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        inv = None
    if inv is None:
        return np.full(12, math.inf)
    cov_ac = np.zeros((12, 12))
    for j in range(3):
        idx = [3 * j, 3 * j + 1, 3 * j + 2, 9 + j]
        cov_ac[np.ix_(idx, idx)] = inv
    transform = inversion_jacobian(matrix)
    return np.sqrt(np.diag(transform @ cov_ac @ transform.T))


def crlb_from_info(info, prior_weight=None) -> NDArray[np.float64]:
    """Return the bound of a Fisher information (plus the prior weights); inf if singular."""
    if prior_weight is not None:
        info = info + np.diag(prior_weight)
    inv = pinv_scaled(info)
    if inv is None:
        return np.full(info.shape[0], math.inf)
    return np.sqrt(np.clip(np.diag(inv), 0.0, None))


def scalar_crlb(jac, noise, prior_weight=None) -> NDArray[np.float64]:
    """Return the bound of residuals with Jacobian ``jac`` and per-row noise ``noise``."""
    return crlb_from_info((jac / noise[:, None] ** 2).T @ jac, prior_weight)


def pinv_gauge(info: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pseudo-inverse with Jacobi scaling (the minimum-norm gauge of the rotations)."""
    diag = np.sqrt(np.clip(np.diag(info), 1e-300, None))
    scaled = info / np.outer(diag, diag)
    return linalg.pinvh(scaled, rtol=1e-10) / np.outer(diag, diag)
