"""Accumulate magnetometer readings of a coil session into one robust sample per settled step.

This is the calibration node's bookkeeping, kept free of ROS so that the live node, the replay
of a bag and the offline fit of a bag all go through exactly the same code (the node converts
messages to plain numbers at its edge and calls :meth:`StepAccumulator.add_command` and
:meth:`StepAccumulator.add_reading`).

A coil session is a sequence of field commands. The coil announces each step twice: when the
command changes (``settled=False``) and when its current has settled (``settled=True``). A
reading belongs to the command active at its stamp. Readings of a step are used only from the
settled announcement (plus ``extra_settle_s``) until the next command change; the rest are
counted as settling. Readings are paired by stamp, not by arrival, so the two topics may arrive
in any order and with any lag: a reading is held under the announcement active at its stamp
(and moved if an announcement arrives later that starts before it), and an announcement's
readings are reduced once a reading stamped past its end has arrived (one sensor's readings come
in stamp order). Reduction is a robust mean (median, then the mean of the samples within
``outlier_cut`` robust standard deviations of it) with the standard error of that mean; only
those numbers are kept, so memory is bounded by the readings in flight.

Units: stamps in seconds, fields in tesla (or raw counts), temperatures in degrees Celsius.
"""

from __future__ import annotations

import bisect
import dataclasses
from typing import Optional, Sequence

import numpy as np
from numpy.typing import NDArray

from ..calibration import CalibrationData
from ..calibration.warning_codes import FitWarning, warning

#: A temperature this close [s] to a step stands for the step when none falls inside it.
TEMPERATURE_NEAREST_S = 10.0

#: A side channel silent this long [s] before the end of the sequence has stopped.
SIDE_CHANNEL_STALE_S = 5.0

#: Scale from the median absolute deviation to the standard deviation of a normal law.
MAD_TO_STD = 1.4826


@dataclasses.dataclass(frozen=True)
class FieldCommandEvent:
    """One announcement of the coil: a step's command, before or after it settles."""

    stamp: float
    step_index: int
    step_count: int
    field: tuple[float, float, float]
    settled: bool
    sequence_id: int
    #: The frame the commanded ``field`` is expressed in (the coil's header frame_id).
    frame_id: str = ''

    @property
    def completes_sequence(self) -> bool:
        """Whether this is the coil's end-of-sequence marker (``step_index >= step_count``)."""
        return self.step_index >= self.step_count


@dataclasses.dataclass
class StepSample:
    """The robust mean of one settled step [T or counts], with its standard error."""

    step_index: int
    reference: NDArray[np.float64]
    raw_mean: NDArray[np.float64]
    raw_std_of_mean: float
    time: float
    n_used: int
    n_rejected: int
    temperature_sensor: float = float('nan')
    temperature_electronics: float = float('nan')
    #: Mean of the scalar reference [T] over the step's usable readings (nan: none came).
    reference_scalar: float = float('nan')
    #: Standard error of that mean [T], from the readings' variances (nan: not given).
    reference_scalar_std: float = float('nan')
    #: Stamps of the step's first and last usable reading [s] (the side channels' window).
    first_stamp: float = float('nan')
    last_stamp: float = float('nan')


@dataclasses.dataclass
class AccumulatorCounts:
    """What happened to the readings so far."""

    readings: int = 0
    used: int = 0
    settling: int = 0
    outliers: int = 0
    nonfinite: int = 0
    before_sequence: int = 0
    other_frame: int = 0
    stale: int = 0
    #: Readings of the scalar reference magnetometer taken.
    scalar: int = 0
    #: Temperatures (sensor and electronics) taken.
    temperature: int = 0
    #: Readings with the stamp of a reading already held (a duplicated message).
    duplicate: int = 0
    #: Readings stamped more than ``max_time_jump_s`` away from the latest one (a clock jump).
    time_jump: int = 0

    @property
    def rejected(self) -> int:
        """Readings rejected: outliers, non-finite, other frame, late, duplicate, time jump."""
        return (self.outliers + self.nonfinite + self.other_frame + self.stale
                + self.duplicate + self.time_jump)


