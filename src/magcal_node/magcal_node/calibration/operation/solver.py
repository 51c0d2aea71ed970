"""The estimator of a fit in operation: generalized least squares with a noisy reference.

Per sample i (raw units, tesla or counts)::

    raw_i = A B_i + b + sum_k c_k u_k(t_i - tau_k) + e_i,    B_i = R(q_i)^T B_world_i

Given the delays, the model is linear in (A, b, c): the design row ``x_i = [B_i, 1, u_1, ..,
u_K]`` is the same for the three raw axes, and the weighted least squares of the 3 (4 + K)
unknowns is solved in closed form from normal equations accumulated block by block
(:data:`BLOCK` samples: no (N, P) copy beyond the design itself).

The weights are the inverse of each sample's residual covariance::

    C_i = sigma_n^2 I + A cov(B_i) A^T,
    cov(B_i) = sigma_att^2 (|B_i|^2 I - B_i B_i^T) + sigma_model^2 I

(a small attitude error ``d`` per axis moves the reference by ``-d x B``; the field model's
error adds ``sigma_model`` per component). The information of the covariance's own dependence
on A, smaller by ``(sigma / |B|)^2``, is left out. The delays are found by a 1-D search per
channel on a grid (per-sample scalar weights, :func:`delay_scan`) and refined by Gauss-Newton
on the profile (variable projection: the linear parameters are re-solved at each step, and
the step uses the delay Jacobian ``-c_k du_k/dt`` projected off the linear columns).
Pure numpy/scipy.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

#: Samples per block of the accumulated normal equations.
BLOCK = 65536
#: The six distinct entries (a, b), a <= b, of a symmetric 3x3 matrix, in storage order.
PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
#: (a, b) -> index into :data:`PAIRS`.
PAIR_INDEX = {(a, b): k for k, (a, b) in enumerate(PAIRS)} | {
    (b, a): k for k, (a, b) in enumerate(PAIRS)}


@dataclasses.dataclass
class Channel:
    """A regressor channel: its recorded samples and their time derivative."""

    name: str
    time: NDArray[np.float64]
    value: NDArray[np.float64]
    rate: NDArray[np.float64]

    @classmethod
    def of(cls, name: str, time, value) -> 'Channel':
        """Return the channel of samples ``value`` at increasing ``time`` [s]."""
        t = np.asarray(time, dtype=float)
        v = np.asarray(value, dtype=float)
        rate = np.gradient(v, t) if t.size > 1 else np.zeros_like(v)
        return cls(name, t, v, rate)

    def at(self, t: NDArray[np.float64], delay: float) -> NDArray[np.float64]:
        """Return ``u(t - delay)`` by linear interpolation."""
        return np.interp(t - delay, self.time, self.value)

    def rate_at(self, t: NDArray[np.float64], delay: float) -> NDArray[np.float64]:
        """Return ``du/dt`` at ``t - delay`` [unit/s]."""
        return np.interp(t - delay, self.time, self.rate)


@dataclasses.dataclass
class Noise:
    """The noise model: raw noise std [raw units], attitude std [rad], field-model std [T]."""

    raw: float
    attitude: float = 0.0
    model: float = 0.0

    @property
    def isotropic(self) -> bool:
        """Return True when the reference is exact (every weight is ``I / raw^2``)."""
        return self.attitude == 0.0 and self.model == 0.0


def inverse_covariances(forward: NDArray[np.float64], ref: NDArray[np.float64],
                        noise: Noise) -> NDArray[np.float64]:
    """Return each sample's ``C_i^-1`` (N, 6) in :data:`PAIRS` order [1/raw unit^2]."""
    n = ref.shape[0]
    out = np.empty((n, 6))
    if noise.isotropic:
        out[:] = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 1.0]) / noise.raw ** 2
        return out
    aat = forward @ forward.T
    sa2 = noise.attitude ** 2
    for lo in range(0, n, BLOCK):
        hi = min(lo + BLOCK, n)
        r = ref[lo:hi]
        v = r @ forward.T
        alpha = sa2 * np.einsum('ij,ij->i', r, r) + noise.model ** 2
        c = [noise.raw ** 2 * (a == b) + alpha * aat[a, b] - sa2 * v[:, a] * v[:, b]
             for a, b in PAIRS]
        c00, c01, c02, c11, c12, c22 = c
        i00 = c11 * c22 - c12 * c12
        i01 = c02 * c12 - c01 * c22
        i02 = c01 * c12 - c02 * c11
        det = c00 * i00 + c01 * i01 + c02 * i02
        block = out[lo:hi]
        block[:, 0] = i00
        block[:, 1] = i01
        block[:, 2] = i02
        block[:, 3] = c00 * c22 - c02 * c02
        block[:, 4] = c01 * c02 - c00 * c12
        block[:, 5] = c00 * c11 - c01 * c01
        block /= det[:, None]
    return out


