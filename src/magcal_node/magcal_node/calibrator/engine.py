"""The calibration node as one object without ROS: :class:`CalibrationEngine`.

The engine owns what the node knows: the lock, the step accumulator (coil mode), the free-mode
sample set or the attitude mode's samples, the fit worker, the candidate fit, the calibration
in use with its correction, the uncertainty budget and the journal. The node
(:mod:`magcal_node.nodes.calibration_node`) turns messages into its inputs (``add_readings``,
``add_command``, ...), services into its requests (``get``, ``reset``, ``save``), and
publishes what ``status`` and ``health`` say. A fit (automatic when a coil sequence completes,
or asked for) is the candidate; only ``get`` (``~/get_calibration``) puts the fit it answers
with in use, so no topic message changes the coefficients in use.

Threads: any method from any thread; fits run on the engine's own worker (one at a time),
outside the lock once their data are copied. The hooks given at construction (``to_message``,
``on_result``, ``on_status``) are called on the worker thread without the lock.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import pathlib
import threading
import time
from typing import Any, Callable, Iterable, Mapping, Optional, Sequence

import numpy as np

from ..calibration import CalibrationResult, save_calibration
from ..calibration.errors import MagcalError
from ..calibration.metrology.certificate import Certificate
from ..deploy.correction import correct_stream, Correction, CorrectionError, LatestTemperatures
from ..deploy.regressors import LatestRegressors
from ..ingest.accumulator import FieldCommandEvent, StepAccumulator
from ..ingest.attitude_samples import AttitudeSamples
from ..ingest.journal import JournalWriter
from . import fits, status as status_of
from .fits import journal_header, replay_journal
from .free_mode import CoilWatch, FreeSamples
from .settings import (Answer, EngineSettings, Health, QuietLog, save_target, SaveRefused,
                       Status)

#: How often buffered journal records should be written to the file [s] (the node's timer).
JOURNAL_FLUSH_PERIOD_S = 0.2
#: How often the journal is fsynced [s] (on the journal's own thread, never the ingestion one).
JOURNAL_SYNC_PERIOD_S = 1.0
#: A periodic attitude-mode fit waits this many times the last fit's duration after it.
FIT_DUTY = 4.0

#: What :meth:`CalibrationEngine.autofit` answers.
WAIT_FOR_SIDE_CHANNELS = 'wait'
FIT_STARTED = 'started'


class CalibrationEngine:
    """Accumulate samples, fit on completion or request, keep the candidate and the one in use.

    ``free``: the sample set of the free mode (``steps:=free``), or ``attitude``: the
    attitude mode's samples (``reference: attitude``); neither: coil steps.
    ``certificate``: the reference's certificate (every fit gets its budget).
    ``topics``: the resolved names of ``magnetic_field``, ``field_command`` and
    ``scalar_field`` the messages name. ``log``: an object with ``info``, ``warning`` and
    ``error`` (an rclpy or a logging logger). ``to_message(result, budget)``: the published
    form of a fit with its budget's keys (None without one), kept beside it;
    ``on_result(result, message)`` and ``on_status()``: called when a fit ends (worker
    thread).
    """

    def __init__(self, settings: EngineSettings = EngineSettings(), *,
                 free: Optional[FreeSamples] = None,
                 attitude: Optional[AttitudeSamples] = None,
                 certificate: Optional[Certificate] = None,
                 topics: Optional[Mapping[str, str]] = None, log: Any = None,
                 to_message: Optional[Callable[[CalibrationResult, Optional[dict]], Any]
                                      ] = None,
                 on_result: Optional[Callable[[CalibrationResult, Any], None]] = None,
                 on_status: Optional[Callable[[], None]] = None) -> None:
        """Hold nothing yet; fits run on a worker thread of the engine's own."""
        if free is not None and attitude is not None:
            raise ValueError('an engine takes free samples or attitude samples, not both')
        self._settings = settings
        self._lock = threading.Lock()
        self._accumulator = StepAccumulator(
            extra_settle_s=settings.extra_settle_s, outlier_cut=settings.outlier_cut,
            min_readings_per_step=settings.min_readings_per_step, frame_id=settings.frame_id,
            max_time_jump_s=settings.max_time_jump_s or None)
        self._free = free
        self._attitude = attitude
        self._certificate = certificate
        self._topics = dict(topics or {})
        self._log = log if log is not None else QuietLog()
        self._to_message = to_message or (lambda result, budget: None)
        self._on_result = on_result or (lambda result, message: None)
        self._on_status = on_status or (lambda: None)
        self._fitter = concurrent.futures.ThreadPoolExecutor(max_workers=1,
                                                             thread_name_prefix='fit')
        self._fit_future: Optional[concurrent.futures.Future] = None
        # The latest fit (the candidate) and its published form, the calibration in use.
        self._result: Optional[CalibrationResult] = None
        self._message: Any = None
        self._committed: Optional[CalibrationResult] = None
        self._committed_wall: Optional[float] = None
        self._correction: Optional[Correction] = None
        # The latest fit's budget, as the calibration file's keys: (that fit, keys).
        self._budget: Optional[tuple[CalibrationResult, dict]] = None
        self._temperatures = LatestTemperatures()
        self._regressors = (None if attitude is None else LatestRegressors(
            [c.name for c in attitude.channels], [attitude.max_delay_s] * len(attitude.channels)))
        self._journal: Optional[JournalWriter] = None
        self._state = 'waiting'
        self._state_message = 'no readings yet'
        self._warned_jump = False
        self._autofit_done_for: Optional[int] = None
        self._coil_watch = CoilWatch()
        # the attitude mode: what the node found wrong with its topics, what it waits for
        self._source_error: Optional[str] = None
        self._source_waiting: Optional[str] = None
        self._new_readings = 0
        self._fit_ended = -float('inf')
        self._fit_took = 0.0

    # -- what it holds ----------------------------------------------------------------------

    @property
    def settings(self) -> EngineSettings:
        """Return the settings the next fit uses."""
        return self._settings

    def configure(self, **changes: Any) -> None:
        """Change settings (model, method, robust, min_steps, autofit, fit_timeout_s...)."""
        with self._lock:
            self._settings = dataclasses.replace(self._settings, **changes)

    @property
    def mode(self) -> str:
        """Return ``'coil'``, ``'free'`` or ``'attitude'``."""
        return 'free' if self._free is not None else (
            'attitude' if self._attitude is not None else 'coil')

    def _readings(self) -> int:
        mode = self._free if self._free is not None else self._attitude
        return mode.readings if mode is not None else self._accumulator.counts.readings

    @property
    def candidate(self) -> Optional[CalibrationResult]:
        """Return the latest fit (None before one, or after a reset)."""
        return self._result

    @property
    def in_use(self) -> Optional[CalibrationResult]:
        """Return the calibration in use (committed), or None."""
        return self._committed

    @property
    def correction(self) -> Optional[Correction]:
        """Return the correction of the calibration in use (None: none, or it cannot)."""
        return self._correction

    @property
    def state(self) -> tuple[str, str]:
        """Return (state, message); the state is waiting, accumulating, fitting, done or error."""
        with self._lock:
            return self._state, self._state_message

    def _set_state(self, state: str, message: str) -> None:
        """Record the state (lock held)."""
        self._state = state
        self._state_message = message

    # -- inputs -----------------------------------------------------------------------------

    def add_readings(self, stamps: Sequence[float], raw: np.ndarray,
                     frame_ids: Sequence[str]) -> Optional[tuple[Correction, np.ndarray]]:
        """Take a batch of readings (stamps [s], raw (N, 3) [T], their frames).

        Return None, or the correction in use and which readings it applies to (finite, and
        of the calibration's frame except in free mode), for the corrected stream.
        """
        with self._lock:
            journal = self._journal
            target = self._free if self._free is not None else (
                self._attitude if self._attitude is not None else self._accumulator)
            for stamp, value, frame_id in zip(stamps, raw, frame_ids):
                if journal is not None:
                    journal.reading(stamp, value, frame_id)
                target.add_reading(stamp, value, frame_id)
            if self._attitude is not None:
                self._new_readings += len(stamps)
            correction = self._correction
            if self._state == 'waiting':
                self._set_state('accumulating', 'readings arriving')
            jump = None if self._free is not None else self._accumulator.first_time_jump
            warn = jump is not None and not self._warned_jump
            self._warned_jump = self._warned_jump or warn
        if warn:
            self._log.warning(
                f'the sensor clock jumped from {jump[0]:.3f} s to {jump[1]:.3f} s: readings '
                'this far from the latest are rejected (counted as time jumps)')
        if correction is None:
            return None
        keep = np.isfinite(raw).all(axis=1)
        expected = correction.result.frame_id
        if self._free is None and expected:
            keep &= np.array([frame_id == expected for frame_id in frame_ids])
        return correction, keep

    def add_command(self, event: FieldCommandEvent) -> bool:
        """Take a coil step announcement; return whether it is one the status should show."""
        with self._lock:
            before = self._accumulator.sequence_id
            if self._journal is not None:
                self._journal.command(event)
            self._accumulator.add_command(event)
        if before is not None and before != event.sequence_id:
            self._log.info(f'sequence {event.sequence_id} started: samples reset')
        return bool(event.settled or event.completes_sequence)

    def add_scalar(self, stamp: float, field: float, variance: float) -> None:
        """Take a scalar reference reading: stamp [s], field [T], variance [T^2]."""
        with self._lock:
            if self._journal is not None:
                self._journal.scalar(stamp, field, variance)
            if self._free is not None:
                self._free.add_scalar(stamp, field, variance)
                return
            self._accumulator.add_scalar(stamp, field, variance)

    def add_temperatures(self, which: str, items: Iterable[tuple[float, float]]) -> None:
        """Take (stamp [s], degC) temperatures of ``which`` (sensor or electronics)."""
        with self._lock:
            for stamp, celsius in items:
                if self._journal is not None:
                    self._journal.temperature(which, stamp, celsius)
                self._accumulator.add_temperature(which, stamp, celsius)
                self._temperatures.update(which, stamp, celsius)

    def add_attitudes(self, items: Iterable[tuple[float, Optional[Sequence[float]], str]]
                      ) -> None:
        """Take (stamp [s], xyzw body->world or None, body frame) attitudes (attitude mode)."""
        with self._lock:
            for stamp, q, frame in items:
                if self._journal is not None:
                    self._journal.record('q', stamp, *(q or ()), frame)
                self._attitude.add_attitude(stamp, q, frame)

    def add_position(self, stamp: float, position: Optional[Sequence[float]]) -> None:
        """Take a position (lat [deg], lon [deg], alt [m]) or None (no fix) (attitude mode)."""
        with self._lock:
            if self._journal is not None:
                self._journal.record('p', stamp, *(position or ()))
            self._attitude.add_position(stamp, position)

    def add_channel_values(self, name: str, items: Iterable[tuple[float, float]]) -> None:
        """Take (stamp [s], value) of the current channel ``name`` (attitude mode)."""
        with self._lock:
            for stamp, value in items:
                if self._journal is not None:
                    self._journal.record('u', name, stamp, value)
                self._attitude.add_value(name, stamp, value)
                self._regressors.update(name, stamp, value)

    def set_source_problem(self, error: Optional[str], waiting_for: Optional[str] = None
                           ) -> None:
        """Say what is wrong with the attitude mode's topics (None: nothing).

        ``waiting_for``: the attitude topic whose type is not known yet; a fit with readings
        then fails naming it.
        """
        with self._lock:
            self._source_error = error
            self._source_waiting = waiting_for

    def correct(self, correction: Correction, raw: np.ndarray, covariance: np.ndarray,
                stamps: np.ndarray):
        """Return the corrected readings and covariance (deploy.correction.correct_stream)."""
        out, _ = correct_stream(correction, raw, covariance, stamps, self._temperatures,
                                self._regressors)
        return out

    # -- fitting ----------------------------------------------------------------------------

    def autofit(self, waited: bool = False) -> Optional[str]:
        """Start the automatic fit once per sequence, when its last step is reduced.

        Return :data:`FIT_STARTED` when it did, :data:`WAIT_FOR_SIDE_CHANNELS` when the
        readings are complete but a side channel (temperatures, scalar reference) has not
        passed the end yet (call again with ``waited=True`` after a while: a channel that
        stopped at the end must not hold the fit back for ever), None otherwise.
        """
        acc = self._accumulator
        if self._autofit_done_for == acc.sequence_id or not self._settings.autofit:
            return None
        if not acc.complete:
            if not acc.readings_complete:
                return None
            if not waited:
                return WAIT_FOR_SIDE_CHANNELS
        with self._lock:
            if self._autofit_done_for == acc.sequence_id:
                return None
            self._autofit_done_for = acc.sequence_id
            steps = acc.steps_seen
        self._log.info(f'sequence complete with {steps} settled steps: fitting')
        self.start_fit(None)
        return FIT_STARTED

    def fit_if_new(self) -> bool:
        """Start a fit when readings came since the last one and none runs (attitude mode).

        At most one fit per :data:`FIT_DUTY` times the last fit's duration, so that a long
        flight's fits leave the ingestion most of the CPU. Return whether one started.
        """
        with self._lock:
            due = self._new_readings > 0 and self._attitude.missing() is None
            rested = time.monotonic() - self._fit_ended >= FIT_DUTY * self._fit_took
        if due and rested and not self.fit_running():
            with self._lock:
                self._new_readings = 0
            self.start_fit(None)
            return True
        return False

    def start_fit(self, method: Optional[str] = None) -> concurrent.futures.Future:
        """Submit a fit unless one runs; return the running fit's future: (success, message)."""
        with self._lock:
            if self._fit_future is not None and not self._fit_future.done():
                return self._fit_future
            self._fit_future = self._fitter.submit(self._fit, method)
            return self._fit_future

    def fit_running(self) -> bool:
        """Whether a fit runs."""
        future = self._fit_future
        return future is not None and not future.done()

    def wait(self, future: concurrent.futures.Future) -> tuple[bool, str]:
        """Wait for a fit at most ``fit_timeout_s``; return (success, message)."""
        try:
            return future.result(timeout=self._settings.fit_timeout_s)
        except concurrent.futures.TimeoutError:
            return False, 'the fit is still running; ask again later'

    def fit(self, method: Optional[str] = None) -> tuple[bool, str]:
        """Return (success, message) of a fit of what is held now, once it has run."""
        return self.wait(self.start_fit(method))

    def _fit(self, method: Optional[str]) -> tuple[bool, str]:
        """Fit what is held (worker thread); keep and announce the result."""
        settings = self._settings
        method = method or settings.method
        model = settings.model
        if self._free is not None:
            return self._fit_free(model, method)
        if self._attitude is not None:
            return self._fit_attitude(model)
        with self._lock:
            job = fits.coil_job(self._accumulator, settings, method,
                                lambda name: self._topics.get(name, name))
            if job.missing is None:
                self._set_state('fitting', f'fitting {model} with {method}')
        if job.missing is not None:
            return self._fit_failed(model, method, job.missing)
        return self._fit_data(job, model, method)

    def _fit_free(self, model: str, method: str) -> tuple[bool, str]:
        """Fit the kept free-mode samples against the modulus (worker thread)."""
        method = 'scalar' if method == 'auto' else method
        with self._lock:
            job = fits.free_job(self._free, self._accumulator)
            if job.missing is None:
                self._set_state('fitting', f'fitting {model} with {method} on '
                                f'{job.data.n_samples} kept samples')
        if job.missing is not None:
            return self._fit_failed(model, method, job.missing)
        return self._fit_data(job, model, method)

    def _fit_data(self, job: fits.Job, model: str, method: str) -> tuple[bool, str]:
        """Fit the data of ``job`` (worker thread); keep and announce the result."""
        try:
            result = fits.fit_steps(job, model, method, self._settings.robust, self._log,
                                    self._accumulator.min_readings_per_step)
        except fits.FitFailed as err:
            return self._fit_failed(model, method, str(err))
        return self._keep_result(result, job.data)

    def _fit_attitude(self, model: str) -> tuple[bool, str]:
        """Fit the attitude mode's samples (worker thread); keep and announce the result."""
        try:
            with self._lock:   # a copy; the slerp and IGRF run outside the lock
                held = fits.attitude_snapshot(self._attitude, self._source_error,
                                              self._source_waiting)
            data = held.data(temperatures=model != 'linear12')
            with self._lock:
                self._set_state('fitting', f'fitting {model} against the attitude on '
                                f'{len(data.time)} readings')
            start = time.monotonic()
            try:
                result = self._attitude.fit(model, self._settings.robust, data=data)
            finally:
                with self._lock:
                    self._fit_ended = time.monotonic()
                    self._fit_took = self._fit_ended - start
        except MagcalError as err:
            return self._fit_failed(model, 'attitude', str(err))
        except Exception as err:  # noqa: BLE001 - a failed fit must not kill the node
            self._log.error(f'fit failed: {type(err).__name__}: {err}')
            return self._fit_failed(model, 'attitude',
                                    f'internal error in the fit: {type(err).__name__}: {err}')
        return self._keep_result(result, None)

    def _keep_result(self, result: CalibrationResult, data) -> tuple[bool, str]:
        """Keep ``result`` as the candidate, with its budget; announce it (worker thread)."""
        budget_keys = fits.budget_keys(result, self._certificate,
                                       self._settings.reference_certificate, data, self._log)
        message = self._to_message(result, budget_keys)
        with self._lock:
            self._budget = None if budget_keys is None else (result, budget_keys)
            self._result = result
            self._message = message
            self._set_state('done' if result.success else 'error', result.message)
        if result.success:
            self._on_result(result, message)
        self._on_status()
        # one call site per severity: rclpy refuses a second severity at the same call site
        # (a failed periodic fit in attitude mode, then a good one, raised ValueError)
        if result.success:
            self._log.info(f'fit {result.model}/{result.method}: {result.message}')
        else:
            self._log.warning(f'fit {result.model}/{result.method}: {result.message}')
        return result.success, result.message

    def _fit_failed(self, model: str, method: str, message: str) -> tuple[bool, str]:
        """Say that a fit could not be made (the last good calibration stays in use)."""
        with self._lock:
            # Before any reading the node is still waiting, whatever a client asked: the
            # state 'waiting' is what says "no readings yet" (a harness starts the coil only
            # once it has left it), and the first readings move it to 'accumulating'.
            self._set_state('error' if self._readings() else 'waiting', message)
        self._on_status()
        self._log.warning(f'no calibration: {message}')
        return False, message

    # -- requests ---------------------------------------------------------------------------

    def get(self, refit: bool = False, method: Optional[str] = None) -> Answer:
        """Answer with the candidate (fitting first when asked, or when there is none).

        A fit with another ``method`` than the candidate's is made first. The fit the
        answer carries is put in use when it succeeded.
        """
        running = self.fit_running()
        result = self._result
        if refit or (result is None and not running) or (
                method is not None and result is not None and result.method != method):
            ok, text = self.wait(self.start_fit(method))
        elif running:
            ok, text = self.wait(self._fit_future)
        else:
            ok, text = result.success, result.message
        with self._lock:
            result, message = self._result, self._message
            success = bool(ok and result is not None and result.success)
            if success:
                # The explicit call: the fit it answers with is the calibration in use.
                self._commit(result)
        return Answer(success, text, result, message)

    def commit(self, result: CalibrationResult) -> None:
        """Put ``result`` in use; the correction stops if it cannot be built from it."""
        with self._lock:
            self._commit(result)

    def _commit(self, result: CalibrationResult) -> None:
        """Put ``result`` in use (lock held).

        Committing the result already in use changes nothing: a polled cached answer neither
        rebuilds the Correction (a polar decomposition and a Sylvester solve, under the lock
        the ingestion takes) nor restarts the in-use age of ``/diagnostics``.
        """
        if result is self._committed:
            return
        self._committed = result
        self._committed_wall = time.monotonic()
        try:
            self._correction = Correction(result, 'sensor')
        except CorrectionError as err:
            self._correction = None
            self._log.warning(f'magnetic_field/calibrated stays silent: {err}')

    def reset(self) -> None:
        """Forget every sample, the candidate and the calibration in use (journal too)."""
        with self._lock:
            self._accumulator.reset()
            if self._free is not None:
                self._free.reset()
            if self._attitude is not None:
                self._attitude.reset()
                self._new_readings = 0
            self._result = None
            self._message = None
            self._committed = None
            self._correction = None
            self._autofit_done_for = None
            if self._journal is not None:
                self._journal.reset()
            self._set_state('waiting', 'reset: no samples')

    def save(self, directory: os.PathLike | str, name: str
             ) -> tuple[pathlib.Path, CalibrationResult]:
        """Save the calibration in use (with its budget) as ``directory/name``.

        Return the file's resolved path and the calibration saved.

        SaveRefused for a name with a directory part, a symbolic link, or nothing in use;
        MagcalError or OSError when the file cannot be written.
        """
        path = save_target(directory, name)
        with self._lock:
            result = self._committed
            budget = self._budget
        if result is None:
            raise SaveRefused('no calibration in use to save yet: call ~/get_calibration '
                              'first (it puts the latest fit in use)')
        save_calibration(path, result,
                         budget[1] if budget is not None and budget[0] is result else None)
        return path.resolve(), result

    # -- what it says -----------------------------------------------------------------------

    def status(self, now_s: float = 0.0,
               command_publishers: Callable[[], int] = lambda: 0) -> Status:
        """Return ``~/status`` (the journal flushed first: what it counts is in the file).

        ``now_s`` [s, a steady clock] and ``command_publishers()`` (how many publish coil
        commands) let a coil-mode engine that gets readings and no command say so.
        """
        with self._lock:
            if self._journal is not None:
                self._journal.flush()
            out = status_of.coil(self._accumulator, self._state, self._state_message,
                                 self._result)
            if self._attitude is not None:
                out.message = status_of.attitude(out, self._attitude, self._state_message,
                                                 self._result, self._source_error)
            elif self._free is not None:
                out.message = status_of.free(out, self._free, self._state_message)
            else:
                hint = self._coil_watch.hint(
                    now_s, self._accumulator.counts.readings, command_publishers(),
                    self._accumulator.sequence_id is not None)
                out.message = f'{out.message}; {hint}' if hint else out.message
        return out

    def health(self) -> Health:
        """Return what ``/diagnostics`` says of the engine."""
        with self._lock:
            acc = self._accumulator
            return Health(
                self._state, self._state_message, acc.steps_seen, acc.step_count,
                status_of.step_coverage(acc), self._result, self._committed,
                None if self._committed_wall is None
                else time.monotonic() - self._committed_wall,
                self._correction is not None, acc.frame_id)

    # -- the journal ------------------------------------------------------------------------

    def open_journal(self, path: str, node_name: str = '') -> None:
        """Open the journal ``path``; replay what it holds (a restart resumes).

        Every input is appended to it from then on; call :meth:`flush_journal` every
        :data:`JOURNAL_FLUSH_PERIOD_S`. MagcalError (one line) if it cannot be opened.
        """
        journal = JournalWriter(path, journal_header(self._accumulator, self._settings.frame_id,
                                                     node_name))
        with self._lock:
            self._journal = journal
            resumed = journal.resumed
            if resumed is not None:
                readings, kept = replay_journal(resumed.records, self._accumulator, self._free,
                                                self._attitude)
                if readings:
                    self._set_state('accumulating', 'resumed from the journal')
        self._log.info(fits.journal_opened(path, resumed, readings, kept)
                       if resumed is not None else f'journal {path}: new')
        journal.start_syncing(JOURNAL_SYNC_PERIOD_S,
                              lambda err: self._log.warning(f'journal fsync failed: {err}'))

    def flush_journal(self) -> None:
        """Write the buffered journal records to the file."""
        with self._lock:
            if self._journal is not None:
                self._journal.flush()

    def close(self) -> None:
        """Stop the fit worker (a running fit is abandoned) and close the journal."""
        self._fitter.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            if self._journal is not None:
                self._journal.close()
                self._journal = None
