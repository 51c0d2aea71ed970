"""The Ørsted model (seed eq. 3-8): parameter names, forward and inverse maps, Jacobians.

Forward ``E = S P B + b`` with ``S = diag(S_i)``, ``P`` of eq. 6 and eq. 7::

    S_i = S0_i + SA_i (T_A - Tref_A) + SS_i (T_S - Tref_S) + St_i (t - t_ref)
    b_i = b0_i + bA_i (T_A - Tref_A) + bt_i (t - t_ref)

Inverse ``B = P^-1 S^-1 (E - b)``. A fit may drop the temperature and time terms the data
cannot determine; ``orsted9`` is the static part alone.

Every function here is vectorized over samples (no Python loop over samples).
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from .geometry import nonorthogonality_matrix

_ORSTED_GROUPS = ('b0', 'S0', 'u', 'bA', 'bt', 'SA', 'SS', 'St')
ORSTED_NAMES: tuple[str, ...] = tuple(f'{g}_{i}' for g in _ORSTED_GROUPS for i in (1, 2, 3))
ORSTED_STATIC = ORSTED_NAMES[:9]

#: The column of CalibrationData each orsted term group multiplies (None: constant term).
ORSTED_VARIABLE = {'b0': None, 'S0': None, 'u': None, 'bA': 'temperature_electronics',
                   'bt': 'time', 'SA': 'temperature_electronics',
                   'SS': 'temperature_sensor', 'St': 'time'}


class OrstedInputs:
    """Per-sample deviations (T_A - Tref_A, T_S - Tref_S, t - t_ref) of an orsted evaluation.

    Each is an (N,) array, or None when the data has no such column (the term is then zero).
    """

    def __init__(self, d_electronics: Optional[NDArray[np.float64]] = None,
                 d_sensor: Optional[NDArray[np.float64]] = None,
                 d_time: Optional[NDArray[np.float64]] = None) -> None:
        """Store the deviations (degC, degC, s)."""
        self.values = {'temperature_electronics': d_electronics,
                       'temperature_sensor': d_sensor, 'time': d_time}

    @classmethod
    def from_columns(cls, temperature_electronics, temperature_sensor, time,
                     reference_temperature_electronics: float,
                     reference_temperature_sensor: float,
                     reference_time: Optional[float]) -> 'OrstedInputs':
        """Subtract the reference values from the given columns (None stays None)."""
        def dev(column, ref):
            if column is None:
                return None
            return np.asarray(column, dtype=float) - (ref if ref is not None else 0.0)
        return cls(dev(temperature_electronics, reference_temperature_electronics),
                   dev(temperature_sensor, reference_temperature_sensor),
                   dev(time, reference_time))

    def column(self, group: str):
        """Return the deviation the term group multiplies (None for constants or absent)."""
        variable = ORSTED_VARIABLE[group]
        return None if variable is None else self.values[variable]


def orsted_full(p: NDArray[np.float64], names: Sequence[str]) -> NDArray[np.float64]:
    """Return the 24-vector of orsted parameters with absent names set to zero."""
    full = dict(zip(names, np.asarray(p, dtype=float)))
    missing = [n for n in ORSTED_STATIC if n not in full]
    if missing:
        raise ValueError(f'orsted parameters miss the static terms {missing}')
    return np.array([full.get(n, 0.0) for n in ORSTED_NAMES])


def orsted_sensitivity_offset(m24: NDArray[np.float64], inputs: OrstedInputs):
    """Return (S, b): (N, 3) or (3,) arrays of eq. 7 for each sample."""
    groups = m24.reshape(8, 3)
    sens = groups[1].copy()
    offset = groups[0].copy()
    for gi, group in enumerate(_ORSTED_GROUPS[3:], start=3):
        column = inputs.column(group)
        if column is None or not np.any(groups[gi]):
            continue
        term = column[:, None] * groups[gi]
        if group.startswith('S'):
            sens = sens + term
        else:
            offset = offset + term
    return sens, offset


def nonorthogonality_inverse(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return P^-1 of the angles ``u`` [rad] (eq. 6), NaN where they leave the model's domain.

    Outside it (sin^2 u2 + sin^2 u3 > 1, or a zero on P's diagonal) no sensor has such axes:
    the NaNs make a solver's trial point there non-finite, and so refused, instead of an
    exception from the triangular solve.
    """
    p_mat = nonorthogonality_matrix(u)
    diagonal = p_mat.diagonal()
    if not (np.isfinite(p_mat).all() and diagonal.all()):
        return np.full((3, 3), np.nan)
    return linalg.solve_triangular(p_mat, np.eye(3), lower=True, check_finite=False)