def residual_covariance_trace(forward, ref, noise: Noise) -> NDArray[np.float64]:
    """Return ``tr(A cov(B_i) A^T)`` (N,) [raw unit^2]: the reference's share of ``C_i``."""
    aat_trace = float(np.trace(forward @ forward.T))
    sa2 = noise.attitude ** 2
    modulus2 = np.einsum('ij,ij->i', ref, ref)
    v = ref @ forward.T
    return (sa2 * modulus2 + noise.model ** 2) * aat_trace - sa2 * np.einsum('ij,ij->i', v, v)


def design(ref: NDArray[np.float64], channels: Sequence[Channel], time: NDArray[np.float64],
           delays: Sequence[float]) -> NDArray[np.float64]:
    """Return the (N, 4 + K) design matrix: columns B, 1 and each u_k(t - tau_k)."""
    n = ref.shape[0]
    x = np.empty((n, 4 + len(channels)))
    x[:, :3] = ref
    x[:, 3] = 1.0
    for k, ch in enumerate(channels):
        x[:, 4 + k] = ch.at(time, delays[k])
    return x


@dataclasses.dataclass
class Normal:
    """Normal equations per time block: Grams (nb, 6, P, P), right sides (nb, 3, P), r'Wr."""

    gram: NDArray[np.float64]
    rhs: NDArray[np.float64]
    rwr: NDArray[np.float64]
    count: NDArray[np.float64]

    def total(self, exclude: Optional[int] = None) -> 'Normal':
        """Return the sums over every block (but ``exclude``), as one block."""
        keep = [j for j in range(self.gram.shape[0]) if j != exclude]
        return Normal(self.gram[keep].sum(axis=0)[None], self.rhs[keep].sum(axis=0)[None],
                      self.rwr[keep].sum(axis=0)[None], self.count[keep].sum(axis=0)[None])


def accumulate(x: NDArray[np.float64], raw: NDArray[np.float64], winv: NDArray[np.float64],
               weight: NDArray[np.float64], edges: Sequence[int]) -> Normal:
    """Accumulate ``sum w x x^T W_ab``, ``sum w x (W raw)_a`` and ``sum w raw^T W raw``.

    ``edges`` are the sample indices bounding the time blocks (first 0, last N).
    """
    p = x.shape[1]
    nb = len(edges) - 1
    upper = list(zip(*np.triu_indices(p)))
    packed = np.zeros((nb, len(upper), 6))
    rhs = np.zeros((nb, 3, p))
    rwr = np.zeros(nb)
    count = np.zeros(nb)
    products = np.empty((len(upper), min(BLOCK, x.shape[0])))
    for j in range(nb):
        for lo in range(edges[j], edges[j + 1], BLOCK):
            hi = min(lo + BLOCK, edges[j + 1])
            xb, rb = x[lo:hi], raw[lo:hi]
            wb = winv[lo:hi] * weight[lo:hi, None]
            rows = np.ascontiguousarray(xb.T)
            prod = products[:, :hi - lo]
            for m, (a, b) in enumerate(upper):
                np.multiply(rows[a], rows[b], out=prod[m])
            packed[j] += prod @ wb
            wr = np.empty_like(rb)
            for a in range(3):
                wr[:, a] = (wb[:, PAIR_INDEX[a, 0]] * rb[:, 0] + wb[:, PAIR_INDEX[a, 1]]
                            * rb[:, 1] + wb[:, PAIR_INDEX[a, 2]] * rb[:, 2])
            rhs[j] += (xb.T @ wr).T
            rwr[j] += float(np.einsum('ij,ij->', rb, wr))
            count[j] += float(np.count_nonzero(weight[lo:hi]))
    gram = np.empty((nb, 6, p, p))
    for m, (a, b) in enumerate(upper):
        gram[:, :, a, b] = packed[:, m, :]
        gram[:, :, b, a] = packed[:, m, :]
    return Normal(gram, rhs, rwr, count)


