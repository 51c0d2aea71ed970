"""The calibration node's attitude mode (``reference: attitude``), without ROS.

A vehicle in operation knows its attitude (an AHRS or EKF orientation) and where it is (GPS,
or a site): the field model (IGRF-14, :mod:`magcal_node.field.geomagnetic`) rotated by the
attitude into the body frame is then the reference vector of every reading, and the
vehicle's own currents are regressor channels of the model (issue 28)::

    raw = A R(q)^T B_world + b + sum_k c_k u_k(t - tau_k) + noise

:class:`AttitudeSamples` keeps the readings [T], the attitude quaternions (x, y, z, w; body
to world, ENU/FLU), the positions (or a fixed site) and every regressor channel's values, as
they arrive; :meth:`AttitudeSamples.data` builds the estimator's
:class:`~magcal_node.calibration.operation.fit.OperationData` of them and
:meth:`AttitudeSamples.fit` calls :func:`~magcal_node.calibration.operation.fit.fit_operation`.
:meth:`AttitudeSamples.guidance` says what the vehicle should do next: turn through more
attitudes while offsets or gains are undetermined, run the motors up and down while a
coupling or a delay is.

Readings are kept where the attitude covers them: between two attitude samples at most
``max_gap_s`` apart (the others are counted, ``no attitude``), and, with channels, where
every channel has values at ``t - tau`` for any delay up to ``max_delay_s``.
"""

from __future__ import annotations

import copy
import datetime
import math
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ..calibration.errors import InputDataError
from ..calibration.models.interference import Regressor
from ..calibration.numerics.robust import direction_cells
from ..calibration.operation.nuisance import DEFAULT_BIAS_STD_DEG, DEFAULT_BIAS_TIME_S
from ..field.geomagnetic import igrf_enu, Site
from ..field.reference_field import stamp_date
from .accumulator import take_frame
from .attitude_messages import Channel

#: Readings a fit needs at least (the 12 parameters and a few per channel, many times over).
MIN_READINGS = 200
#: Quaternions whose norm is farther than this from 1 are refused (counted, ``not unit``).
UNIT_TOLERANCE = 1e-3
#: The body-frame field directions the status and the guidance look at, at most.
COVERAGE_SUBSAMPLE = 4000

#: What the guidance asks for.
TURN = 'turn the vehicle through more attitudes (roll and pitch it, not only yaw)'
LOAD = 'run the motors up and down'
#: What the status says once the latest fit left nothing undetermined.
READY = 'every attitude and load the fit needs is there'


class Buffer:
    """A growable float64 table (N, width), its first column a stamp [s]."""

    def __init__(self, width: int, max_rows: int = 10_000_000) -> None:
        """Start empty; rows past ``max_rows`` are refused (``append`` returns False)."""
        self.width = width
        self.max_rows = max_rows
        self.clear()

    def copy(self) -> 'Buffer':
        """Return a copy holding the same rows (and nothing shared)."""
        out = Buffer(self.width, self.max_rows)
        out._rows = self.view().copy() if self._n else out._rows
        out._n = self._n
        return out

    def clear(self) -> None:
        """Forget every row."""
        self._rows = np.empty((256, self.width))
        self._n = 0

    def __len__(self) -> int:
        """Return the rows held."""
        return self._n

    def append(self, row: Sequence[float]) -> bool:
        """Append one row; return False (and keep nothing) once ``max_rows`` are held."""
        if self._n >= self.max_rows:
            return False
        if self._n == self._rows.shape[0]:
            grown = np.empty((2 * self._n, self.width))
            grown[:self._n] = self._rows
            self._rows = grown
        self._rows[self._n] = row
        self._n += 1
        return True

    def view(self) -> NDArray[np.float64]:
        """Return the rows held (a view: copy it to keep it past the next append)."""
        return self._rows[:self._n]

    def sorted(self) -> NDArray[np.float64]:
        """Return a copy of the rows in stamp order, one row per stamp (the last one)."""
        rows = self.view()
        order = np.argsort(rows[:, 0], kind='stable')
        rows = rows[order]
        if rows.shape[0] > 1:
            keep = np.append(np.diff(rows[:, 0]) > 0.0, True)
            rows = rows[keep]
        return rows


