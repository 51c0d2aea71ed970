"""What a data set determines: the normalized Fisher information and its near-null directions.

Each parameter is scaled by the change that moves the calibrated field by about the field
modulus F (offsets by F in raw units, matrix elements and sensitivities by their size, angles
by 1 rad, temperature coefficients by that per ``TEMPERATURE_SCALE`` degC, drifts by that per
the data's time span) and residuals are divided by F. The information per sample of such a
normalized parameter is then about 1/3 for well-spread data; an eigenvalue below ``RCOND`` is
a direction the data do not determine. It is named in words by the candidate combination
("rotation about z", "offset along z", "scale of axis z", "temperature coefficient of S_2
(SS_2)") that lies most in that near-null space.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from ..models.catalog import describe_parameter
from ..models.linear12 import AXES, LINEAR12_NAMES
from ..numerics import dense
from ..scratch import scratch

#: Normalized-information eigenvalue below which a direction counts as undetermined.
RCOND = 1e-4
#: Temperature change [degC] a temperature coefficient is scaled by.
TEMPERATURE_SCALE = 10.0


def normalized_fisher(jac: NDArray[np.float64], weights: NDArray[np.float64],
                      scales: NDArray[np.float64], field: float) -> NDArray[np.float64]:
    """Return ``sum w (J s / F)^T (J s / F) / sum w``: information per sample, normalized."""
    jn = jac * (scales / field)[None, :]
    total = float(np.sum(weights))
    return (jn * weights[:, None]).T @ jn / max(total, 1e-300)


def gate_fisher(jac: NDArray[np.float64], weights: NDArray[np.float64],
                scales: NDArray[np.float64], field: float) -> NDArray[np.float64]:
    """Return :func:`normalized_fisher` up to rounding, for :func:`clearly_determined`.

    ``J^T W J`` with one N-sized temporary (taken in the contiguous (p, N) layout when
    ``jac`` is its transpose), scaled by ``s / F`` afterwards: several times cheaper than
    scaling the Jacobian itself for a few thousand samples and more, where a second
    temporary of that size costs fresh memory pages on every call.
    """
    total = float(np.sum(weights))
    rows = jac.T
    if rows.flags.c_contiguous:
        gram = np.multiply(rows, weights[None, :],
                           out=scratch('weighted jacobian', rows.shape)) @ rows.T
    else:
        gram = (jac * weights[:, None]).T @ jac
    c = scales / field
    return gram * (c[:, None] * c[None, :]) / max(total, 1e-300)


def eigen_analysis(fisher: NDArray[np.float64], rcond: float = RCOND):
    """Return (eigenvalues ascending, eigenvectors, near-null basis (p, k), condition).

    Information that is not finite (the data give no finite derivatives at the point, e.g.
    readings that all sit at the offset) determines nothing: every direction is near-null.
    """
    if not dense.all_finite(fisher):
        p = fisher.shape[0]
        return np.full(p, np.nan), np.eye(p), np.eye(p), math.inf
    values, vectors = dense.eigh(fisher)
    low = values < rcond
    null = vectors[:, low] if low.any() else vectors[:, :0]
    first, last = float(values[0]), float(values[-1])
    condition = last / first if first > 0 else float('inf')
    return values, vectors, null, condition


#: Margin (relative to rcond) by which :func:`clearly_determined` clears the threshold.
CLEAR_MARGIN = 1e-6


def clearly_determined(fisher: NDArray[np.float64], rcond: float = RCOND) -> bool:
    """Return True when every eigenvalue of ``fisher`` is certainly above ``rcond``.

    A Cholesky factorization of ``fisher - rcond (1 + CLEAR_MARGIN) I`` (a few times cheaper
    than the eigen-analysis): it succeeds only when every eigenvalue clears the threshold by
    far more than rounding, so :func:`eigen_analysis` would find no near-null direction.
    False means "not certain": the caller does the eigen-analysis.
    """
    if not dense.all_finite(fisher):
        return False
    shifted = fisher - (rcond * (1.0 + CLEAR_MARGIN)) * dense.identity(fisher.shape[0])
    return dense.is_positive_definite(shifted)


def name_null_space(null: NDArray[np.float64],
                    candidates: Sequence[tuple[str, NDArray[np.float64]]]) -> list[str]:
    """Name each dimension of the near-null space by the best-fitting candidate direction.

    Greedy: take the candidate (given in normalized coordinates) with the largest fraction in
    the remaining null space, name it, remove its projection, repeat.
    """
    names: list[str] = []
    basis = null
    for _ in range(null.shape[1]):
        best, best_score, best_proj = None, -1.0, None
        for name, vec in candidates:
            if name in names:
                continue
            norm = float(np.linalg.norm(vec))
            if norm == 0.0:
                continue
            proj = basis.T @ (vec / norm)
            score = float(proj @ proj)
            if score > best_score + 1e-9:
                best, best_score, best_proj = name, score, proj
        if best is None:
            break
        names.append(best)
        direction = best_proj / max(np.linalg.norm(best_proj), 1e-300)
        reduced = basis @ (np.eye(basis.shape[1]) - np.outer(direction, direction))
        u, s, _ = linalg.svd(reduced, full_matrices=False)
        basis = u[:, s > 0.5]
    return names


def linear_scales(matrix, field_value, index=None):
    """Return the typical size of each linear12 parameter (or of those at ``index``).

    The matrix entries scale as M's rms, the offsets as the field [T] over it (raw units).
    """
    matrix = np.asarray(matrix)
    s_m = math.sqrt(float((matrix * matrix).sum()) / 3.0)  # np.sum(matrix ** 2)
    scales = np.empty(12)
    scales[:9] = s_m
    scales[9:] = field_value / s_m
    return scales if index is None else scales[np.asarray(index, dtype=np.intp)]


def linear12_candidates(matrix: NDArray[np.float64], scales: NDArray[np.float64],
                        index: Optional[Sequence[int]] = None
                        ) -> list[tuple[str, NDArray[np.float64]]]:
    """Named directions of linear12 (in normalized coordinates, restricted to ``index``).

    Rotations ``dM = Omega_k M``, axis scales ``dM = E_kk M``, the overall scale ``dM = M``,
    then every single parameter. Candidates with components outside ``index`` are left out.
    """
    index = list(range(12)) if index is None else list(index)
    combos: list[tuple[str, NDArray[np.float64]]] = []
    for k, axis in enumerate(AXES):
        omega = np.zeros((3, 3))
        i, j = [a for a in range(3) if a != k]
        omega[j, i], omega[i, j] = 1.0, -1.0
        vec = np.concatenate([(omega @ matrix).ravel(), np.zeros(3)])
        combos.append((f'rotation about {axis}', vec))
    for k, axis in enumerate(AXES):
        e = np.zeros((3, 3))
        e[k, k] = 1.0
        vec = np.concatenate([(e @ matrix).ravel(), np.zeros(3)])
        combos.append((f'scale of axis {axis}', vec))
    combos.append(('overall scale', np.concatenate([matrix.ravel(), np.zeros(3)])))
    for i, name in enumerate(LINEAR12_NAMES):
        vec = np.zeros(12)
        vec[i] = 1.0
        combos.append((describe_parameter(name), vec))
    out = []
    mask = np.zeros(12, dtype=bool)
    mask[index] = True
    for name, vec in combos:
        if np.any(np.abs(vec[~mask]) > 1e-12 * max(np.abs(vec).max(), 1e-300)):
            continue
        out.append((name, vec[index] / scales))
    return out


def parameter_candidates(names: Sequence[str], scales: NDArray[np.float64]
                         ) -> list[tuple[str, NDArray[np.float64]]]:
    """Single-parameter candidates named by :func:`describe_parameter`."""
    out = []
    for i, name in enumerate(names):
        vec = np.zeros(len(names))
        vec[i] = 1.0 / scales[i]
        out.append((describe_parameter(name), vec))
    return out


def format_direction(vector: NDArray[np.float64]) -> str:
    """Return '+z' for a direction within 11 deg of an axis, else '(0.71, 0.71, 0.00)'."""
    v = np.asarray(vector, dtype=float)
    v = v / max(np.linalg.norm(v), 1e-300)
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) > 0.98:
        return ('+' if v[k] > 0 else '-') + AXES[k]
    return '(' + ', '.join(f'{c:.2f}' for c in v) + ')'


def describe_geometry(directions: NDArray[np.float64]) -> str:
    """Describe a poorly spread set of field directions ('' when it spans the sphere)."""
    norm = np.linalg.norm(directions, axis=1)
    d = directions[norm > 0] / norm[norm > 0, None]
    if d.shape[0] == 0:
        return 'no field directions'
    mean = d.mean(axis=0)
    parts = []
    if np.linalg.norm(mean) > 0.3:
        axis = mean / np.linalg.norm(mean)
        half = float(np.degrees(np.arccos(np.clip(np.min(d @ axis), -1.0, 1.0))))
        if half < 75.0:
            parts.append(f'field directions lie in a cap of half-angle {half:.0f} deg '
                         f'around {format_direction(axis)}')
    scatter = d.T @ d / d.shape[0]
    values, vectors = linalg.eigh(scatter)
    if values[0] < 0.01 and not parts:
        parts.append(f'field directions lie in a plane normal to '
                     f'{format_direction(vectors[:, 0])}')
    return '; '.join(parts)


def undetermined_message(names: Sequence[str],
                         directions: Optional[NDArray[np.float64]]) -> str:
    """Return the failure message naming what the data cannot determine, with the geometry.

    ``directions`` (N, 3) are the field directions behind the fit (None: no geometry).
    """
    text = 'cannot determine ' + ', '.join(names)
    if directions is not None:
        geometry = describe_geometry(directions)
        if geometry:
            text += f' ({geometry})'
    return text


def vector_design_analysis(reference: NDArray[np.float64], weights: NDArray[np.float64],
                           field: float, rcond: float = RCOND):
    """Analyse the 4x4 normalized design ``[ref/F, 1]`` of the vector fit.

    Returns (names of undetermined combinations, condition number).
    """
    design = np.concatenate([reference / field, np.ones((reference.shape[0], 1))], axis=1)
    fisher = (design * weights[:, None]).T @ design / max(float(np.sum(weights)), 1e-300)
    values, vectors, null, condition = eigen_analysis(fisher, rcond)
    names = []
    for k in range(null.shape[1]):
        v = null[:, k]
        direction = format_direction(v[:3]) if np.linalg.norm(v[:3]) > 1e-6 else 'any axis'
        if abs(v[3]) < 0.3 * np.linalg.norm(v):
            names.append(f'response to a field along {direction} (matrix column)')
        else:
            names.append(f'offsets vs. response to a field along {direction}')
    return names, condition