def normal_matrix(normal: Normal, columns: Optional[Sequence[int]] = None):
    """Return (H (3P, 3P), g (3P,), r'Wr) of block 0 of ``normal``, on ``columns``.

    The unknowns are ordered by raw axis, then design column: ``theta[a, p]`` is at
    ``a * P + p``.
    """
    cols = list(range(normal.gram.shape[-1])) if columns is None else list(columns)
    p = len(cols)
    gram = normal.gram[0][:, cols][:, :, cols]
    hess = np.empty((3 * p, 3 * p))
    for a in range(3):
        for b in range(3):
            hess[a * p:(a + 1) * p, b * p:(b + 1) * p] = gram[PAIR_INDEX[a, b]]
    return hess, normal.rhs[0][:, cols].reshape(-1), float(normal.rwr[0])


def solve_scaled(hess: NDArray[np.float64], rhs: NDArray[np.float64], inverse: bool = True):
    """Return (solution, inverse or None) of a symmetric positive definite system.

    Jacobi scaled; ``rhs`` (P,) or (P, m). Raises ``np.linalg.LinAlgError`` when singular.
    """
    d = np.sqrt(np.clip(np.diag(hess), 1e-300, None))
    scaled = hess / np.outer(d, d)
    try:
        factor = linalg.cho_factor(scaled)
    except (linalg.LinAlgError, ValueError) as err:
        raise np.linalg.LinAlgError('singular normal equations') from err
    dd = d if rhs.ndim == 1 else d[:, None]
    solution = linalg.cho_solve(factor, rhs / dd) / dd
    if not inverse:
        return solution, None
    return solution, linalg.cho_solve(factor, np.eye(scaled.shape[0])) / np.outer(d, d)


def scaled_inverse(info: NDArray[np.float64], pseudo: bool = False) -> NDArray[np.float64]:
    """Return the inverse of a symmetric information matrix, Jacobi scaled.

    Its parameters span many orders of magnitude (gains near 1, offsets near 1e-5 T,
    couplings near 1e-7 T/A), so it is inverted as ``D^-1 (D^-1 F D^-1)^-1 D^-1``.
    ``pseudo``: the pseudo-inverse (a singular F gives large, not infinite, variances).
    """
    d = np.sqrt(np.clip(np.diag(info), 1e-300, None))
    scaled = info / np.outer(d, d)
    inner = np.linalg.pinv(scaled, rcond=1e-13, hermitian=True) if pseudo else \
        np.linalg.inv(scaled)
    return inner / np.outer(d, d)


def solve_linear(normal: Normal, columns: Optional[Sequence[int]] = None):
    """Return (theta (3, P), H^-1, weighted residual sum r'Wr) of the linear model."""
    hess, rhs, rwr = normal_matrix(normal, columns)
    theta, inverse = solve_scaled(hess, rhs)
    chi2 = rwr - float(theta @ rhs)
    return theta.reshape(3, -1), inverse, chi2


def delay_scan(x: NDArray[np.float64], raw: NDArray[np.float64],
               weight: NDArray[np.float64], channels: Sequence[Channel],
               time: NDArray[np.float64], delays: NDArray[np.float64],
               grid: NDArray[np.float64], sweeps: int = 2, first: int = 4
               ) -> NDArray[np.float64]:
    """Return the delays minimizing the weighted residual, one channel at a time on ``grid``.

    ``weight`` (N,) are scalar weights (the three raw axes alike), ``x`` the design at
    ``delays`` whose columns from ``first`` on are the ``channels`` (replaced as the scan
    goes: ``x`` is modified).
    """
    xw = x * weight[:, None]
    gram = xw.T @ x
    rhs = xw.T @ raw
    del xw
    delays = np.array(delays, dtype=float)
    for _ in range(sweeps):
        for k, ch in enumerate(channels):
            col = first + k
            best, best_cost, best_u = delays[k], math.inf, None
            for tau in grid:
                u = ch.at(time, tau)
                wu = weight * u
                g = x.T @ wu
                g[col] = float(u @ wu)
                gk = gram.copy()
                gk[col, :] = g
                gk[:, col] = g
                rk = rhs.copy()
                rk[col] = wu @ raw
                try:
                    sol, _ = solve_scaled(gk, rk, inverse=False)
                except np.linalg.LinAlgError:
                    continue
                cost = -float(np.sum(sol * rk))
                if cost < best_cost:
                    best, best_cost, best_u = tau, cost, u
            if best_u is None:
                continue
            delays[k] = best
            x[:, col] = best_u
            wu = weight * best_u
            g = x.T @ wu
            gram[col, :] = g
            gram[:, col] = g
            rhs[col] = wu @ raw
    return delays


