"""Calibration models: parameter names and units, forward and inverse maps, Jacobians.

Common form of every model: ``calibrated = M (raw - b)`` [T].

``linear12`` (seed eq. 1 with B = M, A = -M b)
    Full 3x3 matrix M and offset b. Parameters ``M_xx, M_xy, ..., M_zz`` (row-major) and
    ``b_x, b_y, b_z``. The scalar estimator, which cannot see rotations, fits M upper
    triangular (``M_yx = M_zx = M_zy = 0``, positive diagonal: the QR gauge, in which the
    sensor's z axis is the calibrated z axis and its y axis lies in the calibrated y-z plane).

``orsted`` (seed eq. 3-8)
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

from .indexing import positions

from .geometry import nonorthogonality_matrix

AXES = ('x', 'y', 'z')

LINEAR12_NAMES: tuple[str, ...] = tuple(
    f'M_{a}{b}' for a in AXES for b in AXES) + tuple(f'b_{a}' for a in AXES)

#: Upper-triangular gauge of the scalar linear12 fit (indices into row-major M).
UPPER_INDEX = (0, 1, 2, 4, 5, 8)
SCALAR_LINEAR_NAMES: tuple[str, ...] = tuple(
    LINEAR12_NAMES[i] for i in UPPER_INDEX) + LINEAR12_NAMES[9:]

_ORSTED_GROUPS = ('b0', 'S0', 'u', 'bA', 'bt', 'SA', 'SS', 'St')
ORSTED_NAMES: tuple[str, ...] = tuple(f'{g}_{i}' for g in _ORSTED_GROUPS for i in (1, 2, 3))
ORSTED_STATIC = ORSTED_NAMES[:9]

#: Model name -> the names of all its parameters.
MODELS: dict[str, tuple[str, ...]] = {
    'linear12': LINEAR12_NAMES,
    'orsted': ORSTED_NAMES,
    'orsted9': ORSTED_STATIC,
}

#: Estimators ``fit`` knows.
METHODS: tuple[str, ...] = ('auto', 'vector', 'scalar', 'thin_shell_bisection', 'orsted')

#: The column of CalibrationData each orsted term group multiplies (None: constant term).
ORSTED_VARIABLE = {'b0': None, 'S0': None, 'u': None, 'bA': 'temperature_electronics',
                   'bt': 'time', 'SA': 'temperature_electronics',
                   'SS': 'temperature_sensor', 'St': 'time'}


def is_orsted(model: str) -> bool:
    """Return True for the Ørsted family of models (``orsted``, ``orsted9``)."""
    return model.startswith('orsted')


def default_parameter_names(model: str, method: str) -> tuple[str, ...]:
    """Return the parameter names a method estimates for a model (before any dropping)."""
    if is_orsted(model):
        return MODELS[model]
    if method == 'scalar':
        return SCALAR_LINEAR_NAMES
    return LINEAR12_NAMES


def resolve_model_method(model: str, method: str, has_vector: bool) -> tuple[str, str]:
    """Return the (model, method) a request fits: one resolution for fit() and the CRLB.

    ``orsted`` is the Ørsted estimator, the scalar fit of an Ørsted model (``orsted`` when
    the model is linear12); ``auto`` is vector with reference vectors, else scalar.
    """
    if method == 'orsted':
        model = 'orsted' if model == 'linear12' else model
        method = 'scalar'
    if method == 'auto':
        method = 'vector' if has_vector else 'scalar'
    return model, method


def parameter_units(names: Sequence[str], counts: bool = False) -> list[str]:
    """Return the unit of each parameter name (raw in tesla, or in counts)."""
    raw = 'count' if counts else 'T'
    gain = 'T/count' if counts else '1'
    sens = 'count/T' if counts else '1'
    table = {'M': gain, 'b': raw, 'b0': raw, 'S0': sens, 'u': 'rad', 'bA': f'{raw}/degC',
             'bt': f'{raw}/s', 'SA': f'{sens}/degC' if counts else '1/degC',
             'SS': f'{sens}/degC' if counts else '1/degC',
             'St': f'{sens}/s' if counts else '1/s'}
    return [table[name.split('_')[0]] for name in names]


def describe_parameter(name: str) -> str:
    """Return a short description of a parameter in words, e.g. 'offset along z'."""
    group, _, index = name.partition('_')
    if group == 'b':
        return f'offset along {index}'
    if group == 'M':
        if index[0] == index[1]:
            return f'scale of axis {index[0]}'
        return f'cross-axis term {name}'
    words = {'b0': 'offset of axis {i}', 'S0': 'scale of axis {i}',
             'u': 'non-orthogonality angle {n}', 'bA': 'electronics-temperature coefficient '
             'of b_{i}', 'bt': 'drift of b_{i}', 'SA': 'electronics-temperature coefficient '
             'of S_{i}', 'SS': 'temperature coefficient of S_{i}', 'St': 'drift of S_{i}'}
    return words[group].format(i=index, n=name) + f' ({name})'


# --------------------------------------------------------------------------------------------
# linear12

def linear_from_parameters(p: NDArray[np.float64], names: Sequence[str] = LINEAR12_NAMES
                           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (M, b) from parameter values with the given linear12 names (others zero)."""
    p = np.asarray(p, dtype=float)
    index = positions(tuple(names), LINEAR12_NAMES)
    if index is None or p.shape != (len(names),):
        full = dict(zip(names, p))
        values = np.array([full.get(n, 0.0) for n in LINEAR12_NAMES])
    else:                                  # the same values placed by a cached index
        values = np.zeros(12)
        values[index] = p
    return values[:9].reshape(3, 3), values[9:].copy()