def robust_mean(samples: NDArray[np.float64], outlier_cut: float = 4.5
                ) -> tuple[NDArray[np.float64], float, int]:
    """Return (mean per axis, standard error of the mean, samples kept) of (n, 3) samples.

    The mean is that of the samples within ``outlier_cut`` robust standard deviations (MAD)
    of the median on every axis. The standard error is the rms over the axes of each axis's
    sample standard deviation divided by sqrt(kept); it is 0 for fewer than two samples.
    """
    median = np.median(samples, axis=0)
    scale = MAD_TO_STD * np.median(np.abs(samples - median), axis=0)
    if np.all(scale > 0):
        keep = np.all(np.abs(samples - median) <= outlier_cut * scale, axis=1)
    else:
        keep = np.ones(len(samples), dtype=bool)
    kept = samples[keep]
    n = len(kept)
    mean = kept.mean(axis=0)
    if n < 2:
        return mean, 0.0, n
    std = kept.std(axis=0, ddof=1)
    return mean, float(np.sqrt(np.mean(std ** 2) / n)), n


def take_frame(holder, frame_id: str) -> bool:
    """Apply the first-frame rule to ``holder.frame_id``; return whether ``frame_id`` is taken.

    The one rule of every reading sink (the accumulator, the free-mode samples): an empty
    ``holder.frame_id`` adopts the first non-empty sensor frame seen; after that, a reading of
    another frame is refused, and a reading without a frame is always taken.
    """
    if not holder.frame_id and frame_id:
        holder.frame_id = frame_id
    return not frame_id or frame_id == holder.frame_id