def enu(ned: ArrayLike) -> NDArray[np.float64]:
    """Return a north-east-down vector (..., 3) in east-north-up."""
    v = np.asarray(ned, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


class AttitudeSamples:
    """The attitude mode's buffers, and the data, fit and guidance made of them."""

    def __init__(self, channels: Sequence[Channel] = (), site: Optional[Site] = None,
                 date: Optional[datetime.date] = None,
                 attitude_std_rad: float = math.radians(0.3),
                 field_model_std_T: float = 100e-9,
                 attitude_bias_std_rad: Sequence[float] = (
                     math.radians(DEFAULT_BIAS_STD_DEG),) * 3,
                 attitude_bias_time_s: float = DEFAULT_BIAS_TIME_S, max_gap_s: float = 0.5,
                 max_delay_s: float = 1.0, estimate_delays: bool = True,
                 frame_id: str = '', max_readings: int = 2_000_000) -> None:
        """Keep the readings of ``frame_id`` ('' : the first frame seen).

        ``site``: the field model's place when no position arrives (None: positions are
        needed); ``date``: IGRF's date (None: as ``magcal fit`` has it, the UTC date of the
        first reading's stamp if the stamps are wall-clock time, else today).
        ``attitude_std_rad`` [rad, per axis] and ``field_model_std_T`` [T, per component]
        are the reference's 1-sigma errors the fit weighs the samples with (the attitude's
        white part; the field model's the prior of its constant error), and
        ``attitude_bias_std_rad`` [rad, per world axis] and ``attitude_bias_time_s`` [s] the
        prior of the attitude's slow bias (:mod:`~magcal_node.calibration.operation.fit`).
        ``max_gap_s`` [s]: the longest attitude gap a reading is interpolated across;
        ``max_delay_s`` [s]: the longest channel delay.
        """
        self.channels = list(channels)
        names = [c.name for c in self.channels]
        if len(set(names)) != len(names):
            raise InputDataError(f'two current channels share a name: {", ".join(names)}')
        self.site = site
        self._date = date
        self.attitude_std_rad = float(attitude_std_rad)
        self.field_model_std_T = float(field_model_std_T)
        self.attitude_bias_std_rad = [float(v) for v in attitude_bias_std_rad]
        self.attitude_bias_time_s = float(attitude_bias_time_s)
        self.max_gap_s = float(max_gap_s)
        self.max_delay_s = float(max_delay_s)
        self.estimate_delays = bool(estimate_delays)
        self.max_readings = int(max_readings)
        self._frame_id = frame_id
        self.reset()

    # -- taking messages ---------------------------------------------------------------------

    def reset(self) -> None:
        """Forget every reading, attitude, position and channel value (the options stay)."""
        self.frame_id = self._frame_id
        self.body_frame_id = ''
        self._readings = Buffer(4, self.max_readings)
        self._attitude = Buffer(5, 4 * self.max_readings)
        self._positions = Buffer(4, self.max_readings)
        self._values = {c.name: Buffer(2, self.max_readings) for c in self.channels}
        self._temperatures = {w: Buffer(2, self.max_readings) for w in ('sensor', 'electronics')}
        self._status_field: Optional[tuple] = None
        self.counts = {'readings': 0, 'other_frame': 0, 'non_finite': 0, 'full': 0,
                       'attitude': 0, 'no_orientation': 0, 'not_unit': 0, 'positions': 0,
                       'no_fix': 0, 'channel_non_finite': 0}

    def snapshot(self) -> 'AttitudeSamples':
        """Return a copy of what is held (the buffers copied), to build the data from."""
        out = copy.copy(self)
        out._readings = self._readings.copy()
        out._attitude = self._attitude.copy()
        out._positions = self._positions.copy()
        out._values = {name: buffer.copy() for name, buffer in self._values.items()}
        out._temperatures = {name: buffer.copy() for name, buffer in self._temperatures.items()}
        out.counts = dict(self.counts)
        return out

    def add_reading(self, stamp_s: float, raw: ArrayLike, frame_id: str = '') -> None:
        """Take one reading: header stamp [s], raw (3,) [T], the sensor frame."""
        self.counts['readings'] += 1
        if not take_frame(self, frame_id):
            self.counts['other_frame'] += 1
            return
        x, y, z = (float(v) for v in np.asarray(raw, dtype=float).reshape(3))
        if not all(math.isfinite(v) for v in (stamp_s, x, y, z)):
            self.counts['non_finite'] += 1
            return
        if not self._readings.append((stamp_s, x, y, z)):
            self.counts['full'] += 1

    def add_attitude(self, stamp_s: float, quaternion_xyzw: Optional[Sequence[float]],
                     frame_id: str = '') -> None:
        """Take one attitude: stamp [s], quaternion (x, y, z, w) body to world, or None.

        None (an Imu without orientation) is counted ``no_orientation``; a non-finite or
        non-unit quaternion ``not_unit``; a nearly unit one is normalised.
        """
        if quaternion_xyzw is None:
            self.counts['no_orientation'] += 1
            return
        q = np.asarray(quaternion_xyzw, dtype=float).reshape(4)
        norm = float(np.linalg.norm(q))
        if not (math.isfinite(stamp_s) and np.isfinite(q).all()
                and abs(norm - 1.0) <= UNIT_TOLERANCE):
            self.counts['not_unit'] += 1
            return
        if frame_id and not self.body_frame_id:
            self.body_frame_id = frame_id
        self.counts['attitude'] += 1
        self._attitude.append((stamp_s, *(q / norm)))

    def add_position(self, stamp_s: float, position: Optional[Sequence[float]]) -> None:
        """Take one position: stamp [s], (latitude [deg], longitude [deg], altitude [m])."""
        if position is None or not math.isfinite(stamp_s):
            self.counts['no_fix'] += 1
            return
        latitude, longitude, altitude = (float(v) for v in position)
        if not math.isfinite(altitude):
            altitude = 0.0
        try:
            Site(latitude, longitude, altitude)
        except ValueError:
            self.counts['no_fix'] += 1
            return
        self.counts['positions'] += 1
        self._positions.append((stamp_s, latitude, longitude, altitude))

    def add_value(self, name: str, stamp_s: float, value: float) -> None:
        """Take one value of channel ``name`` at ``stamp_s`` [s] (non-finite: counted)."""
        if not (math.isfinite(stamp_s) and math.isfinite(value)):
            self.counts['channel_non_finite'] += 1
            return
        self._values[name].append((stamp_s, value))

    def add_temperature(self, which: str, stamp_s: float, celsius: float) -> None:
        """Take a temperature (``which``: sensor or electronics) for a model with its terms."""
        if math.isfinite(stamp_s) and math.isfinite(celsius) and which in self._temperatures:
            self._temperatures[which].append((stamp_s, celsius))

    def add_scalar(self, stamp_s: float, field_T: float, variance_T2: float = math.nan) -> None:
        """Ignore a scalar reference reading: the reference is the attitude and the model."""

    def add_command(self, event: Any) -> None:
        """Ignore a coil announcement: the attitude mode has no coil."""

    def replay(self, records: Sequence) -> int:
        """Take a journal's records as the node's callbacks did; return how many were taken.

        Kinds: ``r`` reading, ``q`` attitude ``[q, stamp, x, y, z, w, frame]`` (``[q, stamp,
        frame]``: a message without orientation), ``p`` position ``[p, stamp, lat, lon,
        alt]`` (``[p, stamp]``: no fix), ``u`` channel value ``[u, name, stamp, value]``,
        ``t`` temperature, ``x`` reset; others (coil steps, scalar readings) and values of
        channels this node does not have are passed over. Every count comes back as it was.
        """
        taken = 0
        for record in records:
            kind = record[0]
            if kind == 'r':
                self.add_reading(record[1], record[2:5], record[5])
            elif kind == 'q':
                self.add_attitude(record[1], record[2:6] if len(record) > 3 else None,
                                  record[-1])
            elif kind == 'p':
                self.add_position(record[1], record[2:5] if len(record) > 2 else None)
            elif kind == 'u' and record[1] in self._values:
                self.add_value(record[1], record[2], record[3])
            elif kind == 't':
                self.add_temperature(record[1], record[2], record[3])
            elif kind == 'x':
                self.reset()
            else:
                continue
            taken += 1
        return taken

    @property
    def readings(self) -> int:
        """Return the readings taken (kept or not)."""
        return self.counts['readings']

    @property
    def kept(self) -> int:
        """Return the readings held for a fit."""
        return len(self._readings)

    @property
    def attitudes(self) -> int:
        """Return the attitudes held (taken live or replayed from the journal)."""
        return len(self._attitude)

    # -- the reference ---------------------------------------------------------------------

    def _field_enu(self, latitude: ArrayLike, longitude: ArrayLike, altitude: ArrayLike
                   ) -> NDArray[np.float64]:
        """Return IGRF-14 at positions (N,) in ENU [T] (N, 3), as ``magcal fit`` has it.

        :func:`magcal_node.field.geomagnetic.igrf_enu` (one evaluation per cell of its grid): the
        live fit and the offline fit of its bag then have the same field to the last digit.
        """
        return igrf_enu(latitude, longitude, altitude, self.date)

    @property
    def date(self) -> datetime.date:
        """Return the date IGRF is evaluated on (see the constructor)."""
        if self._date is not None:
            return self._date
        readings = self._readings.view()
        first = stamp_date(readings[:, 0]) if readings.shape[0] else None
        return first or datetime.datetime.now(datetime.timezone.utc).date()

    def field_world(self, time_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the field model in the world frame (ENU) [T] at ``time_s`` (N, 3).

        At the fixed site, or at the positions interpolated in time (held beyond the first
        and the last fix). InputDataError without either.
        """
        time_s = np.asarray(time_s, dtype=float)
        if len(self._positions) == 0:
            if self.site is None:
                raise InputDataError('no position yet: give a NavSatFix topic with a fix, '
                                     'or a site (latitude, longitude)')
            field = self._field_enu(self.site.latitude_deg, self.site.longitude_deg,
                                    self.site.altitude_m)[0]
            return np.broadcast_to(field, (time_s.size, 3)).copy()
        fixes = self._positions.sorted()
        field = self._field_enu(fixes[:, 1], fixes[:, 2], fixes[:, 3])
        if fixes.shape[0] == 1:
            return np.broadcast_to(field[0], (time_s.size, 3)).copy()
        return np.column_stack([np.interp(time_s, fixes[:, 0], field[:, k]) for k in range(3)])

    def _latest_field(self) -> NDArray[np.float64]:
        """Return the field model [T] (3,) at the site or the latest fix, for the status.

        One IGRF evaluation per 0.01 deg or 100 m the vehicle moves, not one per fix every
        status: the directions of the status need the field to a degree, not to the last digit.
        """
        if len(self._positions) == 0:
            key: tuple = ('site', self.date)
            where = (self.site.latitude_deg, self.site.longitude_deg, self.site.altitude_m)
        else:
            where = tuple(self._positions.view()[-1, 1:])
            key = (round(where[0], 2), round(where[1], 2), round(where[2], -2), self.date)
        if self._status_field is None or self._status_field[0] != key:
            self._status_field = (key, self._field_enu(*where)[0])
        return self._status_field[1]

    def _covered(self, t: NDArray[np.float64], attitude_t: NDArray[np.float64]
                 ) -> NDArray[np.bool_]:
        """Return which stamps lie between two attitude samples at most max_gap_s apart."""
        if attitude_t.size < 2:
            return np.zeros(t.shape, dtype=bool)
        after = np.searchsorted(attitude_t, t, side='left')
        exact = attitude_t[np.minimum(after, attitude_t.size - 1)] == t
        inside = (after > 0) & (after < attitude_t.size)
        after = np.clip(after, 1, attitude_t.size - 1)
        gap = attitude_t[after] - attitude_t[after - 1]
        return (inside & (gap <= self.max_gap_s)) | exact

    def _channel_window(self) -> tuple[float, float]:
        """Return the stamps [s] within every channel's span.

        Only readings outside it are left out, as ``magcal fit`` leaves them: within a delay
        of a channel's ends the fit holds its first or last value, so the live fit and the
        offline fit of its bag hold the same readings.
        """
        lo, hi = -math.inf, math.inf
        margin = 0.0
        for channel in self.channels:
            values = self._values[channel.name].view()
            if values.shape[0] < 2:
                raise InputDataError(f'no values yet on the current channel {channel.source}')
            lo = max(lo, float(values[:, 0].min()) + margin)
            hi = min(hi, float(values[:, 0].max()) - margin)
        return lo, hi

    # -- fitting -----------------------------------------------------------------------------

    def missing(self) -> Optional[str]:
        """Say what is missing before a fit makes sense, or None when there is enough."""
        if self.readings == 0:
            return 'no magnetometer readings received yet'
        if self.counts['attitude'] == 0:
            extra = (f' ({self.counts["no_orientation"]} without orientation, '
                     f'{self.counts["not_unit"]} not unit)'
                     if self.counts['no_orientation'] or self.counts['not_unit'] else '')
            return f'no attitude received yet{extra}'
        if self.site is None and len(self._positions) == 0:
            return (f'no position fix received yet ({self.counts["no_fix"]} messages '
                    'without a fix)')
        for channel in self.channels:
            if len(self._values[channel.name]) < 2:
                return f'no values received yet on the current channel {channel.source}'
        return None

    def _selection(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return (readings in stamp order (N, 4), attitude rows (M, 5)) of the fit."""
        readings = self._readings.sorted()
        attitude = self._attitude.sorted()
        keep = self._covered(readings[:, 0], attitude[:, 0])
        if self.channels:
            lo, hi = self._channel_window()
            keep &= (readings[:, 0] >= lo) & (readings[:, 0] <= hi)
        return readings[keep], attitude

    def data(self, temperatures: bool = False):
        """Return the :class:`OperationData` of what is held (InputDataError if not enough).

        ``temperatures``: give the temperatures at the readings too (for a model with
        temperature terms; every kept reading needs them then).
        """
        from ..calibration.operation.fit import OperationData, slerp_attitude

        missing = self.missing()
        if missing is not None:
            raise InputDataError(missing)
        readings, attitude = self._selection()
        n = readings.shape[0]
        if n < MIN_READINGS:
            covered = 'the attitude and the channels' if self.channels else 'the attitude'
            raise InputDataError(f'{n} readings covered by {covered} so far (of {self.kept} '
                                 f'kept); the fit needs at least {MIN_READINGS}')
        t = readings[:, 0]
        q = slerp_attitude(attitude[:, 0], attitude[:, 1:], t, max_gap_s=self.max_gap_s)
        regressors = []
        for channel in self.channels:
            values = self._values[channel.name].sorted()
            regressors.append(Regressor(name=channel.name, source=channel.source,
                                        unit=channel.unit, time=values[:, 0],
                                        value=values[:, 1]))
        extra = {}
        if temperatures:
            for which, buffer in self._temperatures.items():
                rows = buffer.sorted()
                if rows.shape[0]:
                    extra[f'temperature_{which}'] = np.interp(t, rows[:, 0], rows[:, 1])
        return OperationData(
            raw=readings[:, 1:].copy(), time=t.copy(), attitude=q,
            field_world=self.field_world(t), regressors=regressors,
            attitude_std_rad=self.attitude_std_rad, field_model_std_T=self.field_model_std_T,
            attitude_bias_std_rad=list(self.attitude_bias_std_rad),
            attitude_bias_time_s=self.attitude_bias_time_s,
            frame_id=self.frame_id, reference_frame_id=self.body_frame_id or 'base_link',
            **extra)

    def fit(self, model: str = 'linear12', robust: bool = True, data: Any = None):
        """Fit ``data`` or what is held (:func:`~.fit.fit_operation`).

        Return its CalibrationResult; InputDataError (one line) when the data are not enough.
        A caller that shares these buffers with other threads takes ``data()`` under its lock
        and fits outside it.
        """
        from ..calibration.operation.fit import fit_operation

        if data is None:
            data = self.data(temperatures=model != 'linear12')
        return fit_operation(data, model=model, robust=robust,
                             estimate_delays=self.estimate_delays,
                             max_delay_s=self.max_delay_s, interference=bool(self.channels))

    # -- status and guidance -------------------------------------------------------------------

    def body_directions(self) -> NDArray[np.float64]:
        """Return the field model's directions in the body frame (unit vectors, (K, 3)).

        At up to :data:`COVERAGE_SUBSAMPLE` readings covered by the attitude, each with its
        nearest attitude sample (for the status and the guidance, not the fit).
        """
        if len(self._readings) == 0 or len(self._attitude) < 2 or (
                self.site is None and len(self._positions) == 0):
            return np.zeros((0, 3))
        readings = self._readings.view()
        step = max(1, readings.shape[0] // COVERAGE_SUBSAMPLE)
        t = np.sort(readings[::step, 0])
        attitude = self._attitude.view()
        if np.any(np.diff(attitude[:, 0]) <= 0.0):     # out of order: sorted (a copy)
            attitude = self._attitude.sorted()
        t = t[self._covered(t, attitude[:, 0])]
        if t.size == 0:
            return np.zeros((0, 3))
        nearest = np.clip(np.searchsorted(attitude[:, 0], t), 0, attitude.shape[0] - 1)
        body = Rotation.from_quat(attitude[nearest, 1:]).inv().apply(self._latest_field())
        return body / np.linalg.norm(body, axis=1, keepdims=True)

    def coverage_cells(self) -> NDArray[np.int64]:
        """Return the body-frame field directions per cell (48,) of the equal-area grid."""
        directions = self.body_directions()
        if directions.shape[0] == 0:
            return np.zeros(48, dtype=np.int64)
        return np.bincount(direction_cells(directions), minlength=48)

    def channel_spread(self, name: str) -> float:
        """Return the standard deviation of a channel's values so far (0 before two)."""
        values = self._values[name].view()
        return float(np.std(values[:, 1])) if values.shape[0] > 1 else 0.0

    def guidance(self, result: Any = None, cells: Optional[NDArray[np.int64]] = None
                 ) -> list[str]:
        """Return what the vehicle should do next, most needed first ([] : nothing).

        From ``result`` (the latest fit, if any, failed or not): offsets or gains its
        unobservable list names (``b_*``, ``M_*``; the estimator's ``attitude_geometry``)
        ask for more attitudes; a channel whose coupling ``c_<name>`` or delay
        ``tau_<name>`` it names asks for the load to vary. Without a fit, from the data:
        field directions in the body frame all in one band of the 48-cell grid (as a vehicle
        that only yawed level gives; a drone that tilts little too, until its first fit
        says), and a channel whose values have not varied. ``cells``: the
        :meth:`coverage_cells` when the caller has them.
        """
        out: list[str] = []
        if result is not None:
            open_ = [str(s) for s in result.unobservable]
            linear = [s for s in open_ if s.startswith(('b_', 'M_'))]
            if linear or 'attitude_geometry' in list(result.warning_codes):
                shown = (', '.join(linear[:6]) + (', ...' if len(linear) > 6 else '')
                         or 'the attitudes do not turn the field into enough body directions')
                out.append(f'{TURN}: offsets or gains are still undetermined ({shown})')
            couplings = [c.source for c in self.channels if f'c_{c.name}' in open_]
            delays = [c.source for c in self.channels if f'tau_{c.name}' in open_]
        else:
            cells = self.coverage_cells() if cells is None else cells
            occupied = np.flatnonzero(cells)
            if occupied.size and np.unique(occupied // 8).size < 2:
                out.append(f'{TURN}: offsets or gains are still undetermined (the field is '
                           f'seen from {occupied.size} of 48 directions in the body frame)')
            couplings = [c.source for c in self.channels
                         if len(self._values[c.name]) > 1 and self.channel_spread(c.name) == 0]
            delays = []
        if couplings:
            out.append(f'{LOAD}: the coupling of {", ".join(couplings)} is still undetermined')
        if delays:
            out.append(f'{LOAD} in steps: the delay of {", ".join(delays)} is still '
                       'undetermined')
        return out

    def status_text(self) -> str:
        """Return the attitude mode's counts for the status message."""
        c = self.counts
        parts = [f'attitude mode: readings {c["readings"]}, kept {self.kept}, other frame '
                 f'{c["other_frame"]}, non-finite {c["non_finite"]}, buffer full {c["full"]}; '
                 f'attitude {c["attitude"]} (no orientation {c["no_orientation"]}, not unit '
                 f'{c["not_unit"]})']
        if self.site is None:
            parts.append(f'positions {c["positions"]} (no fix {c["no_fix"]})')
        for channel in self.channels:
            parts.append(f'{channel.source} {len(self._values[channel.name])} values, spread '
                         f'{self.channel_spread(channel.name):.3g} {channel.unit}')
        return '; '.join(parts)