def linear_parameters(matrix: NDArray[np.float64], offset: NDArray[np.float64],
                      names: Sequence[str] = LINEAR12_NAMES) -> NDArray[np.float64]:
    """Return the parameter vector of (M, b) in the order of ``names``."""
    values = np.concatenate([np.ravel(matrix), np.ravel(offset)])
    index = positions(tuple(names), LINEAR12_NAMES)
    if index is None:
        full = dict(zip(LINEAR12_NAMES, values))
        return np.array([full[n] for n in names])
    return values[index]


#: Samples per block of the vectorized residuals: the temporaries of one block (a few dozen
#: arrays of this length) stay in the CPU cache and in the allocator's reused memory.
BLOCK = 4096
#: Samples per block of the fused sweep (:func:`scalar_linear_normal`): fewer calls per sample.
SWEEP_BLOCK = 16384


def scalar_linear_residual(p: NDArray[np.float64], raw: NDArray[np.float64],
                           field: NDArray[np.float64] | float, jacobian: bool = True,
                           transposed: bool = False,
                           out: Optional[NDArray[np.float64]] = None):
    """Residual ``|M (raw - b)| - F`` [T] of the upper-triangular gauge and its derivatives.

    ``raw`` is (N, 3), or (3, N) with ``transposed=True`` (contiguous rows: the fast layout
    for large N). Returns ``(r, J, g)``: r (N,), J (N, 9) in the order of
    SCALAR_LINEAR_NAMES (a view of a (9, N) array, ``out`` if given; None unless
    ``jacobian``), and g (N,) = |M^T u|, the gain from raw noise to the residual.

    Evaluated in blocks of :data:`BLOCK` samples (element-wise, so the values do not depend
    on the blocking): the temporaries stay small whatever N.
    """
    rows = raw if transposed else raw.T
    m = np.asarray(p, dtype=float)
    n = rows.shape[1]
    jac = (np.empty((9, n)) if out is None else out) if jacobian else None
    modulus, g, work = np.empty(n), np.empty(n), np.empty((10, min(BLOCK, n)))
    field_arr = np.asarray(field, dtype=float)
    per_sample = field_arr.ndim > 0
    for lo in range(0, n, BLOCK):
        hi = min(lo + BLOCK, n)
        _scalar_linear_block(m, rows[:, lo:hi], field_arr[lo:hi] if per_sample else field_arr,
                             modulus[lo:hi], g[lo:hi],
                             None if jac is None else jac[:, lo:hi], work)
    return modulus, None if jac is None else jac.T, g


def _scalar_linear_block(m, rows, field, modulus, g, jac, work=None) -> None:
    """Fill modulus (the residual), g and, unless None, jac (9, B) for one block of rows.

    ``work``: scratch of (10, >= B) for every temporary (reused across blocks, it costs no
    fresh memory pages); the operations and their order are those of the plain expressions.
    """
    b = rows.shape[1]
    work = np.empty((10, b)) if work is None else work
    d, y, t = work[0:3, :b], work[3:6, :b], work[9, :b]
    rr = work[6:9, :b] if jac is None else jac[6:9]   # M^T u
    np.subtract(rows, m[6:9, None], out=d)
    (d0, d1, d2), (y0, y1, y2), (r0, r1, r2) = d, y, rr
    np.multiply(d0, m[0], out=y0)
    y0 += np.multiply(d1, m[1], out=t)
    y0 += np.multiply(d2, m[2], out=t)
    np.multiply(d1, m[3], out=y1)
    y1 += np.multiply(d2, m[4], out=t)
    np.multiply(d2, m[5], out=y2)
    np.multiply(y0, y0, out=modulus)
    modulus += np.multiply(y1, y1, out=t)
    modulus += np.multiply(y2, y2, out=t)
    np.sqrt(modulus, out=modulus)
    y *= np.divide(1.0, modulus, out=t)    # y now holds the unit direction u
    np.multiply(y0, m[0], out=r0)
    np.multiply(y0, m[1], out=r1)
    r1 += np.multiply(y1, m[3], out=t)
    np.multiply(y0, m[2], out=r2)
    r2 += np.multiply(y1, m[4], out=t)
    r2 += np.multiply(y2, m[5], out=t)
    np.multiply(r0, r0, out=g)
    g += np.multiply(r1, r1, out=t)
    g += np.multiply(r2, r2, out=t)
    np.sqrt(g, out=g)
    modulus -= field
    if jac is None:
        return
    np.multiply(y0, d, out=jac[0:3])
    np.multiply(y1, d[1:3], out=jac[3:5])
    np.multiply(y2, d2, out=jac[5])
    np.negative(rr, out=rr)