class StepAccumulator:
    """Pair readings with coil commands by stamp and reduce each settled step to one sample."""

    def __init__(self, extra_settle_s: float = 0.0, outlier_cut: float = 4.5,
                 min_readings_per_step: int = 3, max_readings_per_step: int = 100_000,
                 frame_id: str = '', max_time_jump_s: Optional[float] = 60.0) -> None:
        """Set up an empty accumulator.

        ``extra_settle_s`` [s] discards readings for this long after the coil says it settled;
        a step with fewer than ``min_readings_per_step`` usable readings gives no sample; at
        most ``max_readings_per_step`` readings of one step are kept (the rest are counted as
        stale); ``frame_id`` (if not empty) is the only sensor frame accepted. A reading
        stamped more than ``max_time_jump_s`` [s] after (or before) the latest reading is a
        jump of the sensor's clock: it is counted in ``time_jump`` and never closes a step
        (else one bad stamp would close every step and make every later reading late); None
        or 0 turns the check off.
        """
        if extra_settle_s < 0.0:
            raise ValueError(f'extra_settle_s must be >= 0, got {extra_settle_s}')
        if min_readings_per_step < 1:
            raise ValueError(f'min_readings_per_step must be >= 1, got {min_readings_per_step}')
        self.extra_settle_s = float(extra_settle_s)
        self.outlier_cut = float(outlier_cut)
        self.min_readings_per_step = int(min_readings_per_step)
        self.max_readings_per_step = int(max_readings_per_step)
        self.frame_id = frame_id
        self.max_time_jump_s = float(max_time_jump_s) if max_time_jump_s else None
        self.reset()

    def reset(self) -> None:
        """Forget every command, reading and sample."""
        self.counts = AccumulatorCounts()
        self.samples: list[StepSample] = []
        self.step_count = 0
        self.sequence_id: Optional[int] = None
        #: The frame of the coil's commanded fields (the latest announcement's frame_id).
        self.reference_frame_id = ''
        self._finished = False
        self._commands: list[FieldCommandEvent] = []
        self._command_stamps: list[float] = []
        # Lookups that every reading or announcement needs, kept so they cost O(1) however
        # long the sequence (a 1 kHz, 12 000-step session must not slow down as it goes).
        self._command_set: set[FieldCommandEvent] = set()
        self._end: Optional[float] = None
        self._sampled_steps: set[int] = set()
        # Readings of announcements not yet closed, keyed by the announcement's stamp; and
        # readings older than every announcement (a command may arrive after its readings).
        self._open: dict[float, list[tuple[float, NDArray[np.float64]]]] = {}
        self._early: list[tuple[float, NDArray[np.float64]]] = []
        self.steps_without_scalar: list[int] = []
        #: Settled steps closed with fewer usable readings than ``min_readings_per_step``
        #: (readings lost on the way, or a dwell too short for the rate): left out.
        self.steps_short: list[int] = []
        self._n_closed = 0
        self._closed_until = -np.inf
        self._latest_reading = -np.inf
        # Stamps of the readings held in open steps (to recognise duplicated messages).
        self._held_stamps: set[float] = set()
        #: (latest stamp before, stamp) of the first time jump seen [s], or None.
        self.first_time_jump: Optional[tuple[float, float]] = None
        # Stamped side channels: the two temperatures [degC] and the scalar reference [T].
        self._series: dict[str, list[tuple[float, float]]] = {
            'sensor': [], 'electronics': [], 'scalar': [], 'scalar_variance': []}
        # Per side channel, the stamp [s] before which its values were dropped to bound memory.
        self._series_dropped_before: dict[str, float] = {k: -np.inf for k in self._series}

    @property
    def complete(self) -> bool:
        """Whether the sequence has ended and every reading of its steps has been reduced.

        True once the coil's end-of-sequence marker is known, a reading stamped at or after
        it has arrived (a sensor's readings come in stamp order), and each side channel
        (temperatures, scalar reference) has sent a value stamped at or after it too, since
        those come on their own topics and may lag; a side channel silent for
        :data:`SIDE_CHANNEL_STALE_S` before the marker has stopped and is not waited for.
        Also True after :meth:`finish`.
        """
        if self._finished:
            return True
        if not self.readings_complete:
            return False
        end = self._end
        return all(not series or series[-1][0] >= end
                   or series[-1][0] < end - SIDE_CHANNEL_STALE_S
                   for series in self._series.values())

    @property
    def readings_complete(self) -> bool:
        """Whether the end-of-sequence marker is known and the readings have passed it.

        Every step is then reduced; only side-channel values still on their way may change
        a step's temperatures or scalar reference (see :attr:`complete`).
        """
        end = self._end_stamp()
        return self._finished or (end is not None and self._closed_until >= end)

    @property
    def open_readings(self) -> int:
        """Readings held until their step closes (the accumulator's only unbounded state)."""
        return len(self._early) + sum(len(r) for r in self._open.values())

    # -- input ------------------------------------------------------------------------------

    def add_command(self, event: FieldCommandEvent) -> None:
        """Take one coil announcement (in any order relative to the readings)."""
        if self.sequence_id is not None and event.sequence_id != self.sequence_id:
            # A restarted sequence: what was gathered belongs to the old one.
            self.reset()
        self.sequence_id = event.sequence_id
        self.step_count = event.step_count
        if event.frame_id:
            self.reference_frame_id = event.frame_id
        if event.stamp in self._open or event in self._command_set:
            return
        if event.stamp <= self._closed_until:
            # An announcement of a time already reduced cannot change anything any more.
            return
        index = bisect.bisect_right(self._command_stamps, event.stamp)
        self._command_stamps.insert(index, event.stamp)
        self._commands.insert(index, event)
        self._command_set.add(event)
        if event.completes_sequence and (self._end is None or event.stamp > self._end):
            self._end = event.stamp
        self._open[event.stamp] = []
        # Readings held under the previous announcement (or before every announcement) that
        # are at or after this one's stamp belong to it now.
        held = self._early if index == 0 else self._open.get(self._command_stamps[index - 1])
        if held:
            keep = [r for r in held if r[0] < event.stamp]
            moved = [r for r in held if r[0] >= event.stamp]
            held[:] = keep
            self._place(moved)
        self._close_passed()

    def add_reading(self, stamp: float, raw: Sequence[float], frame_id: str = '') -> bool:
        """Take one raw reading [T or counts] stamped ``stamp`` [s]; return whether it is kept.

        The first frame seen is adopted when none is set (:func:`take_frame`). A kept reading
        may still be discarded later as settling or as an outlier of its step.
        """
        self.counts.readings += 1
        taken = take_frame(self, frame_id)
        value = np.asarray(raw, dtype=float).reshape(3)
        if not np.all(np.isfinite(value)) or not np.isfinite(stamp):
            self.counts.nonfinite += 1
            return False
        if not taken:
            self.counts.other_frame += 1
            return False
        stamp = float(stamp)
        latest = self._latest_reading
        if (self.max_time_jump_s is not None and np.isfinite(latest)
                and abs(stamp - latest) > self.max_time_jump_s):
            self.counts.time_jump += 1
            if self.first_time_jump is None:
                self.first_time_jump = (latest, stamp)
            return False
        if stamp < self._closed_until:
            self.counts.stale += 1
            return False
        if stamp in self._held_stamps:
            self.counts.duplicate += 1
            return False
        self._place([(stamp, value)])
        self._latest_reading = max(self._latest_reading, stamp)
        self._close_passed()
        return True

    def add_temperature(self, which: str, stamp: float, celsius: float) -> None:
        """Take a temperature [degC] of the ``'sensor'`` or the ``'electronics'``."""
        if which not in ('sensor', 'electronics'):
            raise ValueError(f"which must be 'sensor' or 'electronics', got {which!r}")
        if np.isfinite(celsius) and np.isfinite(stamp):
            self.counts.temperature += 1
            self._add_series(which, stamp, celsius)

    def add_scalar(self, stamp: float, field: float, variance: float = float('nan')) -> None:
        """Take a reading [T] of the absolute scalar reference magnetometer.

        ``variance`` [T^2] is the reading's noise variance (the ScalarField message's), when
        the instrument states one.
        """
        if field > 0.0 and np.isfinite(field) and np.isfinite(stamp):
            self.counts.scalar += 1
            self._add_series('scalar', stamp, field)
            if np.isfinite(variance) and variance >= 0.0:
                self._add_series('scalar_variance', stamp, variance)

    def _add_series(self, name: str, stamp: float, value: float) -> None:
        if not (np.isfinite(value) and np.isfinite(stamp)):
            return
        series = self._series[name]
        bisect.insort(series, (float(stamp), float(value)))
        if len(series) > 2 * self.max_readings_per_step:
            # Only values near open steps are still needed.
            keep = bisect.bisect_left(series, (self._closed_until - 60.0, -np.inf))
            if keep:
                self._series_dropped_before[name] = (series[keep][0] if keep < len(series)
                                                     else np.inf)
            del series[:keep]

    def finish(self) -> None:
        """Reduce every step still open (no more readings will come)."""
        self._latest_reading = np.inf
        self._close_passed()
        self._finished = True

    # -- bookkeeping ------------------------------------------------------------------------

    def _end_stamp(self) -> Optional[float]:
        """Return the stamp of the latest end-of-sequence marker, or None."""
        return self._end

    def _place(self, readings: list[tuple[float, NDArray[np.float64]]]) -> None:
        """Put readings under the announcement active at their stamps."""
        for stamp, value in readings:
            index = bisect.bisect_right(self._command_stamps, stamp) - 1
            if index < 0:
                bucket = self._early
            else:
                bucket = self._open[self._command_stamps[index]]
            if len(bucket) >= self.max_readings_per_step:
                self.counts.stale += 1
                continue
            bucket.append((stamp, value))
            self._held_stamps.add(stamp)

    def _close_passed(self) -> None:
        """Reduce, in stamp order, every announcement whose interval the readings have passed."""
        while self._n_closed < len(self._commands):
            index = self._n_closed
            end = (self._command_stamps[index + 1] if index + 1 < len(self._commands)
                   else np.inf)
            if not self._latest_reading >= end:
                return
            if index == 0 and self._early:
                self.counts.before_sequence += len(self._early)
                self._held_stamps.difference_update(s for s, _ in self._early)
                self._early = []
            event = self._commands[index]
            readings = self._open.pop(event.stamp)
            self._held_stamps.difference_update(s for s, _ in readings)
            self._close(event, end, readings)
            self._n_closed += 1
            self._closed_until = end

    def _close(self, command: FieldCommandEvent, end: float,
               readings: list[tuple[float, NDArray[np.float64]]]) -> None:
        """Reduce the readings taken under one announcement that ended at ``end`` [s]."""
        if not command.settled or command.completes_sequence:
            self.counts.settling += len(readings)
            return
        start = command.stamp + self.extra_settle_s
        usable = [(s, v) for s, v in readings if start <= s < end]
        self.counts.settling += len(readings) - len(usable)
        if command.step_index in self._sampled_steps:
            # A step announced settled twice (e.g. resumed after a stop): keep the first.
            self.counts.stale += len(usable)
            return
        if len(usable) < self.min_readings_per_step:
            self.counts.stale += len(usable)
            self.steps_short.append(command.step_index)
            return
        usable.sort(key=lambda r: r[0])
        stamps = np.array([s for s, _ in usable])
        values = np.array([v for _, v in usable])
        mean, std_of_mean, kept = robust_mean(values, self.outlier_cut)
        self.counts.used += kept
        self.counts.outliers += len(usable) - kept
        self.samples.append(StepSample(
            step_index=command.step_index,
            reference=np.asarray(command.field, dtype=float),
            raw_mean=mean, raw_std_of_mean=std_of_mean, time=float(np.mean(stamps)),
            n_used=kept, n_rejected=len(usable) - kept,
            first_stamp=float(stamps[0]), last_stamp=float(stamps[-1]),
            **self._side_channels(float(stamps[0]), float(stamps[-1]))))
        self._sampled_steps.add(command.step_index)
        if len(self.samples) > 1 and self.samples[-2].step_index > command.step_index:
            self.samples.sort(key=lambda s: s.step_index)

    #: The StepSample field of each side channel, and how far off a value may stand for it [s].
    _SIDE_CHANNELS = {'sensor': ('temperature_sensor', TEMPERATURE_NEAREST_S),
                      'electronics': ('temperature_electronics', TEMPERATURE_NEAREST_S),
                      'scalar': ('reference_scalar', 0.0),
                      'scalar_variance': ('reference_scalar_std', 0.0)}

    def _side_channels(self, start: float, end: float,
                       names: Sequence[str] = ('sensor', 'electronics', 'scalar',
                                               'scalar_variance')
                       ) -> dict[str, float]:
        """Return the StepSample side-channel fields for a step's window [start, end] [s]."""
        out = {}
        for name in names:
            field, nearest = self._SIDE_CHANNELS[name]
            if name == 'scalar_variance':
                out[field] = self._std_of_mean(name, start, end)
            else:
                out[field] = self._series_mean(name, start, end, nearest)
        return out

    def _std_of_mean(self, name: str, start: float, end: float) -> float:
        """Return sqrt(mean variance / n) of the n variances in [start, end] [s], or nan."""
        series = self._series[name]
        lo = bisect.bisect_left(series, (start, -np.inf))
        hi = bisect.bisect_right(series, (end, np.inf))
        if hi == lo:
            return float('nan')
        return float(np.sqrt(np.mean([v for _, v in series[lo:hi]]) / (hi - lo)))

    def _refresh_side_channels(self) -> None:
        """Recompute every sample's temperatures and scalar reference from the series.

        A temperature or scalar message may arrive after the step it belongs to was reduced
        (it comes on its own topic), so the values computed when the step closed can miss it.
        Recomputing from the stamped series makes the result independent of arrival order.
        Steps whose window predates values dropped to bound memory keep their values.
        """
        for sample in self.samples:
            if not np.isfinite(sample.first_stamp):
                continue
            names = [name for name, (_, nearest) in self._SIDE_CHANNELS.items()
                     if sample.first_stamp - nearest >= self._series_dropped_before[name]]
            for field, value in self._side_channels(sample.first_stamp, sample.last_stamp,
                                                    names).items():
                setattr(sample, field, value)

    def _series_mean(self, name: str, start: float, end: float,
                     nearest_within: float = 0.0) -> float:
        """Return the mean of a side channel over [start, end] [s].

        With none inside, the value nearest to the window if it is within ``nearest_within``
        seconds of it, else nan.
        """
        series = self._series[name]
        lo = bisect.bisect_left(series, (start, -np.inf))
        hi = bisect.bisect_right(series, (end, np.inf))
        if hi > lo:
            return float(np.mean([v for _, v in series[lo:hi]]))
        candidates = [series[i] for i in (lo - 1, lo) if 0 <= i < len(series)]
        if not candidates:
            return float('nan')
        distance = [min(abs(stamp - start), abs(stamp - end)) for stamp, _ in candidates]
        best = int(np.argmin(distance))
        return candidates[best][1] if distance[best] <= nearest_within else float('nan')

    # -- output -----------------------------------------------------------------------------

    @property
    def steps_seen(self) -> int:
        """Number of settled steps reduced to a sample so far."""
        return len(self.samples)

    def to_calibration_data(self, reference: str = 'vector', units: str = 'T',
                            frame_id: str = '') -> CalibrationData:
        """Return the step samples as the calibration library's input (may raise InputDataError).

        ``reference`` is ``'vector'`` (the coil's commanded field of each step) or ``'scalar'``
        (the mean of the scalar reference magnetometer over each step; steps during which it
        sent nothing are left out and listed in :attr:`steps_without_scalar`). Temperatures
        are passed only where every step has one.
        """
        if reference not in ('vector', 'scalar'):
            raise ValueError(f"reference must be 'vector' or 'scalar', got {reference!r}")
        self._refresh_side_channels()
        samples = list(self.samples)
        if reference == 'scalar':
            self.steps_without_scalar = [s.step_index for s in samples
                                         if not np.isfinite(s.reference_scalar)]
            samples = [s for s in samples if np.isfinite(s.reference_scalar)]
        raw = np.array([s.raw_mean for s in samples]).reshape(-1, 3)
        t_sensor = np.array([s.temperature_sensor for s in samples])
        t_elec = np.array([s.temperature_electronics for s in samples])
        std = np.array([s.raw_std_of_mean for s in samples])
        vectors = np.array([s.reference for s in samples]).reshape(-1, 3)
        scalars = np.array([s.reference_scalar for s in samples])
        scalar_std = np.array([s.reference_scalar_std for s in samples])
        return CalibrationData(
            raw=raw,
            reference_vector=vectors if reference == 'vector' else None,
            reference_scalar=scalars if reference == 'scalar' else None,
            reference_std=(scalar_std if reference == 'scalar' and samples
                           and np.all(np.isfinite(scalar_std)) else None),
            time=np.array([s.time for s in samples]),
            temperature_sensor=t_sensor if np.all(np.isfinite(t_sensor)) else None,
            temperature_electronics=t_elec if np.all(np.isfinite(t_elec)) else None,
            raw_std=std if np.all(std > 0) else None,
            frame_id=frame_id or self.frame_id,
            reference_frame_id=self.reference_frame_id if reference == 'vector' else '',
            units=units,
        )