def orsted_matrix(m24: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (M, b) = (P^-1 S0^-1, b0) of the orsted model at the reference conditions."""
    groups = m24.reshape(8, 3)
    p_inv = nonorthogonality_inverse(groups[2])
    return p_inv / groups[1][None, :], groups[0].copy()


def orsted_calibrate(m24: NDArray[np.float64], raw: NDArray[np.float64],
                     inputs: OrstedInputs) -> NDArray[np.float64]:
    """Return B = P^-1 S^-1 (E - b) [T] for each row of ``raw``."""
    sens, offset = orsted_sensitivity_offset(m24, inputs)
    z = (raw - offset) / sens
    p_inv = nonorthogonality_inverse(m24[6:9])
    return z @ p_inv.T


class OrstedJacobian(NamedTuple):
    """The calibrated field of the Ørsted inverse model and its derivatives, per sample."""

    #: (N, 3) calibrated field B [T].
    field: NDArray[np.float64]
    #: (N, 3, p) dB / d(active parameters), in the order of the names asked for.
    parameters: NDArray[np.float64]
    #: (N, 3, 3) dB / dE, the raw reading [T/raw unit].
    raw: NDArray[np.float64]
    #: (N, 3) dB / dT_S [T/degC] and dB / dT_A [T/degC].
    temperature_sensor: NDArray[np.float64]
    temperature_electronics: NDArray[np.float64]


def orsted_calibrate_jacobian(p: NDArray[np.float64], names: Sequence[str],
                              raw: NDArray[np.float64], inputs: OrstedInputs,
                              p_inv: Optional[NDArray[np.float64]] = None) -> OrstedJacobian:
    """Return B = P^-1 S^-1 (E - b) of each row of ``raw`` with its derivatives (closed form).

    With z = S^-1 (E - b): dB/db_i = -P^-1 e_i / S_i, dB/dS_i = -P^-1 e_i z_i / S_i,
    dB/du_j = -P^-1 (dP/du_j) B; the temperature and time terms scale those by their
    deviation (eq. 7), and dB/dT is their sum weighted by the coefficients. ``p_inv``:
    P^-1 of these parameters when the caller has it (it depends on ``u`` alone).
    """
    m24 = orsted_full(p, names)
    n = raw.shape[0]
    sens, offset = orsted_sensitivity_offset(m24, inputs)
    sens = np.broadcast_to(sens, (n, 3))
    z = (raw - offset) / sens
    u_angles = m24[6:9]
    if p_inv is None:
        p_inv = nonorthogonality_inverse(u_angles)
    field_b = z @ p_inv.T
    d_raw = p_inv[None, :, :] / sens[:, None, :]          # [sample, B axis, E axis i]
    d_offset = -d_raw
    d_sens = d_offset * z[:, None, :]
    d_u = np.stack([(field_b @ dp.T) @ -p_inv.T
                    for dp in nonorthogonality_derivative(u_angles)], axis=-1)
    jac = _chain(names, inputs, d_sens, d_offset, d_u, n)
    groups = m24.reshape(8, 3)
    d_sensor = d_sens @ groups[6]
    d_electronics = d_sens @ groups[5] + d_offset @ groups[3]
    return OrstedJacobian(field_b, jac, d_raw, d_sensor, d_electronics)


def nonorthogonality_derivative(u: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """Return dP/du_j (3x3 each) of eq. 6 [1/rad]."""
    u1, u2, u3 = u
    s2, s3 = np.sin(u2), np.sin(u3)
    root = np.sqrt(1.0 - s2 * s2 - s3 * s3)
    d1, d2, d3 = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    d1[1, 0], d1[1, 1] = -np.cos(u1), -np.sin(u1)
    d2[2, 0], d2[2, 2] = np.cos(u2), -s2 * np.cos(u2) / root
    d3[2, 1], d3[2, 2] = np.cos(u3), -s3 * np.cos(u3) / root
    return [d1, d2, d3]


def _chain(names: Sequence[str], inputs: OrstedInputs, d_sens, d_offset, d_u, n: int):
    """Assemble the Jacobian columns of the active parameters from dS, db and du parts.

    ``d_sens`` and ``d_offset`` have shape (..., 3) per axis i (the derivative w.r.t. S_i and
    b_i of sample-wise quantities), ``d_u`` has shape (..., 3).
    """
    cols = []
    for name in names:
        group, _, index = name.partition('_')
        i = int(index) - 1
        if group == 'u':
            cols.append(d_u[..., i])
            continue
        base = d_sens[..., i] if group.startswith('S') else d_offset[..., i]
        column = inputs.column(group)
        if column is not None:
            shape = (n,) + (1,) * (base.ndim - 1)
            base = base * column.reshape(shape)
        elif group not in ('S0', 'b0'):
            base = np.zeros_like(base)
        cols.append(base)
    return np.stack(cols, axis=-1)


def orsted_scalar_residual(p: NDArray[np.float64], names: Sequence[str],
                           raw: NDArray[np.float64], field, inputs: OrstedInputs,
                           jacobian: bool = True):
    """Residual ``|B_CSC| - F`` [T] (eq. 3) of the active orsted parameters ``names``.

    Returns ``(r, J, g)`` as :func:`scalar_linear_residual` (g = |S^-1 P^-T u|).
    """
    m24 = orsted_full(p, names)
    sens, offset = orsted_sensitivity_offset(m24, inputs)
    y = raw - offset
    z = y / sens
    u_angles = m24[6:9]
    p_inv = nonorthogonality_inverse(u_angles)
    field_b = z @ p_inv.T
    modulus = np.sqrt(np.einsum('ij,ij->i', field_b, field_b))
    u = field_b / modulus[:, None]
    g_vec = u @ p_inv                     # d|B|/dz
    grad_raw = g_vec / sens               # d|B|/dE
    g = np.sqrt(np.einsum('ij,ij->i', grad_raw, grad_raw))
    if not jacobian:
        return modulus - field, None, g
    d_offset = -grad_raw
    d_sens = -grad_raw * z
    d_u = np.stack([-np.einsum('ij,ij->i', g_vec, field_b @ dp.T)
                    for dp in nonorthogonality_derivative(u_angles)],
                   axis=-1)
    jac = _chain(names, inputs, d_sens, d_offset, d_u, raw.shape[0])
    return modulus - field, jac, g


def orsted_vector_residual(p: NDArray[np.float64], names: Sequence[str],
                           raw: NDArray[np.float64], reference: NDArray[np.float64],
                           inputs: OrstedInputs, jacobian: bool = True):
    """Residual ``S P ref + b - E`` (N, 3) [raw units] of the forward model and its Jacobian.

    The Jacobian has shape (N, 3, p).
    """
    m24 = orsted_full(p, names)
    sens, offset = orsted_sensitivity_offset(m24, inputs)
    u_angles = m24[6:9]
    pref = reference @ nonorthogonality_matrix(u_angles).T
    resid = sens * pref + offset - raw
    if not jacobian:
        return resid, None
    n = raw.shape[0]
    eye = np.eye(3)
    d_offset = np.broadcast_to(eye, (n, 3, 3))           # [sample, residual axis, b_i]
    d_sens = pref[:, :, None] * eye                     # d r_l / d S_i = delta_li (P ref)_l
    sens_b = np.broadcast_to(sens, (n, 3))
    d_u = np.stack([sens_b * (reference @ dp.T)
                    for dp in nonorthogonality_derivative(u_angles)], axis=-1)
    jac = _chain(names, inputs, d_sens, d_offset, d_u, n)
    return resid, jac


def orsted_from_matrix(matrix: NDArray[np.float64], offset: NDArray[np.float64]
                       ) -> NDArray[np.float64]:
    """Return the static orsted parameters whose ``M^T M`` equals that of ``matrix``.

    The Ørsted gauge: L = S P lower triangular with L L^T = (M^T M)^-1.
    """
    metric = matrix.T @ matrix
    lower = linalg.cholesky(linalg.inv(metric), lower=True)
    sens = np.linalg.norm(lower, axis=1)
    p_mat = lower / sens[:, None]
    angles = np.arcsin(np.clip([-p_mat[1, 0], p_mat[2, 0], p_mat[2, 1]], -1, 1))  # u1, u2, u3
    return np.concatenate([offset, sens, angles])


def orsted_from_forward(forward: NDArray[np.float64], offset: NDArray[np.float64]
                        ) -> NDArray[np.float64]:
    """Return static orsted parameters from a forward matrix A (raw = A ref + b) ~ S P."""
    sens = np.linalg.norm(forward, axis=1)
    p_mat = forward / sens[:, None]
    angles = np.arcsin(np.clip([-p_mat[1, 0], p_mat[2, 0], p_mat[2, 1]], -1, 1))  # u1, u2, u3
    return np.concatenate([offset, sens, angles])
