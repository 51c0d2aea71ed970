"""Calibrations over time: fits in windows, each parameter's trend, and a drift check.

Pure (numpy only). A session of days is cut into windows of ``length_s`` (the last one may be
shorter; one shorter than half a window joins the one before it), each window is fitted on
its own (:mod:`.orbit` for the orbit scenario), and then, per parameter:

- the **trend**: a weighted linear fit of the windows' values against the windows' mid
  times, weights ``1 / sigma^2``: slope [unit/s] and intercept at the first window's mid
  time, with their 1-sigma from the weights (with one window, no slope);
- the **drift check**: a window whose value differs from the previous window's by more than
  ``threshold`` times their combined 1-sigma, ``|p_i - p_{i-1}| > k sqrt(s_i^2 +
  s_{i-1}^2)``, gets a ``parameter_drift`` warning naming the parameter, the windows and the
  difference in sigmas. Parameters a model lets drift within a window (the Ørsted b0 and S0
  with their bt and St) are compared where both windows' models meet, at their common
  boundary (:func:`compare_windows`): there an unchanged sensor's two fits agree. ``k`` is
  4 by default: the tests' level for "within the uncertainty", so that with tens of
  parameters an unchanged sensor is not flagged by chance (at k = 1 a third of the
  parameters would be).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

#: Default drift threshold [combined sigmas].
DRIFT_SIGMA = 4.0

UNITS_S = {'s': 1.0, 'm': 60.0, 'h': 3600.0, 'd': 86400.0}


def parse_window(text: str) -> float:
    """Return a window length [s] from ``'1d'``, ``'12h'``, ``'90m'`` or ``'3600s'``."""
    value = str(text).strip().lower()
    scale = 1.0
    if value and value[-1] in UNITS_S:
        scale = UNITS_S[value[-1]]
        value = value[:-1]
    try:
        length = float(value) * scale
    except ValueError:
        raise ValueError(f'a window is a number with s, m, h or d (e.g. 1d, 12h), not '
                         f'{text!r}') from None
    if not length > 0.0:
        raise ValueError(f'a window must be positive, not {text!r}')
    return length


def split_windows(time_s: NDArray[np.float64], length_s: float | None
                  ) -> list[tuple[int, int]]:
    """Return ``[(start, stop), ...]`` index ranges of sorted ``time_s`` cut every ``length_s``.

    ``None`` gives one window (the whole session). A last window shorter than half a
    window is merged into the one before it.
    """
    n = len(time_s)
    if n == 0:
        return []
    if length_s is None:
        return [(0, n)]
    t0 = float(time_s[0])
    index = np.floor((np.asarray(time_s) - t0) / length_s).astype(np.int64)
    edges = np.flatnonzero(np.diff(index)) + 1
    bounds = [0, *edges.tolist(), n]
    ranges = [(bounds[i], bounds[i + 1]) for i in range(len(bounds) - 1)]
    if len(ranges) > 1:
        last_span = float(time_s[-1] - time_s[ranges[-1][0]])
        if last_span < 0.5 * length_s:
            ranges[-2:] = [(ranges[-2][0], n)]
    return ranges


@dataclasses.dataclass(frozen=True)
class Trend:
    """One parameter's weighted linear trend over the windows."""

    name: str
    slope: float          # [unit/s]; nan with one window
    slope_std: float
    intercept: float      # at the first window's mid time [unit]
    intercept_std: float
    chi2_per_dof: float   # scatter of the windows about the line (nan with < 3 windows)


def trend(name: str, mid_s: NDArray[np.float64], values: NDArray[np.float64],
          std: NDArray[np.float64]) -> Trend:
    """Return the weighted linear trend of ``values`` (1-sigma ``std``) against ``mid_s``."""
    t = np.asarray(mid_s, dtype=float) - float(mid_s[0])
    y = np.asarray(values, dtype=float)
    w = 1.0 / np.asarray(std, dtype=float) ** 2
    if len(y) == 1:
        return Trend(name, float('nan'), float('nan'), float(y[0]), float(std[0]),
                     float('nan'))
    design = np.stack([np.ones_like(t), t], axis=1)
    normal = design.T @ (design * w[:, None])
    cov = np.linalg.inv(normal)
    coef = cov @ (design.T @ (w * y))
    dof = len(y) - 2
    chi2 = float(np.sum(w * (y - design @ coef) ** 2) / dof) if dof > 0 else float('nan')
    return Trend(name, float(coef[1]), float(np.sqrt(cov[1, 1])), float(coef[0]),
                 float(np.sqrt(cov[0, 0])), chi2)


@dataclasses.dataclass(frozen=True)
class Drift:
    """A window whose parameter left the previous window's value (the drift check)."""

    name: str
    window: int           # index of the later window
    difference: float     # [unit]
    sigmas: float         # |difference| / combined sigma

    def text(self, unit: str = '') -> str:
        """Return the warning's line."""
        return (f'parameter_drift: {self.name} changed by {self.difference:.4g}'
                f'{" " + unit if unit else ""} from window {self.window - 1} to window '
                f'{self.window} ({self.sigmas:.1f} combined sigma)')


def compare_windows(names: Sequence[str], before: NDArray[np.float64],
                    before_std: NDArray[np.float64], after: NDArray[np.float64],
                    after_std: NDArray[np.float64], threshold: float = DRIFT_SIGMA
                    ) -> list[Drift]:
    """Return the drifts between consecutive windows, row i of ``before`` against ``after``.

    Row i holds window i (``before``) and window i + 1 (``after``), each as the caller refers
    them (e.g. both at their common boundary); a drift is reported for window i + 1.
    """
    before, after = np.asarray(before, dtype=float), np.asarray(after, dtype=float)
    combined = np.sqrt(np.asarray(before_std, dtype=float) ** 2
                       + np.asarray(after_std, dtype=float) ** 2)
    out = []
    for i in range(before.shape[0]):
        diff = after[i] - before[i]
        sigmas = np.abs(diff) / combined[i]
        for j in np.flatnonzero(sigmas > threshold):
            out.append(Drift(str(names[j]), i + 1, float(diff[j]), float(sigmas[j])))
    return out


def drift_check(names: Sequence[str], values: NDArray[np.float64], std: NDArray[np.float64],
                threshold: float = DRIFT_SIGMA) -> list[Drift]:
    """Return the drifts of ``values`` (windows, parameters) beyond ``threshold`` sigmas."""
    values = np.asarray(values, dtype=float)
    std = np.asarray(std, dtype=float)
    return compare_windows(names, values[:-1], std[:-1], values[1:], std[1:], threshold)