def scalar_linear_normal(p: NDArray[np.float64], rows: NDArray[np.float64],
                         field: NDArray[np.float64] | float,
                         base: NDArray[np.float64] | float = 1.0,
                         rel: NDArray[np.float64] | float = 1.0):
    """Return ``(r, g, J^T U J, J^T U r)`` of :func:`scalar_linear_residual` in one sweep.

    ``rows`` is raw as (3, N) rows; U is diagonal with the unit-noise weights
    ``base / (g rel)^2`` (the solver's weights at unit noise level and unit robust weights).
    Each block's Jacobian is formed and accumulated into the 9x9 normal equations while it
    is in the CPU cache, so one pass over the data gives the residual, the gain and both
    sums (the same values as a residual pass followed by :meth:`BlockScalarJacobian.normal`
    with those weights, up to the order of summation).
    """
    m = np.asarray(p, dtype=float)
    n = rows.shape[1]
    r, g = np.empty(n), np.empty(n)
    field_arr = np.asarray(field, dtype=float)
    base_arr, rel_arr = np.asarray(base, dtype=float), np.asarray(rel, dtype=float)
    unit_rel = rel_arr.ndim == 0 and float(rel_arr) == 1.0
    jac = np.empty((9, min(SWEEP_BLOCK, n)))
    w, work, jw_all = np.empty(jac.shape[1]), np.empty((10, jac.shape[1])), np.empty(jac.shape)
    hessian, grad = np.zeros((9, 9)), np.zeros(9)
    for lo in range(0, n, SWEEP_BLOCK):
        hi = min(lo + SWEEP_BLOCK, n)
        k = hi - lo
        block = jac[:, :k]
        _scalar_linear_block(m, rows[:, lo:hi], field_arr[lo:hi] if field_arr.ndim
                             else field_arr, r[lo:hi], g[lo:hi], block, work)
        u = w[:k]
        np.square(g[lo:hi] if unit_rel else np.multiply(  # (a product with 1.0: the same)
            g[lo:hi], rel_arr[lo:hi] if rel_arr.ndim else rel_arr, out=u), out=u)
        np.divide(base_arr[lo:hi] if base_arr.ndim else base_arr, u, out=u)
        jw = np.multiply(block, u, out=jw_all[:, :k])
        hessian += jw @ block.T
        grad += jw @ r[lo:hi]
    return r, g, hessian, grad