def left_out_warnings(counts: AccumulatorCounts, first_time_jump: Optional[tuple[float, float]],
                      steps_short: Sequence[int], steps_without_scalar: Sequence[int],
                      min_readings_per_step: int, frame_id: str,
                      scalar_reference: bool) -> list[FitWarning]:
    """Return the warnings of what an accumulator left out, for the fit made of its steps.

    Takes a snapshot of the accumulator (its counts and lists), so that the node can fit
    outside its lock; ``scalar_reference`` says whether the fit is against the scalar
    reference (steps it did not cover are then left out).
    """
    found = []
    if scalar_reference and steps_without_scalar:
        found.append(warning('scalar_silent_steps', count=len(steps_without_scalar),
                             first=steps_without_scalar[0]))
    if steps_short:
        found.append(warning('short_steps', count=len(steps_short),
                             minimum=min_readings_per_step, first=steps_short[0]))
    if counts.other_frame:
        found.append(warning('other_frame', count=counts.other_frame, frame=frame_id))
    if counts.time_jump and first_time_jump is not None:
        found.append(warning('time_jump', count=counts.time_jump, before=first_time_jump[0],
                             after=first_time_jump[1]))
    if counts.duplicate:
        found.append(warning('duplicate_stamps', count=counts.duplicate))
    return found
