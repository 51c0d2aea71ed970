"""The reference's correlated errors of a fit in operation, as nuisance parameters with priors.

The body-frame reference of reading i is::

    world frame (default):  B_i = R_i^T exp([beta(t_i)]) (B_w,i + dB_w)
    body frame:             B_i = exp([beta(t_i)]) R_i^T (B_w,i + dB_w)

(to first order ``R_i^T (B_w,i + dB_w + beta x B_w,i)``; the rotation keeps the reference's
modulus, so the knots take no part in the scale the data cannot see, below).

``dB_w`` (3) [T] a constant world-frame (ENU) error of the field model (a crustal field the
model lacks), prior ``N(0, field_std^2 I)``; ``beta(t)`` (3) [rad] a slow attitude bias, a
Gauss-Markov (Ornstein-Uhlenbeck) process of std ``bias_std`` per axis and time constant
``bias_time`` [s], represented on knots ``t_0 .. t_{K-1}`` equally spaced over the readings
(linear interpolation between two knots), with the process's own prior on the knots,
``cov(beta_j, beta_l) = sigma^2 exp(-|t_j - t_l| / tau)`` (its information is tridiagonal);
``bias_time = inf``: one knot, a constant bias. The knots are ``h`` apart
(:func:`knot_spacing`: fine enough that what the interpolation misses of the process, its
mean bridge variance ``sigma^2 h / (3 tau)`` per axis, is a small share of the white error
averaged over ``h``; at most ``tau / 8``), at most :data:`MAX_KNOTS` of them per axis.
What the knots miss stays in the per-reading weights as white attitude error.

Frames: a real AHRS's slow errors are its tilt relative to gravity and its heading, world
axes, and the drone simulator (``helmholtz_sim.drone_motion``) reports ``exp([e]) R`` with
``e`` world-frame, so the reported ``R`` gives ``R^T B_w = R_true^T exp(-[e]) B_w``: the model's
``beta`` is that ``e``. A constant body-frame bias turns the body frame, which the fit cannot
tell from the mounting (it is the mounting as the AHRS defines the body).

Pure numpy/scipy.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import linalg
from scipy.spatial.transform import Rotation

from .solver import _apply, BLOCK, Channel

#: Fewest knots per time constant of the attitude bias (spacing at most ``tau / 8``).
KNOTS_PER_TIME = 8.0
#: The share of the white error's variance (averaged over a knot spacing) the knots may miss.
MISSED_SHARE = 0.05
#: Most knots per axis (a longer log gets them wider apart, :func:`knot_times`).
MAX_KNOTS = 50000
#: Lower bandwidth of the knots' information (three axes interleaved, neighbouring knots).
BAND = 5
#: What the command line and the node state for an AHRS's slow bias when a user states
#: nothing: 0.2 deg per world axis (tilt and heading), 30 s time constant.
DEFAULT_BIAS_STD_DEG = 0.2
DEFAULT_BIAS_TIME_S = 30.0
#: ... and for the white attitude error per axis [deg] (a few tenths of a degree) and the
#: field model's error per component [T]: IGRF's own tens of nT plus a typical crustal field
#: of a hundred or more.
DEFAULT_ATTITUDE_STD_DEG = 0.3
DEFAULT_FIELD_MODEL_STD_T = 150e-9
#: The frames a bias may be stated in.
FRAMES = ('world', 'body')


def skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``[v]x`` (..., 3, 3) of vectors ``v`` (..., 3): ``[v]x w = v x w``."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def knot_spacing(time: NDArray[np.float64], raw: NDArray[np.float64],
                 ref: NDArray[np.float64], noise_std: Optional[float], attitude_std: float,
                 bias_std: NDArray[np.float64], bias_time: float) -> float:
    """Return the knots' spacing [s]: fine enough that what they miss is below the noise.

    Linear interpolation between knots ``h`` apart misses a mean variance
    ``(sigma_b |B|)^2 h / (3 tau)`` of the bias's field; the white error averaged over
    ``h`` (``f h`` readings) has ``sigma_w^2 / (f h)``. The spacing keeps the first below
    :data:`MISSED_SHARE` of the second, at most ``tau / KNOTS_PER_TIME``, at least two
    reading intervals. The raw noise, when not given, from the readings' second
    differences (the motion's share is negligible there), in tesla through the ratio of the
    readings' spread to the reference's.
    """
    if not math.isfinite(bias_time) or time.size < 3:
        return math.inf
    interval = float(np.median(np.diff(time)))
    rate = 1.0 / max(interval, 1e-300)
    gain = math.sqrt(float(np.sum(np.var(raw, axis=0))) / max(float(np.sum(np.var(
        ref, axis=0))), 1e-300))
    if noise_std is None:
        second = raw[2:] - 2.0 * raw[1:-1] + raw[:-2]
        noise_std = float(np.mean(1.4826 * np.median(np.abs(second), axis=0))) / math.sqrt(6.0)
    field = float(np.median(np.linalg.norm(ref, axis=1)))
    white2 = (noise_std / max(gain, 1e-300)) ** 2 + (attitude_std * field) ** 2 * 2.0 / 3.0
    bias2 = (float(np.max(bias_std)) * field) ** 2 * 2.0 / 3.0
    fine = math.sqrt(3.0 * MISSED_SHARE * bias_time * white2 / max(bias2 * rate, 1e-300))
    return min(bias_time / KNOTS_PER_TIME, max(fine, 2.0 * interval))


def knot_times(time: NDArray[np.float64], spacing: float) -> NDArray[np.float64]:
    """Return the knot times [s] ``spacing`` apart over ``time`` (inf: one knot).

    At most :data:`MAX_KNOTS` (a longer log gets them wider apart).
    """
    t0, t1 = float(time[0]), float(time[-1])
    if not math.isfinite(spacing) or t1 <= t0:
        return np.array([t0])
    count = int(math.ceil((t1 - t0) / spacing)) + 1
    return np.linspace(t0, t1, min(max(count, 2), MAX_KNOTS))


@dataclasses.dataclass
class Nuisance:
    """The nuisance model of a fit: its priors, knots and the readings it acts on.

    ``values`` are ordered ``dB_w`` (3, when ``field_std > 0``) then the knots, knot by knot,
    three axes each.
    """

    quaternions: NDArray[np.float64]
    field_world: NDArray[np.float64]
    base: NDArray[np.float64]
    time: NDArray[np.float64]
    field_std: float
    bias_std: NDArray[np.float64]
    bias_time: float
    frame: str
    knots: NDArray[np.float64]
    values: NDArray[np.float64]

    @classmethod
    def of(cls, quaternions, field_world, base, time, field_std: float,
           bias_std: Sequence[float], bias_time: float, frame: str, spacing: float
           ) -> Optional['Nuisance']:
        """Return the model of the given priors, or None when there is nothing to estimate.

        ``spacing`` [s]: the knots' (:func:`knot_spacing`).
        """
        bias = np.asarray(bias_std, dtype=float)
        knots = knot_times(time, spacing) if np.any(bias > 0.0) else np.empty(0)
        if field_std <= 0.0 and knots.size == 0:
            return None
        n = (3 if field_std > 0.0 else 0) + 3 * knots.size
        return cls(quaternions, field_world, base, time, float(field_std), bias,
                   float(bias_time), frame, knots, np.zeros(n))

    @property
    def n_field(self) -> int:
        """Return 3 when ``dB_w`` is estimated, else 0."""
        return 3 if self.field_std > 0.0 else 0

    @property
    def size(self) -> int:
        """Return the number of nuisance parameters."""
        return self.n_field + 3 * self.knots.size

    @property
    def field_error(self) -> NDArray[np.float64]:
        """Return the estimate of ``dB_w`` (3,) [T] (zeros when not estimated)."""
        return self.values[:3].copy() if self.n_field else np.zeros(3)

    @property
    def bias_knots(self) -> NDArray[np.float64]:
        """Return the bias at the knots (K, 3) [rad]."""
        return self.values[self.n_field:].reshape(-1, 3)

    def spacing(self) -> float:
        """Return the knots' spacing [s] (inf for one knot)."""
        return float(self.knots[1] - self.knots[0]) if self.knots.size > 1 else math.inf

    def bridge_variance(self) -> float:
        """Return the mean variance per axis [rad^2] of the bias the knots cannot follow."""
        if self.knots.size < 2:
            return 0.0
        h = self.spacing()
        fraction = min(h / (3.0 * self.bias_time), 1.0)
        return float(np.mean(self.bias_std ** 2)) * fraction

    def prior_information(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the priors' information: dB_w's (nf,) diagonal, the knots' banded.

        The knots' (AR(1) per axis: tridiagonal, three axes interleaved) in the lower banded
        form of :func:`scipy.linalg.cholesky_banded`, (:data:`BAND` + 1, 3K).
        """
        field = np.full(self.n_field, 1.0 / self.field_std ** 2 if self.n_field else 0.0)
        k = self.knots.size
        band = np.zeros((BAND + 1, 3 * k))
        if k == 0:
            return field, band
        rho = math.exp(-self.spacing() / self.bias_time) if k > 1 else 0.0
        for axis in range(3):
            s2 = self.bias_std[axis] ** 2
            idx = 3 * np.arange(k) + axis
            if s2 <= 0.0:
                # an axis without a bias: held at zero by a prior far tighter than any data
                band[0, idx] = 1e24
                continue
            scale = 1.0 / (s2 * (1.0 - rho * rho))
            diag = np.full(k, 1.0 + rho * rho)
            diag[0] = diag[-1] = 1.0
            if k == 1:
                diag[:] = 1.0 - rho * rho
            band[0, idx] = scale * diag
            band[3, idx[:-1]] = -rho * scale
        return field, band

    def interpolation(self, lo: int, hi: int) -> tuple[NDArray[np.int_], NDArray[np.float64]]:
        """Return each reading's knot interval ``j`` and weight ``w`` (of knot ``j + 1``)."""
        t = self.time[lo:hi]
        k = self.knots.size
        if k < 2:
            return np.zeros(t.size, dtype=int), np.zeros(t.size)
        h = self.spacing()
        j = np.clip(np.floor((t - self.knots[0]) / h).astype(int), 0, k - 2)
        w = np.clip((t - self.knots[j]) / h, 0.0, 1.0)
        return j, w

    def bias_at(self, lo: int, hi: int) -> NDArray[np.float64]:
        """Return the bias (B, 3) [rad] at readings ``lo:hi``."""
        if self.knots.size == 0:
            return np.zeros((hi - lo, 3))
        knots = self.bias_knots
        if knots.shape[0] == 1:
            return np.repeat(knots, hi - lo, axis=0)
        j, w = self.interpolation(lo, hi)
        return knots[j] * (1.0 - w)[:, None] + knots[j + 1] * w[:, None]

    def _pieces(self, lo: int, hi: int):
        """Return (R^T (B, 3, 3), the bias's rotations or None, B_w + dB_w (B, 3))."""
        world = self.field_world[lo:hi] + (self.values[:3] if self.n_field else 0.0)
        turn = (Rotation.from_rotvec(self.bias_at(lo, hi)) if self.knots.size else None)
        return Rotation.from_quat(self.quaternions[lo:hi]).inv(), turn, world

    def jacobian(self, lo: int, hi: int) -> NDArray[np.float64]:
        """Return ``dB_i / d(dB_w, beta_i)`` (B, 3, m) [T, T/rad] of readings ``lo:hi``.

        Columns: ``dB_w`` (when estimated), then the bias at the reading (three axes); to
        first order in the bias for its own columns.
        """
        inverse, turn, world = self._pieces(lo, hi)
        rt = inverse.as_matrix()
        cols = []
        if self.frame == 'world' or turn is None:
            if turn is not None:
                world = turn.apply(world)
            if self.n_field:
                cols.append(rt @ turn.as_matrix() if turn is not None else rt)
            if turn is not None:
                cols.append(rt @ -skew(world))
        else:
            body = inverse.apply(world)
            if self.n_field:
                cols.append(turn.as_matrix() @ rt)
            cols.append(-skew(turn.apply(body)))
        return np.concatenate(cols, axis=2)

    def reference(self) -> NDArray[np.float64]:
        """Return the body-frame field [T] (N, 3) at the current nuisance values.

        ``R^T exp([beta]) (B_w + dB_w)`` (world frame) or ``exp([beta]) R^T (B_w + dB_w)``
        (body frame): the bias turns the reference and keeps its modulus, so the one
        direction the data cannot see, a scale of the reference against the gains, is
        ``dB_w`` along ``B_w + dB_w`` alone.
        """
        if self.n_field == 0 and self.knots.size == 0:
            return self.base.copy()
        out = np.empty_like(self.base)
        n = out.shape[0]
        for lo in range(0, n, BLOCK):
            hi = min(lo + BLOCK, n)
            inverse, turn, world = self._pieces(lo, hi)
            if turn is None:
                out[lo:hi] = inverse.apply(world)
            elif self.frame == 'world':
                out[lo:hi] = inverse.apply(turn.apply(world))
            else:
                out[lo:hi] = turn.apply(inverse.apply(world))
        return out

    def spread(self, local: NDArray[np.float64], lo: int, hi: int) -> NDArray[np.float64]:
        """Return per-reading sums ``local`` (B, m, ...) as sums per nuisance (size, ...).

        The first ``n_field`` of the m are dB_w's (summed), the last three the bias at the
        reading (shared between its two knots by the interpolation weights).
        """
        nf = self.n_field
        out = np.zeros((self.size,) + local.shape[2:])
        if nf:
            out[:3] = local[:, :3].sum(axis=0)
        if self.knots.size == 0:
            return out
        out[nf:] = self.spread_bias(local[:, nf:nf + 3], lo, hi)
        return out

    def spread_bias(self, local: NDArray[np.float64], lo: int, hi: int
                    ) -> NDArray[np.float64]:
        """Return per-reading sums of the bias's ``local`` (B, 3, ...) per knot (3K, ...)."""
        knots = np.zeros((self.knots.size, 3) + local.shape[2:])
        if self.knots.size == 1:
            knots[0] = local.sum(axis=0)
        else:
            j, w = self.interpolation(lo, hi)
            shape = (-1,) + (1,) * (local.ndim - 1)
            starts = np.concatenate([[0], np.flatnonzero(np.diff(j)) + 1])
            total = np.add.reduceat(local, starts, axis=0)
            right = np.add.reduceat(local * w.reshape(shape), starts, axis=0)
            knots[j[starts]] += total - right
            knots[j[starts] + 1] += right
        return knots.reshape((-1,) + local.shape[2:])

    def band_sums(self, local: NDArray[np.float64], lo: int, hi: int) -> NDArray[np.float64]:
        """Return the knots' block ``sum_i S_i^T Q_i S_i`` of per-reading ``Q_i`` (B, 3, 3).

        ``S_i`` maps the knots onto the bias at reading i; the block in lower banded form
        (:data:`BAND` + 1, 3K).
        """
        k = self.knots.size
        band = np.zeros((BAND + 1, 3 * k))
        if k == 1:
            ids, sums = np.zeros(1, dtype=int), {(0, 0): local.sum(axis=0)[None]}
        else:
            j, w = self.interpolation(lo, hi)
            starts = np.concatenate([[0], np.flatnonzero(np.diff(j)) + 1])
            ids = j[starts]
            v = 1.0 - w
            stacked = local[:, None] * np.stack([v * v, v * w, w * w], axis=1)[:, :, None, None]
            total = np.add.reduceat(stacked, starts, axis=0)
            sums = {(0, 0): total[:, 0], (0, 1): total[:, 1], (1, 1): total[:, 2]}
        for (a, b), blocks in sums.items():
            # block (knot j + a, knot j + b) with a <= b: stored as its transpose's lower part
            for p in range(3):
                for q in range(3):
                    d = 3 * (b - a) + p - q           # row 3(j+b)+p, column 3(j+a)+q
                    if d >= 0:
                        band[d, 3 * (ids + a) + q] += blocks[:, q, p]
        return band


@dataclasses.dataclass
class NuisanceNormal:
    """The nuisance's part of the normal equations at one point (data only, no prior)."""

    #: J_n^T W J_n: the rows of dB_w (nf, n), and the knots' block banded (BAND + 1, 3K)
    rows: NDArray[np.float64]
    band: NDArray[np.float64]
    #: (n, 3P) J_n^T W X, the linear unknowns ordered as ``normal_matrix``
    nx: NDArray[np.float64]
    #: (n, K) J_n^T W J_tau of every channel's delay
    nt: NDArray[np.float64]
    #: (n,) J_n^T W r
    nr: NDArray[np.float64]


def _weights3(w6: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return symmetric 3x3 matrices (B, 3, 3) stored as (B, 6) in PAIRS order."""
    out = np.empty((w6.shape[0], 3, 3))
    for k, (a, b) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        out[:, a, b] = w6[:, k]
        out[:, b, a] = w6[:, k]
    return out


def nuisance_normal(model: Nuisance, x, raw, winv, weight, theta,
                    channels: Sequence[Channel], time, delays, gradient_only: bool = False
                    ) -> NuisanceNormal:
    """Return the nuisance blocks of the normal equations at (theta, delays, values).

    The model's derivative by the nuisance is ``A dB_i / dn``; by ``tau_k`` ``-c_k du_k/dt``.
    What the knots share is spread in one pass per block (:meth:`Nuisance.spread_bias`).
    ``gradient_only``: ``J_n^T W r`` alone (the other blocks zero).
    """
    n = model.size
    p = x.shape[1]
    kk = len(channels)
    nf = model.n_field
    forward = theta[:, :3]
    coeff = theta[:, 4:].T
    rows = np.zeros((nf, n))
    band = np.zeros((BAND + 1, 3 * model.knots.size))
    nx = np.zeros((n, 3 * p))
    nt = np.zeros((n, kk))
    nr = np.zeros(n)
    for lo in range(0, x.shape[0], BLOCK):
        hi = min(lo + BLOCK, x.shape[0])
        nb = hi - lo
        w3 = _weights3(winv[lo:hi] * weight[lo:hi, None])
        ag = np.matmul(forward, model.jacobian(lo, hi))                    # (B, 3, m)
        v = np.matmul(w3, ag)                                               # W A G
        vt = v.transpose(0, 2, 1)                                           # (B, m, 3)
        xb = x[lo:hi]
        resid = raw[lo:hi] - xb @ theta.T
        r_n = np.matmul(vt, resid[:, :, None])[:, :, 0]                     # (B, m)
        if gradient_only:
            nr[:nf] += r_n[:, :nf].sum(axis=0)
            if model.knots.size:
                nr[nf:] += model.spread_bias(r_n[:, nf:], lo, hi)
            continue
        q = np.matmul(vt, ag)                                               # (B, m, m)
        t_n = (np.matmul(vt, np.stack([
            -ch.rate_at(time[lo:hi], delays[k])[:, None] * coeff[k][None, :]
            for k, ch in enumerate(channels)], axis=2)) if kk else np.zeros((nb, q.shape[1], 0)))
        if nf:
            rows[:, :nf] += q[:, :nf, :nf].sum(axis=0)
            nx[:nf] += (xb.T @ v[:, :, :nf].reshape(nb, 3 * nf)).reshape(
                p, 3, nf).transpose(2, 1, 0).reshape(nf, 3 * p)
            nt[:nf] += t_n[:, :nf].sum(axis=0)
            nr[:nf] += r_n[:, :nf].sum(axis=0)
        if not model.knots.size:
            continue
        # per knot axis c: x_ip V_i[a, c] (3P), r (1), the delays' (K), dB_w's (nf)
        local = np.concatenate([
            (vt[:, nf:, :, None] * xb[:, None, None, :]).reshape(nb, 3, 3 * p),
            r_n[:, nf:, None], t_n[:, nf:], q[:, nf:, :nf]], axis=2)
        spread = model.spread_bias(local, lo, hi)
        nx[nf:] += spread[:, :3 * p]
        nr[nf:] += spread[:, 3 * p]
        nt[nf:] += spread[:, 3 * p + 1:3 * p + 1 + kk]
        if nf:
            rows[:, nf:] += spread[:, 3 * p + 1 + kk:].T
        band += model.band_sums(q[:, nf:, nf:], lo, hi)
    return NuisanceNormal(rows, band, nx, nt, nr)


def nuisance_scores(model: Nuisance, x, raw, winv, weight, theta, edges: Sequence[int]
                    ) -> NDArray[np.float64]:
    """Return each time block's nuisance score (nb, n): ``sum J_n^T W r`` over its readings."""
    forward = theta[:, :3]
    out = np.zeros((len(edges) - 1, model.size))
    for j in range(len(edges) - 1):
        for lo in range(edges[j], edges[j + 1], BLOCK):
            hi = min(lo + BLOCK, edges[j + 1])
            ag = np.einsum('ab,nbm->nam', forward, model.jacobian(lo, hi))
            resid = raw[lo:hi] - x[lo:hi] @ theta.T
            wr = _apply(winv[lo:hi] * weight[lo:hi, None], resid)
            out[j] += model.spread(np.einsum('nam,na->nm', ag, wr), lo, hi)
    return out


def eliminate(dense: NDArray[np.float64], cross: NDArray[np.float64], band: NDArray[np.float64]):
    """Eliminate the knots from ``[[dense, cross^T], [cross, K]]``, K banded (lower form).

    Return (the Schur complement ``dense - cross^T K^-1 cross``, a solver of K). Raises
    ``np.linalg.LinAlgError`` when K is not positive definite.
    """
    if band.shape[1] == 0:
        return dense, None
    try:
        factor = linalg.cholesky_banded(band, lower=True)
    except (linalg.LinAlgError, ValueError) as err:
        raise np.linalg.LinAlgError("the knots' normal equations are singular") from err

    def solve(rhs: NDArray[np.float64]) -> NDArray[np.float64]:
        return linalg.cho_solve_banded((factor, True), rhs)
    return dense - cross.T @ solve(cross), solve
