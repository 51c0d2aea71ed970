"""The free-mode sample set: a bounded set of readings spread over the sphere (numpy only).

A sensor turned by hand in a constant field gives readings on an ellipsoid around its offset.
:class:`SampleSet` keeps a bounded set of them for :func:`~.fitting.fit`, however long the
stream:

* **Thinning by angular distance.** The direction of each reading seen from a running centre
  estimate (an algebraic sphere fit of the kept samples, refitted on a fixed schedule of
  reading counts) falls into one cell of a fine equal-area grid (``bands`` bands uniform in
  z times ``2 * bands`` azimuth sectors: 800 cells of ~7 deg by default). Each cell holds at
  most one sample, so two kept samples are rarely closer than a cell and memory is at most
  one sample per cell: the O(1) form of ArduPilot's minimum-distance rule. A reading in an
  occupied cell replaces its sample only if it was taken while turning more slowly. After a
  refit the kept samples are binned again and a cell that now holds two keeps the slower.
* **Turning rate.** The angle between a reading's direction and that of the latest reading
  at least ``rate_window_s`` earlier, over their stamp difference [rad/s]. Readings above
  ``max_rate_rad_s`` are left out (a sensor's filter lag and the turn blur them).
* **Noise from the data.** Second differences ``r[k] - 2 r[k-1] + r[k-2]`` of consecutive
  readings taken below ``static_rate_rad_s`` (the pauses) have variance ``6 sigma^2`` per
  component; the last ``noise_window`` of them give ``sigma`` (MAD, or rms when quantized
  readings make the median zero) [raw units].
* **Coverage.** Kept samples per cell of the 48-cell equal-area grid of :mod:`.robust`, and
  the directions still missing in words (:meth:`SampleSet.missing_directions`).

:meth:`SampleSet.add` takes one reading (a few microseconds; O(1) amortized: the refit and
rebinning cost O(cells) once per ``refit_every`` readings); :meth:`SampleSet.add_batch` takes
many at once, vectorized, with exactly the same result. Raw readings in tesla (or counts),
stamps in seconds.
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import math
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputDataError
from ..numerics.robust import direction_cells, MAD_TO_STD
from .data import CalibrationData

#: The 26 directions a missing region is named by: 6 axes, 12 edges, 8 corners of a cube.
_STEPS = sorted((v for v in itertools.product((-1, 0, 1), repeat=3) if any(v)),
                key=lambda v: sum(map(abs, v)))
_LABELS = [''.join(('+' if s > 0 else '-') + a for s, a in zip(v, 'xyz') if s) for v in _STEPS]
_DIRECTIONS = np.array(_STEPS, dtype=np.float64)
_DIRECTIONS /= np.linalg.norm(_DIRECTIONS, axis=1, keepdims=True)


@dataclasses.dataclass(frozen=True)
class MissingDirection:
    """A direction of the field with no kept sample near it.

    ``label`` (``'-z'``, ``'+x-y'``), the unit ``direction`` in the sensor frame, the angle to
    the nearest kept sample [deg] and the ``text`` that says what to do.
    """

    label: str
    direction: tuple[float, float, float]
    nearest_deg: float
    text: str


class SampleSet:
    """A bounded set of readings spread over the sphere (see the module docstring)."""

    def __init__(self, bands: int = 20, max_rate_rad_s: float = 2.0,
                 static_rate_rad_s: float = 0.1, rate_window_s: float = 0.2,
                 refit_every: int = 10000, noise_window: int = 4096,
                 frame_id: str = '', units: str = 'T') -> None:
        """Keep at most ``2 * bands**2`` samples (``bands`` >= 3); rates in rad/s, times in s."""
        if int(bands) < 3:
            raise InputDataError(f'bands must be at least 3, got {bands}')
        if not (max_rate_rad_s > static_rate_rad_s > 0.0 and rate_window_s > 0.0):
            raise InputDataError('need max_rate_rad_s > static_rate_rad_s > 0 and '
                                 'rate_window_s > 0')
        if int(refit_every) < 1 or int(noise_window) < 16:
            raise InputDataError('refit_every must be >= 1 and noise_window >= 16')
        self.bands = int(bands)
        self.sectors = 2 * self.bands
        self.capacity = self.bands * self.sectors
        self.max_rate = float(max_rate_rad_s)
        self.static_rate = float(static_rate_rad_s)
        self.window = float(rate_window_s)
        self.refit_every = int(refit_every)
        self.frame_id = frame_id
        self.units = units
        self.raw = np.zeros((self.capacity, 3))
        self.stamp = np.zeros(self.capacity)
        self.rate = np.zeros(self.capacity)
        self._slot_cell = np.full(self.capacity, -1, dtype=np.intp)
        self._cell_slot = np.full(self.capacity, -1, dtype=np.intp)
        self._free = list(range(self.capacity - 1, -1, -1))
        self.centre = np.zeros(3)
        self._c = [0.0, 0.0, 0.0]
        self._history: collections.deque = collections.deque()   # (stamp, x, y, z)
        self._previous: list[tuple[float, float, float]] = []    # the last two readings
        self._noise = np.zeros((int(noise_window), 3))
        self._noise_n = 0
        self._next_refit = 64
        self.counts = {'seen': 0, 'fast': 0, 'non_finite': 0, 'out_of_order': 0}
        self._last_stamp = -math.inf

    # -- intake ------------------------------------------------------------------------------

    def __len__(self) -> int:
        """Return the number of kept samples."""
        return self.capacity - len(self._free)

    @property
    def nbytes(self) -> int:
        """Return the bytes of the preallocated arrays (constant: the memory bound)."""
        return (self.raw.nbytes + self.stamp.nbytes + self.rate.nbytes
                + self._slot_cell.nbytes + self._cell_slot.nbytes + self._noise.nbytes)

    def add(self, raw: ArrayLike, stamp_s: float) -> bool:
        """Take one reading (raw (3,) [T], header stamp [s]); return whether it was kept."""
        x, y, z = float(raw[0]), float(raw[1]), float(raw[2])
        t = float(stamp_s)
        counts = self.counts
        counts['seen'] += 1
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
                and math.isfinite(t)):
            counts['non_finite'] += 1
            return False
        if t <= self._last_stamp:
            counts['out_of_order'] += 1
            return False
        self._last_stamp = t
        cx, cy, cz = self._c
        history = self._history
        limit = t - self.window
        while len(history) >= 2 and history[1][0] <= limit:
            history.popleft()
        dx, dy, dz = x - cx, y - cy, z - cz
        norm = math.sqrt(dx * dx + dy * dy + dz * dz) or 1.0
        ux, uy, uz = dx / norm, dy / norm, dz / norm
        rate = 0.0
        if history:
            ta, ax, ay, az = history[0]
            ax, ay, az = ax - cx, ay - cy, az - cz
            an = math.sqrt(ax * ax + ay * ay + az * az) or 1.0
            dot = (ux * ax + uy * ay + uz * az) / an
            rate = math.acos(max(-1.0, min(1.0, dot))) / (t - ta)
        history.append((t, x, y, z))
        previous = self._previous
        if len(previous) == 2 and rate < self.static_rate:
            (px, py, pz), (qx, qy, qz) = previous
            row = self._noise[self._noise_n % self._noise.shape[0]]
            row[0], row[1], row[2] = x - 2.0 * qx + px, y - 2.0 * qy + py, z - 2.0 * qz + pz
            self._noise_n += 1
        previous.append((x, y, z))
        if len(previous) > 2:
            del previous[0]
        kept = False
        if rate > self.max_rate:
            counts['fast'] += 1
        else:
            band = min(int((uz + 1.0) * 0.5 * self.bands), self.bands - 1)
            sector = min(int((math.atan2(uy, ux) + math.pi) * self.sectors / (2.0 * math.pi)),
                         self.sectors - 1)
            cell = band * self.sectors + sector
            slot = self._cell_slot[cell]
            if slot < 0:
                slot = self._free.pop()
                self._cell_slot[cell] = slot
                self._slot_cell[slot] = cell
                kept = True
            elif rate < self.rate[slot]:
                kept = True
            if kept:
                self.raw[slot, 0], self.raw[slot, 1], self.raw[slot, 2] = x, y, z
                self.stamp[slot] = t
                self.rate[slot] = rate
        if counts['seen'] >= self._next_refit:
            self._refit()
        return kept

    def add_batch(self, raw: ArrayLike, stamps_s: ArrayLike) -> int:
        """Take readings (raw (n, 3) [T], stamps (n,) [s]) as :meth:`add` would, vectorized.

        Returns how many of them are kept when the batch is done.
        """
        raw = np.asarray(raw, dtype=np.float64).reshape(-1, 3)
        stamps = np.asarray(stamps_s, dtype=np.float64).ravel()
        if stamps.shape[0] != raw.shape[0]:
            raise InputDataError(f'{raw.shape[0]} readings but {stamps.shape[0]} stamps')
        marker = self._last_stamp
        start = 0
        while start < len(stamps):
            stop = min(len(stamps), start + self._next_refit - self.counts['seen'])
            self._add_chunk(raw[start:stop], stamps[start:stop])
            start = stop
            if self.counts['seen'] >= self._next_refit:
                self._refit()
        return int(np.count_nonzero(self.stamp[self._occupied()] > marker))

    def _add_chunk(self, raw: NDArray[np.float64], t: NDArray[np.float64]) -> None:
        counts = self.counts
        n = len(t)
        counts['seen'] += n
        finite = np.isfinite(raw).all(axis=1) & np.isfinite(t)
        counts['non_finite'] += int(n - np.count_nonzero(finite))
        raw, t = raw[finite], t[finite]
        if not len(t):
            return
        running = np.maximum.accumulate(np.concatenate([[self._last_stamp], t]))[:-1]
        ordered = t > running
        counts['out_of_order'] += int(len(t) - np.count_nonzero(ordered))
        raw, t = raw[ordered], t[ordered]
        if not len(t):
            return
        self._last_stamp = float(t[-1])
        centre = self.centre
        h = len(self._history)
        hist = np.array(self._history, dtype=np.float64).reshape(h, 4)
        all_t = np.concatenate([hist[:, 0], t])
        all_raw = np.concatenate([hist[:, 1:], raw])
        d = all_raw - centre
        norm = np.sqrt(np.einsum('ij,ij->i', d, d))
        norm[norm == 0.0] = 1.0
        u = d / norm[:, None]
        # The latest earlier reading at least a window before, else the oldest one kept.
        anchor = np.maximum(np.searchsorted(all_t, t - self.window, side='right') - 1, 0)
        positions = np.arange(h, h + len(t))
        rate = np.zeros(len(t))
        has = anchor < positions                  # all but the very first reading
        dot = np.clip(np.einsum('ij,ij->i', u[positions[has]], u[anchor[has]]), -1.0, 1.0)
        rate[has] = np.arccos(dot) / (t[has] - all_t[anchor[has]])
        last_anchor = int(anchor[-1])
        self._history = collections.deque(map(tuple, np.column_stack([all_t, all_raw])
                                              [last_anchor:].tolist()))
        prev = np.array(self._previous, dtype=np.float64).reshape(-1, 3)
        seq = np.concatenate([prev, raw])
        p = len(prev)
        second = seq[2:] - 2.0 * seq[1:-1] + seq[:-2]     # for readings p.. of seq, k >= 2
        static = rate[max(0, 2 - p):] < self.static_rate
        self._push_noise(second[static])
        self._previous = [tuple(r) for r in seq[-2:].tolist()]
        fast = rate > self.max_rate
        counts['fast'] += int(np.count_nonzero(fast))
        slow = ~fast
        uk = u[positions][slow]
        cells = self._cells(uk)
        self._offer(cells, raw[slow], t[slow], rate[slow])

    def _push_noise(self, rows: NDArray[np.float64]) -> None:
        size = self._noise.shape[0]
        if len(rows) > size:
            rows = rows[-size:]
            self._noise_n += len(rows) - size      # as if the dropped ones had been written
        index = (self._noise_n + np.arange(len(rows))) % size
        self._noise[index] = rows
        self._noise_n += len(rows)

    def _cells(self, u: NDArray[np.float64]) -> NDArray[np.intp]:
        band = np.minimum(((u[:, 2] + 1.0) * 0.5 * self.bands).astype(np.intp), self.bands - 1)
        sector = np.minimum(((np.arctan2(u[:, 1], u[:, 0]) + math.pi)
                             * (self.sectors / (2.0 * math.pi))).astype(np.intp),
                            self.sectors - 1)
        return band * self.sectors + sector

    def _offer(self, cells, raw, t, rate) -> None:
        """Give readings to their cells as :meth:`add` does in turn, vectorized.

        Per cell the slowest reading, the earliest of equals, takes an empty cell or replaces
        a sample taken while turning faster.
        """
        if not len(cells):
            return
        order = np.lexsort((np.arange(len(cells)), rate, cells))
        first = np.ones(len(order), dtype=bool)
        first[1:] = cells[order[1:]] != cells[order[:-1]]
        pick = order[first]
        cells, raw, t, rate = cells[pick], raw[pick], t[pick], rate[pick]
        slot = self._cell_slot[cells]
        empty = slot < 0
        take = empty | (rate < self.rate[np.where(empty, 0, slot)])
        if np.any(empty):
            new = np.array([self._free.pop() for _ in range(int(np.count_nonzero(empty)))],
                           dtype=np.intp)
            slot[empty] = new
            self._cell_slot[cells[empty]] = new
            self._slot_cell[new] = cells[empty]
        slot = slot[take]
        self.raw[slot] = raw[take]
        self.stamp[slot] = t[take]
        self.rate[slot] = rate[take]

    # -- centre and rebinning ----------------------------------------------------------------

    def _occupied(self) -> NDArray[np.intp]:
        return np.flatnonzero(self._slot_cell >= 0)

    def _refit(self) -> None:
        """Refit the centre (sphere fit of the kept samples) and bin them again."""
        seen = self.counts['seen']
        self._next_refit = (min(2 * self._next_refit, self._next_refit + self.refit_every)
                            if self._next_refit < self.refit_every
                            else self._next_refit + self.refit_every)
        while self._next_refit <= seen:
            self._next_refit += self.refit_every
        slots = self._occupied()
        if len(slots) < 10:
            return
        raw = self.raw[slots]
        mean = raw.mean(axis=0)
        d = raw - mean
        scale = float(np.sqrt(np.mean(np.einsum('ij,ij->i', d, d)))) or 1.0
        d = d / scale
        design = np.column_stack([2.0 * d, np.ones(len(d))])
        solution, _, rank, singular = np.linalg.lstsq(design, np.einsum('ij,ij->i', d, d),
                                                      rcond=None)
        if rank < 4 or singular[-1] < 1e-3 * singular[0]:
            return
        centre = mean + scale * solution[:3]
        radius2 = solution[3] + float(solution[:3] @ solution[:3])
        if not (np.all(np.isfinite(centre)) and radius2 > 0.0):
            return
        self.centre = centre
        self._c = centre.tolist()
        self._rebin(slots)

    def _rebin(self, slots: NDArray[np.intp]) -> None:
        raw, t, rate = self.raw[slots].copy(), self.stamp[slots].copy(), self.rate[slots].copy()
        self._slot_cell[:] = -1
        self._cell_slot[:] = -1
        self._free = list(range(self.capacity - 1, -1, -1))
        self._offer(self._cells(self._unit(raw)), raw, t, rate)

    def _unit(self, raw: NDArray[np.float64]) -> NDArray[np.float64]:
        d = raw - self.centre
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        norm[norm == 0.0] = 1.0
        return d / norm

    # -- what it reports ---------------------------------------------------------------------

    def directions(self) -> NDArray[np.float64]:
        """Return the kept samples' unit vectors (k, 3) seen from the centre."""
        return self._unit(self.raw[self._occupied()])

    def coverage_cells(self) -> NDArray[np.int64]:
        """Return the kept samples per cell (48,) of the equal-area grid of :mod:`.robust`."""
        return np.bincount(direction_cells(self.directions()), minlength=48)

    def coverage(self) -> float:
        """Return the fraction (0..1) of the 48 cells holding at least one kept sample."""
        return float(np.count_nonzero(self.coverage_cells())) / 48.0

    def noise_std(self) -> Optional[float]:
        """Return the noise std per component [raw units] from the pauses, None before 32."""
        n = min(self._noise_n, self._noise.shape[0])
        if n < 32:
            return None
        values = np.abs(self._noise[:n]).ravel()
        median = float(np.median(values))
        if median > 0.0:
            return MAD_TO_STD * median / math.sqrt(6.0)
        return float(np.sqrt(np.mean(values ** 2) / 6.0)) or None

    def missing_directions(self, gap_deg: float = 40.0, inclination_deg: Optional[float] = None
                           ) -> list[MissingDirection]:
        """Return the directions with no kept sample within ``gap_deg``, emptiest first.

        Named in words a person can act on; ``inclination_deg`` (the field's dip below the
        horizon, positive down as in the northern hemisphere) turns "along the field" into
        up, down or north.
        """
        units = self.directions()
        if len(units):
            nearest = np.degrees(np.arccos(np.clip((_DIRECTIONS @ units.T).max(axis=1),
                                                   -1.0, 1.0)))
        else:
            nearest = np.full(len(_DIRECTIONS), 180.0)
        out = []
        for i in np.argsort(-nearest, kind='stable').tolist():
            if nearest[i] <= gap_deg:
                break
            label = _LABELS[i]
            out.append(MissingDirection(label, tuple(_DIRECTIONS[i].tolist()),
                                        float(nearest[i]),
                                        _words(label, float(nearest[i]), inclination_deg)))
        return out

    def to_calibration_data(self) -> CalibrationData:
        """Return the kept samples in stamp order, with the noise estimate as ``raw_std``."""
        slots = self._occupied()
        if not len(slots):
            raise InputDataError('the sample set holds no samples yet')
        slots = slots[np.argsort(self.stamp[slots], kind='stable')]
        sigma = self.noise_std()
        raw_std = np.full(len(slots), sigma) if sigma else None
        return CalibrationData(self.raw[slots].copy(), time=self.stamp[slots].copy(),
                               raw_std=raw_std, frame_id=self.frame_id, units=self.units)


def _axis(label: str, flip: bool = False) -> str:
    """Return the label as the sensor's axis ('-z') or direction ('+x-y'), flipped if asked."""
    if flip:
        label = label.translate(str.maketrans('+-', '-+'))
    return f'{label} axis' if len(label) == 2 else f'{label} direction'


def _words(label: str, nearest_deg: float, inclination_deg: Optional[float]) -> str:
    """Return what to do so that the field falls along ``label`` in the sensor frame."""
    why = f'(no samples within {nearest_deg:.0f}° of the field along {label})'
    if inclination_deg is None:
        return f"point the sensor's {_axis(label)} along the field {why}"
    if abs(inclination_deg) < 30.0:
        return f"point the sensor's {_axis(label)} north, level {why}"
    if inclination_deg > 0.0:   # the field points down: put label down, its opposite up
        return f"point the sensor's {_axis(label, flip=True)} up {why}"
    return f"point the sensor's {_axis(label)} up {why}"
