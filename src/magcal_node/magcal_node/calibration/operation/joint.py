"""The joint normal equations of a fit in operation: every parameter, the knots banded.

Theta (the linear parameters, internal order), the estimated delays and the field model's
constant error are the dense part; the attitude bias's knots (:mod:`.nuisance`) a
banded block, eliminated by its Cholesky factor (:func:`.nuisance.eliminate`).
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np
from numpy.typing import NDArray

from .nuisance import BAND, eliminate, nuisance_normal, NuisanceNormal
from .solver import delay_normal, scaled_inverse, solve_scaled


@dataclasses.dataclass
class Joint:
    """The normal equations of every parameter but the knots, and the knots' (data only).

    The parameters ``a``: theta (internal order), the estimated delays, dB_w (when
    estimated); then the knots of the attitude bias, whose block is banded.
    """

    #: (m_a, m_a) J_a^T W J_a; (m_a,) the prior's information (zero but on dB_w)
    dense: NDArray[np.float64]
    prior: NDArray[np.float64]
    #: (3K, m_a) J_k^T W J_a
    cross: NDArray[np.float64]
    #: the knots' J_k^T W J_k and prior information, banded (lower form)
    band: NDArray[np.float64]
    band_prior: NDArray[np.float64]
    #: J^T W r of a (m_a,) and of the knots (3K,)
    grad: NDArray[np.float64]
    grad_knots: NDArray[np.float64]
    #: the number of theta's and the delays' entries among a
    m: int
    #: the nuisance's blocks, and whether they are this state's (not an earlier pass's)
    nuisance_normal: Optional[NuisanceNormal] = None
    fresh: bool = True

    def schur(self, scale: float = 1.0):
        """Return (the information of a after the knots, their solver) at data ``scale``."""
        return eliminate(self.dense / scale + np.diag(self.prior), self.cross / scale,
                         self.band / scale + self.band_prior)

    def marginal(self, scale: float = 1.0) -> NDArray[np.float64]:
        """Return the marginal information of (theta, delays): data over ``scale``, priors.

        The inverse of the posterior information ``J^T W J / scale + prior``, marginal for
        theta and the delays, is this matrix's inverse (Schur complements).
        """
        info, _ = self.schur(scale)
        m = self.m
        if info.shape[0] == m:
            return info
        solved, _ = solve_scaled(info[m:, m:], info[m:, :m], inverse=False)
        return info[:m, :m] - info[:m, m:] @ solved

    def field_covariance(self, scale: float = 1.0) -> NDArray[np.float64]:
        """Return dB_w's marginal covariance (nf, nf) [T^2]."""
        info, _ = self.schur(scale)
        return scaled_inverse(info)[self.m:, self.m:]


def band_product(band: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``K v`` for K symmetric in lower banded form."""
    out = band[0] * v
    for d in range(1, band.shape[0]):
        out[d:] += band[d, :-d] * v[:-d]
        out[:-d] += band[d, :-d] * v[d:]
    return out


def joint(prob, x, winv, weight, theta, hess, delays, estimated,
          stale: Optional[NuisanceNormal] = None) -> Joint:
    """Return the :class:`Joint` normal equations at (theta, delays, nuisance values).

    ``hess`` is theta's block (``normal_matrix``), which the caller has; ``stale``: the
    nuisance's blocks to use instead of this state's (its gradient is this state's).
    """
    idx = np.flatnonzero(estimated)
    p3 = 3 * x.shape[1]
    ke = idx.size
    nuis = prob.nuisance
    nf = nuis.n_field if nuis is not None else 0
    nk3 = nuis.size - nf if nuis is not None else 0
    m = p3 + ke
    dense = np.zeros((m + nf, m + nf))
    dense[:p3, :p3] = hess
    grad = np.zeros(m + nf)
    if ke:
        dn = delay_normal(x, prob.raw, winv, weight, theta, prob.channels, prob.time, delays)
        dense[p3:m, :p3] = dn.jx[idx]
        dense[:p3, p3:m] = dn.jx[idx].T
        dense[p3:m, p3:m] = dn.jj[np.ix_(idx, idx)]
        grad[p3:m] = dn.jr[idx]
    prior = np.zeros(m + nf)
    if nuis is None:
        empty = np.zeros((BAND + 1, 0))
        return Joint(dense, prior, np.zeros((0, m)), empty, empty, grad, np.zeros(0), m)
    nu = nuisance_normal(nuis, x, prob.raw, winv, weight, theta, prob.channels, prob.time,
                         delays, gradient_only=stale is not None)
    if stale is not None:
        nu = dataclasses.replace(stale, nr=nu.nr)
    field_prior, band_prior = nuis.prior_information()
    if nf:
        dense[m:, :p3] = nu.nx[:nf]
        dense[:p3, m:] = nu.nx[:nf].T
        dense[m:, p3:m] = nu.nt[:nf, idx]
        dense[p3:m, m:] = nu.nt[:nf, idx].T
        dense[m:, m:] = nu.rows[:, :nf]
        grad[m:] = nu.nr[:nf]
        prior[m:] = field_prior
    cross = np.concatenate([nu.nx[nf:], nu.nt[nf:][:, idx], nu.rows[:, nf:].T], axis=1)
    return Joint(dense, prior, cross.reshape(nk3, m + nf), nu.band, band_prior, grad,
                 nu.nr[nf:], m, nuisance_normal=nu, fresh=stale is None)