class BlockScalarJacobian:
    """The (N, 9) Jacobian of :func:`scalar_linear_residual`, never stored whole.

    For large N: the normal equations ``J^T W J`` and ``J^T W r`` are accumulated block by
    block (:data:`BLOCK` samples), each block's Jacobian evaluated by the same element-wise
    code as :func:`scalar_linear_residual` (so its values are the same) while it is in the
    CPU cache. Memory: one block instead of 9 N numbers.
    """

    def __init__(self, p: NDArray[np.float64], rows: NDArray[np.float64],
                 field: NDArray[np.float64] | float, finite: bool,
                 unit_normal: Optional[tuple] = None) -> None:
        """Hold the parameters, the (3, N) raw rows and the field (scalar or (N,)).

        ``finite``: whether the Jacobian is finite, which the caller knows from the residual
        evaluation at the same point (J holds u d and M^T u: finite with finite
        parameters and raw readings exactly when the gain |M^T u| is). ``unit_normal``:
        ``(J^T U J, J^T U r)`` at unit-noise weights if already accumulated in the residual's
        sweep (:func:`scalar_linear_normal`), which the solver then uses instead of a pass.
        """
        self.m, self.rows = np.asarray(p, dtype=float), rows
        self.field = np.asarray(field, dtype=float)
        self.shape, self.finite, self.unit_normal = (rows.shape[1], 9), bool(finite), unit_normal

    def _blocks(self):
        n = self.shape[0]
        per_sample = self.field.ndim > 0
        jac = np.empty((9, min(BLOCK, n)))
        modulus, g = np.empty(jac.shape[1]), np.empty(jac.shape[1])
        work = np.empty((10, jac.shape[1]))
        for lo in range(0, n, BLOCK):
            hi = min(lo + BLOCK, n)
            k = hi - lo
            _scalar_linear_block(self.m, self.rows[:, lo:hi],
                                 self.field[lo:hi] if per_sample else self.field,
                                 modulus[:k], g[:k], jac[:, :k], work)
            yield lo, hi, jac[:, :k]

    def normal(self, weights: NDArray[np.float64], r: Optional[NDArray[np.float64]] = None):
        """Return ``(J^T W J, J^T W r)`` (the second None without ``r``)."""
        hessian = np.zeros((9, 9))
        grad = None if r is None else np.zeros(9)
        for lo, hi, jac in self._blocks():
            jw = jac * weights[lo:hi]
            hessian += jw @ jac.T
            if grad is not None:
                grad += jw @ r[lo:hi]
        return hessian, grad

    def take_rows(self, mask: NDArray[np.bool_]) -> NDArray[np.float64]:
        """Return the rows of J where ``mask`` is true, as a (k, 9) array.

        Evaluated on the selected samples only (element-wise: the same values as in the
        full Jacobian), so a few selected rows cost a few rows' work.
        """
        index = np.flatnonzero(mask)
        k = index.size
        jac = np.empty((9, k))
        field = self.field[index] if self.field.ndim > 0 else self.field
        for lo in range(0, k, BLOCK):
            hi = min(lo + BLOCK, k)
            _scalar_linear_block(self.m, self.rows[:, index[lo:hi]],
                                 field[lo:hi] if self.field.ndim > 0 else field,
                                 np.empty(hi - lo), np.empty(hi - lo), jac[:, lo:hi])
        return jac.T

    def all_finite(self) -> bool:
        """Return whether every element of J is finite (as told at construction)."""
        return self.finite


def full_linear_scalar_jacobian(matrix: NDArray[np.float64], offset: NDArray[np.float64],
                                raw: NDArray[np.float64]):
    """Jacobian of ``|M (raw - b)|`` with respect to all 12 linear12 parameters, and g."""
    d = raw - offset
    y = d @ matrix.T
    u = y / np.linalg.norm(y, axis=1)[:, None]
    grad_raw = u @ matrix
    jac = np.concatenate([(u[:, :, None] * d[:, None, :]).reshape(-1, 9), -grad_raw], axis=1)
    return jac, np.linalg.norm(grad_raw, axis=1)


def vector_forward_jacobian(matrix: NDArray[np.float64], reference: NDArray[np.float64]
                            ) -> NDArray[np.float64]:
    """Jacobian (N, 3, 12) of the forward model ``raw = M^-1 ref + b`` w.r.t. linear12.

    ``d raw / d M_jk = -A e_j (A ref)_k`` with A = M^-1.
    """
    a = linalg.inv(matrix)
    ar = reference @ a.T
    jac = np.empty((reference.shape[0], 3, 12))
    # d raw_l / d M_jk = -A_lj (A ref)_k
    jac[:, :, :9] = -(a[None, :, :, None] * ar[:, None, None, :]).reshape(-1, 3, 9)
    jac[:, :, 9:] = np.eye(3)
    return jac


# --------------------------------------------------------------------------------------------
# orsted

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


def orsted_matrix(m24: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (M, b) = (P^-1 S0^-1, b0) of the orsted model at the reference conditions."""
    groups = m24.reshape(8, 3)
    p_inv = linalg.solve_triangular(nonorthogonality_matrix(groups[2]), np.eye(3), lower=True)
    return p_inv / groups[1][None, :], groups[0].copy()


def orsted_calibrate(m24: NDArray[np.float64], raw: NDArray[np.float64],
                     inputs: OrstedInputs) -> NDArray[np.float64]:
    """Return B = P^-1 S^-1 (E - b) [T] for each row of ``raw``."""
    sens, offset = orsted_sensitivity_offset(m24, inputs)
    z = (raw - offset) / sens
    p_inv = linalg.solve_triangular(nonorthogonality_matrix(m24[6:9]), np.eye(3), lower=True)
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
        p_inv = linalg.solve_triangular(nonorthogonality_matrix(u_angles), np.eye(3),
                                        lower=True)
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
    p_mat = nonorthogonality_matrix(u_angles)
    p_inv = linalg.solve_triangular(p_mat, np.eye(3), lower=True)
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