@dataclasses.dataclass
class DelayNormal:
    """The delays' part of the Gauss-Newton normal equations at one point."""

    #: (K, K) J_tau^T W J_tau
    jj: NDArray[np.float64]
    #: (K, 3P) J_tau^T W X, unknowns ordered as :func:`normal_matrix`
    jx: NDArray[np.float64]
    #: (K,) J_tau^T W r
    jr: NDArray[np.float64]


def delay_normal(x, raw, winv, weight, theta, channels: Sequence[Channel], time,
                 delays) -> DelayNormal:
    """Return the delay blocks of the normal equations at (theta, delays).

    The model's derivative by ``tau_k`` is ``-c_k du_k/dt (t - tau_k)``.
    """
    kk = len(channels)
    p = x.shape[1]
    jj = np.zeros((kk, kk))
    jx = np.zeros((kk, 3 * p))
    jr = np.zeros(kk)
    n = x.shape[0]
    coeff = theta[:, 4:].T                              # (K, 3): c_k
    for lo in range(0, n, BLOCK):
        hi = min(lo + BLOCK, n)
        xb, tb = x[lo:hi], time[lo:hi]
        wb = winv[lo:hi] * weight[lo:hi, None]
        resid = raw[lo:hi] - xb @ theta.T
        # wj[k] = W J_k (B, 3) per sample; J_k = -c_k du_k
        wj = []
        for k, ch in enumerate(channels):
            du = ch.rate_at(tb, delays[k])
            jk = -du[:, None] * coeff[k][None, :]
            wj.append(_apply(wb, jk))
            for a in range(3):
                jx[k, a * p:(a + 1) * p] += xb.T @ wj[k][:, a]
            jr[k] += float(np.einsum('ij,ij->', wj[k], resid))
        for k, ch in enumerate(channels):
            jk = -ch.rate_at(tb, delays[k])[:, None] * coeff[k][None, :]
            for m in range(kk):
                jj[k, m] += float(np.einsum('ij,ij->', jk, wj[m]))
    return DelayNormal(jj, jx, jr)


def _apply(w6: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``W_i v_i`` (B, 3) for symmetric ``W_i`` stored as (B, 6)."""
    out = np.empty_like(v)
    for a in range(3):
        out[:, a] = (w6[:, PAIR_INDEX[a, 0]] * v[:, 0] + w6[:, PAIR_INDEX[a, 1]] * v[:, 1]
                     + w6[:, PAIR_INDEX[a, 2]] * v[:, 2])
    return out


def mahalanobis2(x, raw, winv, theta) -> NDArray[np.float64]:
    """Return each sample's ``r^T W r`` (N,) at ``theta``."""
    n = x.shape[0]
    out = np.empty(n)
    for lo in range(0, n, BLOCK):
        hi = min(lo + BLOCK, n)
        resid = raw[lo:hi] - x[lo:hi] @ theta.T
        out[lo:hi] = np.einsum('ij,ij->i', resid, _apply(winv[lo:hi], resid))
    return out


def residual_sum2(x, raw, weight, theta) -> float:
    """Return ``sum w |r|^2`` [raw unit^2] at ``theta``."""
    n = x.shape[0]
    total = 0.0
    for lo in range(0, n, BLOCK):
        hi = min(lo + BLOCK, n)
        resid = raw[lo:hi] - x[lo:hi] @ theta.T
        total += float(weight[lo:hi] @ np.einsum('ij,ij->i', resid, resid))
    return total


def block_scores(x, raw, winv, weight, theta, channels: Sequence[Channel], time, delays,
                 estimated, edges: Sequence[int]) -> NDArray[np.float64]:
    """Return each time block's score (nb, 3P + K_est): ``sum J^T W r`` over its samples.

    The Jacobian columns are the design's (``e_a x_p``) and the estimated delays'
    (``-c_k du_k/dt``), in the order of :func:`delay_normal` and :func:`normal_matrix`.
    """
    p = x.shape[1]
    idx = [k for k in range(len(channels)) if estimated[k]]
    out = np.zeros((len(edges) - 1, 3 * p + len(idx)))
    coeff = theta[:, 4:].T
    for j in range(len(edges) - 1):
        for lo in range(edges[j], edges[j + 1], BLOCK):
            hi = min(lo + BLOCK, edges[j + 1])
            resid = raw[lo:hi] - x[lo:hi] @ theta.T
            wr = _apply(winv[lo:hi] * weight[lo:hi, None], resid)
            out[j, :3 * p] += (x[lo:hi].T @ wr).T.reshape(-1)
            for m, k in enumerate(idx):
                du = channels[k].rate_at(time[lo:hi], delays[k])
                out[j, 3 * p + m] -= float(du @ (wr @ coeff[k]))
    return out
