"""The calibration node: accumulates magnetometer samples of a coil session and serves the fit.

Thin ROS plumbing around :mod:`magcal_node.ingest.accumulator` (pairing readings with coil
commands) and :mod:`magcal_node.calibration` (the fit). Messages are converted to plain numbers
at this edge (:mod:`magcal_node.ros.conversions`).

Topics (relative names, so the node works under a namespace; all remappable):

- in  ``magnetic_field`` (sensor_msgs/MagneticField, sensor-data QoS or reliable): raw readings.
- in  ``field_command`` (magcal_msgs/FieldCommand, reliable, transient local): coil steps.
- in  ``temperature/sensor``, ``temperature/electronics`` (sensor_msgs/Temperature).
- out ``~/calibration`` (magcal_msgs/Calibration, reliable, transient local): the latest fit.
- out ``~/status`` (magcal_msgs/CalibrationStatus, reliable): progress.
- out ``magnetic_field/calibrated`` (sensor_msgs/MagneticField, reliable): the live stream
  corrected with the calibration in use by :mod:`magcal_node.deploy.correction`, as
  ``magnetometer_corrector`` with ``output_frame: sensor`` does (b and K, the readings' frame,
  the propagated covariance, Ørsted temperature terms).
- out ``/diagnostics``: state, steps, coverage, residual against the noise floor, the age of
  the calibration in use.

The calibration in use (the corrected stream, ``~/save_calibration``) changes only through an
explicit service call: ``~/get_calibration`` puts the fit it answers with in use (``~/reset``
clears it). A fit made because a topic message completed the coil sequence (``autofit``) is a
candidate: it is published on ``~/calibration`` and in ``~/status``, and is what the next
``~/get_calibration`` answers with, but a flood of topic messages cannot change the coefficients
in use.

Parameter ``journal`` (a path): every input is appended to a crash-safe journal
(:mod:`magcal_node.ingest.journal`, kept by :mod:`magcal_node.nodes.calibration_node.journal`),
flushed to the file before each ``~/status`` that counts it, so a node killed with SIGKILL and
started again with the same journal resumes with every reading its last status acknowledged.

Parameter ``reference: attitude``: the readings against IGRF-14 rotated by the vehicle's
attitude, its currents as stray-field terms (:mod:`magcal_node.nodes.calibration_node.attitude`,
its own object).

Parameter ``reference_certificate`` (a path, ``''``: none): the reference's certificate
(:mod:`magcal_node.calibration.certificate`); each fit gets its uncertainty budget, logged
line by line and written by ``~/save_calibration`` beside the statistical covariance
(``combined_covariance``, ``expanded_uncertainty``...). ``Calibration.msg`` is unchanged. A
certificate that does not load stops the node at start with a one-line error.

Services: ``~/get_calibration`` (magcal_msgs/GetCalibration), ``~/reset`` (std_srvs/Trigger),
``~/save_calibration`` (magcal_msgs/SaveCalibration), ``~/set_method`` (magcal_msgs/SetMethod).

Fits run on a worker thread, never on the executor thread that takes the samples; the services
are served by a second node (``<name>_services``, same service names) on an executor of their
own (see :func:`main`); service callbacks never raise (they answer ``success: false``).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import threading
import time
from typing import Optional

import numpy as np
import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from sensor_msgs.msg import MagneticField, Temperature

from magcal_msgs.msg import Calibration, CalibrationStatus, FieldCommand, ScalarField

from ...calibration import METHODS, MODELS, CalibrationResult, fit
from ...calibration.errors import MagcalError
from ...calibration.summary import format_budget
from .attitude import AttitudeMode, declare_attitude_parameters
from ...ingest.certificate_file import budget_file_keys, budget_outputs, load_certificate
from .journal import CalibrationJournalMixin
from .services import plain_file_name, CalibrationServices
from .status import CalibrationStatusMixin
from ...deploy.correction import correct_stream, Correction, CorrectionError, LatestTemperatures
from ...ros.diagnostics import DiagnosticsPublisher
from .free_steps import FreeModeMixin
from ...ros.node_support import batch_subscription, declare_table, init_holding_signals
from ...ingest.accumulator import left_out_warnings, StepAccumulator
from ...ingest.journal import JournalWriter
from ...ingest.messages import field_command_event, stamp_to_seconds
from ...ros.conversions import field_msg, field_readings, result_to_msg

#: Reader history of reliable magnetometer input (messages; ~20 MB at most when full).
INPUT_HISTORY_DEPTH = 100_000
#: Longest wall time [s] the automatic fit waits, once the readings of a sequence are all in,
#: for temperatures and scalar readings still on their way.
SIDE_CHANNEL_WAIT_S = 2.0

#: Minimum number of settled steps before a fit is attempted, per method.
MIN_STEPS = {'vector': 6, 'scalar': 12, 'thin_shell_bisection': 12, 'orsted': 12, 'auto': 6}


#: The node's parameters: (name, default, description, range, read_only), as declare_table.
PARAMETERS = (
    ('model', 'linear12', f'Inverse model to fit: {", ".join(MODELS)}.', None, False),
    ('method', 'auto',
     f'Estimator: {", ".join(METHODS)}; auto = vector against the coil commands.', None, False),
    ('reference', 'vector',
     "What the readings are calibrated against: 'vector' (the coil's commanded field of each "
     "step), 'scalar' (the scalar_field topic: an absolute scalar magnetometer), 'field' (a "
     "known constant modulus, field_T) or 'attitude' (the vehicle's attitude and IGRF-14, "
     'with its current channels: calibration_node/attitude.py).'),
    ('field_T', 0.0, "The field modulus at the site [T] for reference 'field' (e.g. from IGRF).",
     (0.0, 1e-2)),
    ('robust', True, 'Huber-weight the fit and count rejected samples.', None, False),
    ('min_steps', 0, "Settled steps needed before fitting (0: the method's minimum).",
     (0, 1_000_000), False),
    ('extra_settle_s', 0.0, 'Readings discarded after the coil reports settled [s].',
     (0.0, 3600.0)),
    ('outlier_cut', 4.5,
     'Readings farther than this many robust sigmas from a step median are rejected.',
     (2.0, 100.0)),
    ('min_readings_per_step', 3, 'Usable readings a step needs to give a sample.',
     (1, 1_000_000)),
    ('frame_id', '', 'Accept readings of this sensor frame only (empty: the first frame seen).'),
    ('autofit', True, 'Fit when the coil sequence completes.', None, False),
    ('output_dir', '',
     'Directory calibration files are saved in (empty: the working directory); save requests '
     'cannot name a file outside it.'),
    ('output_file', 'calibration.yaml', 'Default file name of ~/save_calibration.', None,
     False),
    ('reliable_input', False,
     'Subscribe to magnetic_field and the temperatures with reliable QoS (a deep history) '
     'instead of sensor-data QoS.'),
    ('fit_timeout_s', 120.0, 'Longest a service call waits for a fit [s].', (0.1, 3600.0),
     False),
    ('journal', '',
     'Append every reading, coil step, temperature and scalar reference to this journal '
     'file, and resume from it when it exists (empty: no journal).'),
    ('max_time_jump_s', 60.0,
     'A reading stamped this much [s] away from the latest one is a clock jump and is '
     'rejected (0: no check).', (0.0, 1e9)),
    ('reference_certificate', '',
     "Path of the reference's certificate (YAML, kind coil or scalar): every fit gets its "
     'uncertainty budget, logged and saved with the calibration (empty: none).'),
)


class CalibrationNode(CalibrationServices, CalibrationStatusMixin, CalibrationJournalMixin,
                      FreeModeMixin, Node):
    """Accumulate samples, fit on completion or request, publish and serve the result."""

    def __init__(self, **kwargs) -> None:
        """Declare parameters, topics and services."""
        super().__init__('calibration_node', **kwargs)
        declare_table(self, PARAMETERS)
        self._declare_free_parameters()
        declare_attitude_parameters(self)
        self.add_on_set_parameters_callback(self._check_parameters)
        certificate_path = self._param('reference_certificate')
        self._certificate = load_certificate(certificate_path) if certificate_path else None
        # The latest fit's budget, as the calibration file's keys: (that fit, keys).
        self._budget: Optional[tuple[CalibrationResult, dict]] = None

        self._lock = threading.Lock()
        self._accumulator = StepAccumulator(
            extra_settle_s=self._param('extra_settle_s'),
            outlier_cut=self._param('outlier_cut'),
            min_readings_per_step=self._param('min_readings_per_step'),
            frame_id=self._param('frame_id'),
            max_time_jump_s=self._param('max_time_jump_s') or None)
        self._fitter = concurrent.futures.ThreadPoolExecutor(max_workers=1,
                                                             thread_name_prefix='fit')
        self._fit_future: Optional[concurrent.futures.Future] = None
        # The latest fit (a candidate, published on ~/calibration), and the calibration in
        # use (the corrected stream, saved files): only a ~/get_calibration call commits the
        # fit it answers with; no topic message ever changes the coefficients in use.
        self._result: Optional[CalibrationResult] = None
        self._result_msg: Optional[Calibration] = None
        self._committed: Optional[CalibrationResult] = None
        self._correction: Optional[Correction] = None
        self._committed_wall: Optional[float] = None
        self._temperatures = LatestTemperatures()
        self._warned_jump = False
        self._state = 'waiting'
        self._state_message = 'no readings yet'
        self._autofit_done_for: Optional[int] = None
        self._side_channel_timer = None
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._attitude = (AttitudeMode(self, self._lock, lambda: self._start_fit(None),
                                       self._fit_running)
                          if self._param('reference') == 'attitude' else None)
        self._free = None if self._attitude else self._make_free_samples()

        command_qos = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # Reliable input keeps a deep reader history: DDS acknowledges a sample once it is in
        # the history, so a burst waits there for this (Python, slower) callback instead of
        # being overwritten. Measured here: no loss at 2 kHz with depth 1e5, loss with 1e3.
        mag_qos = (QoSProfile(depth=INPUT_HISTORY_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
                   if self._param('reliable_input') else qos_profile_sensor_data)

        batch_subscription(self, MagneticField, 'magnetic_field', self._on_readings, mag_qos)
        self.create_subscription(FieldCommand, 'field_command', self._on_command, command_qos)
        self.create_subscription(ScalarField, 'scalar_field', self._on_scalar, command_qos)
        for which in ('sensor', 'electronics'):
            # In batches too: one message per executor cycle would fall behind the readings'
            # batches, and a fit would find the last steps' temperatures not yet taken.
            batch_subscription(
                self, Temperature, f'temperature/{which}',
                lambda msgs, which=which: self._on_temperatures(which, msgs), mag_qos)
        self._calibration_pub = self.create_publisher(Calibration, '~/calibration', latched)
        self._status_pub = self.create_publisher(CalibrationStatus, '~/status', 10)
        self._corrected_pub = self.create_publisher(
            MagneticField, 'magnetic_field/calibrated',
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self._diagnostics = DiagnosticsPublisher(self)
        self.create_timer(1.0, self._publish_diagnostics, clock=self._wall)
        self._journal: Optional[JournalWriter] = None
        if self._param('journal'):
            self._open_journal(self._param('journal'))
        self.create_timer(0.5, self._publish_status)
        self.get_logger().info('calibration node ready: waiting for readings and coil commands')

    # -- parameters -------------------------------------------------------------------------

    def _param(self, name: str):
        return self.get_parameter(name).value

    def _check_parameters(self, params) -> SetParametersResult:
        for param in params:
            if param.name == 'model' and param.value not in MODELS:
                return SetParametersResult(
                    successful=False, reason=f'model must be one of {", ".join(MODELS)}')
            if param.name == 'method' and param.value not in METHODS:
                return SetParametersResult(
                    successful=False, reason=f'method must be one of {", ".join(METHODS)}')
            if param.name == 'output_file' and not plain_file_name(param.value):
                return SetParametersResult(
                    successful=False, reason='output_file must be a plain file name')
        return SetParametersResult(successful=True)

    # -- subscriptions ----------------------------------------------------------------------

    def _on_readings(self, msgs: list) -> None:
        """Take a batch of readings.

        See :func:`~magcal_node.ros.node_support.batch_subscription`.
        """
        stamps, raw, covariance = field_readings(msgs)
        if self._free is not None:
            self._on_free_readings(msgs, stamps, raw, covariance)
            return
        if self._attitude is not None:   # it journals them and takes the lock itself
            self._attitude.add_readings(msgs, stamps, raw)
        acc = self._accumulator
        with self._lock:
            for msg, stamp, value in zip(msgs, stamps, raw) if self._attitude is None else ():
                frame_id = msg.header.frame_id
                if self._journal is not None:
                    self._journal.reading(stamp, value, frame_id)
                acc.add_reading(stamp, value, frame_id)
            correction = self._correction
            if self._state == 'waiting':
                self._set_state('accumulating', 'readings arriving')
            jump = acc.first_time_jump
        if jump is not None and not self._warned_jump:
            self._warned_jump = True
            self.get_logger().warning(
                f'the sensor clock jumped from {jump[0]:.3f} s to {jump[1]:.3f} s: readings '
                'this far from the latest are rejected (counted as time jumps)')
        self._autofit_if_complete()
        if correction is not None:
            expected = correction.result.frame_id
            keep = np.isfinite(raw).all(axis=1)
            if expected:
                keep &= np.array([msg.header.frame_id == expected for msg in msgs])
            self._publish_corrected(msgs, stamps, raw, covariance, keep, correction)

    def _on_command(self, msg: FieldCommand) -> None:
        event = field_command_event(msg)
        with self._lock:
            before = self._accumulator.sequence_id
            if self._journal is not None:
                self._journal.command(event)
            self._accumulator.add_command(event)
            if before is not None and before != event.sequence_id:
                self.get_logger().info(f'sequence {event.sequence_id} started: samples reset')
        if event.settled or event.completes_sequence:
            self._publish_status()
        self._autofit_if_complete()

    def _autofit_if_complete(self, waited: bool = False) -> None:
        """Start the automatic fit once per sequence, when its last step is reduced.

        When the readings are complete but a side channel (temperatures, scalar reference)
        has not passed the end yet, the fit waits for it at most SIDE_CHANNEL_WAIT_S of wall
        time (a one-shot timer calls back with ``waited``): a channel that stopped at the
        end must not hold the fit back for ever.
        """
        acc = self._accumulator
        if self._autofit_done_for == acc.sequence_id or not self._param('autofit'):
            return
        if not acc.complete:
            if not acc.readings_complete:
                return
            if not waited:
                if self._side_channel_timer is None:
                    self._side_channel_timer = self.create_timer(
                        SIDE_CHANNEL_WAIT_S, self._on_side_channel_wait, clock=self._wall)
                return
        with self._lock:
            if self._autofit_done_for == acc.sequence_id:
                return
            self._autofit_done_for = acc.sequence_id
            steps = acc.steps_seen
        self.get_logger().info(f'sequence complete with {steps} settled steps: fitting')
        self._start_fit(None)

    def _on_side_channel_wait(self) -> None:
        """Fit after waiting SIDE_CHANNEL_WAIT_S for side channels that did not come."""
        if self._side_channel_timer is not None:
            self.destroy_timer(self._side_channel_timer)
            self._side_channel_timer = None
        self._autofit_if_complete(waited=True)

    def _on_scalar(self, msg: ScalarField) -> None:
        with self._lock:
            stamp = stamp_to_seconds(msg.header.stamp)
            if self._journal is not None:
                self._journal.scalar(stamp, msg.field, msg.variance)
            if self._free is not None:
                self._free.add_scalar(stamp, msg.field, msg.variance)
                return
            self._accumulator.add_scalar(stamp, msg.field, msg.variance)
        self._autofit_if_complete()

    def _on_temperatures(self, which: str, msgs: list) -> None:
        with self._lock:
            for msg in msgs:
                stamp = stamp_to_seconds(msg.header.stamp)
                if self._journal is not None:
                    self._journal.temperature(which, stamp, msg.temperature)
                self._accumulator.add_temperature(which, stamp, msg.temperature)
                self._temperatures.update(which, stamp, msg.temperature)
        self._autofit_if_complete()

    def _publish_corrected(self, msgs: list, stamps, raw, covariance, keep,
                           correction: Correction) -> None:
        """Publish the readings of a batch marked ``keep`` corrected, with their covariance.

        The corrected topic is volatile: with no subscriber nothing would be delivered, so
        nothing is computed either.
        """
        if not np.any(keep) or self._corrected_pub.get_subscription_count() == 0:
            return
        index = np.flatnonzero(keep)
        out, _ = correct_stream(correction, raw[index], covariance[index], stamps[index],
                                self._temperatures, getattr(self._attitude, 'latest', None))
        for k, i in enumerate(index):
            header = msgs[i].header
            self._corrected_pub.publish(
                field_msg(header.stamp, header.frame_id, out.field[k], out.covariance[k]))

    def _commit(self, result: CalibrationResult) -> None:
        """Put ``result`` in use (call with the lock held); the stream stops if it cannot.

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
            self.get_logger().warning(f'magnetic_field/calibrated stays silent: {err}')

    # -- fitting ----------------------------------------------------------------------------

    def _missing(self, method: str) -> Optional[str]:
        """Say what is missing before a fit makes sense, or None when there is enough."""
        acc = self._accumulator
        needed = self._param('min_steps') or MIN_STEPS.get(method, 12)
        if acc.counts.readings == 0:
            return ('no magnetometer readings received yet on '
                    f'{self.resolve_topic_name("magnetic_field")}')
        if acc.sequence_id is None:
            return ('no coil field commands received yet on '
                    f'{self.resolve_topic_name("field_command")}')
        if self._param('reference') == 'scalar' and acc.counts.scalar == 0:
            return ('no scalar reference readings received yet on '
                    f'{self.resolve_topic_name("scalar_field")}')
        if acc.steps_seen < needed:
            expected = f' of {acc.step_count}' if acc.step_count else ''
            return (f'{acc.steps_seen}{expected} settled steps so far; the {method} fit needs '
                    f'at least {needed}')
        return None

    def _start_fit(self, method: Optional[str]) -> concurrent.futures.Future:
        """Submit a fit unless one is running; return the future of the running one."""
        with self._lock:
            if self._fit_future is not None and not self._fit_future.done():
                return self._fit_future
            self._fit_future = self._fitter.submit(self._fit, method)
            return self._fit_future

    def _fit(self, method: Optional[str]) -> tuple[bool, str]:
        """Fit the accumulated samples (worker thread); publish and keep the result."""
        method = method or self._param('method')
        model = self._param('model')
        if self._free is not None:
            return self._fit_free(model, method)
        if self._attitude is not None:
            return self._fit_attitude(model)
        with self._lock:
            missing = self._missing(method)
            reference = self._param('reference')
            field = self._param('field_T') if reference == 'field' else None
            if missing is None and reference == 'field' and not field:
                missing = "reference 'field' needs the parameter field_T (the modulus, T)"
            if missing is None:
                try:
                    data = self._accumulator.to_calibration_data(
                        'scalar' if reference == 'scalar' else 'vector')
                    if reference == 'field':
                        data = dataclasses.replace(data, reference_vector=None)
                except MagcalError as err:
                    missing = str(err)
            no_scalar = list(self._accumulator.steps_without_scalar)
            short = list(self._accumulator.steps_short)
            counts = dataclasses.replace(self._accumulator.counts)
            jump = self._accumulator.first_time_jump
            if missing is None:
                self._set_state('fitting', f'fitting {model} with {method}')
        if missing is not None:
            return self._fit_failed(model, method, missing)
        return self._fit_data(data, model, method, field, reference, no_scalar, counts, jump,
                              short)

    def _fit_data(self, data, model: str, method: str, field: Optional[float], reference: str,
                  no_scalar: list, counts, jump, short: list) -> tuple[bool, str]:
        """Fit ``data`` (worker thread); publish and keep the result."""
        try:
            result = fit(data, model=model, method=method, robust=self._param('robust'),
                         field=field)
        except MagcalError as err:
            return self._fit_failed(model, method, str(err))
        except Exception as err:  # noqa: BLE001 - a failed fit must not kill the node
            self.get_logger().error(f'fit failed: {type(err).__name__}: {err}')
            return self._fit_failed(model, method,
                                    f'internal error in the fit: {type(err).__name__}: {err}')
        units = [w for w, code in zip(result.warnings, result.warning_codes)
                 if code == 'units_suspect']
        if units:
            # sensor_msgs/MagneticField is tesla by definition: a driver that publishes
            # microtesla or gauss in it is broken, and a calibration of it would be labelled
            # wrong; refuse it rather than put it in use.
            return self._fit_failed(model, method, f'{units[0].split(":")[0]}: '
                                    'sensor_msgs/MagneticField carries tesla; fix the '
                                    "driver's units (no calibration made)")
        for item in left_out_warnings(counts, jump, short, no_scalar,
                                      self._accumulator.min_readings_per_step, data.frame_id,
                                      reference == 'scalar'):
            result.add_warning(item)
        return self._keep_result(result, data)

    def _fit_attitude(self, model: str) -> tuple[bool, str]:
        """Fit the attitude mode's samples (worker thread); publish and keep the result."""
        try:
            data = self._attitude.data(model)
            with self._lock:
                self._set_state('fitting', f'fitting {model} against the attitude on '
                                f'{len(data.time)} readings')
            result = self._attitude.fit(data, model, self._param('robust'))
        except MagcalError as err:
            return self._fit_failed(model, 'attitude', str(err))
        except Exception as err:  # noqa: BLE001 - a failed fit must not kill the node
            self.get_logger().error(f'fit failed: {type(err).__name__}: {err}')
            return self._fit_failed(model, 'attitude',
                                    f'internal error in the fit: {type(err).__name__}: {err}')
        return self._keep_result(result, None)

    def _keep_result(self, result: CalibrationResult, data) -> tuple[bool, str]:
        """Keep ``result`` as the candidate, with its budget; publish it (worker thread)."""
        budget_keys = self._budget_of(result, data)
        msg = result_to_msg(result, self.get_clock().now().to_msg())
        with self._lock:
            self._budget = None if budget_keys is None else (result, budget_keys)
            self._result = result
            self._result_msg = msg
            self._set_state('done' if result.success else 'error', result.message)
        if result.success:
            self._calibration_pub.publish(msg)
        self._publish_status()
        # one call site per severity: rclpy refuses a second severity at the same call site
        # (a failed periodic fit in attitude mode, then a good one, raised ValueError)
        if result.success:
            self.get_logger().info(f'fit {result.model}/{result.method}: {result.message}')
        else:
            self.get_logger().warning(f'fit {result.model}/{result.method}: {result.message}')
        return result.success, result.message

    def _budget_of(self, result: CalibrationResult, data) -> Optional[dict]:
        """Return the file keys of the budget of ``result`` (logged), or None without one.

        A certificate that does not fit the fit (a coil's for a modulus fit) is a warning of
        the result, not a failed fit.
        """
        if self._certificate is None or not result.success:
            return None
        source = self._param('reference_certificate')
        try:
            budget, keys = budget_outputs(result, self._certificate, source, data=data)
        except MagcalError as err:
            result.warnings.append(f'no uncertainty budget: {err}')
            return None
        if budget is None:
            return None
        for line in format_budget(result, budget):
            self.get_logger().info(f'budget: {line}')
        return budget_file_keys(budget, keys)

    def _fit_failed(self, model: str, method: str, message: str) -> tuple[bool, str]:
        """Publish that a fit could not be made (the last good calibration stays in use)."""
        with self._lock:
            # Before any reading the node is still waiting, whatever a client asked: the
            # state 'waiting' is what says "no readings yet" (a harness starts the coil only
            # once it has left it), and the first readings move it to 'accumulating'.
            mode = self._free if self._free is not None else self._attitude
            readings = mode.readings if mode is not None else self._accumulator.counts.readings
            self._set_state('error' if readings else 'waiting', message)
        # The latched ~/calibration keeps the last good calibration; the failure goes out on
        # ~/status and in the service answer.
        self._publish_status()
        self.get_logger().warning(f'no calibration: {message}')
        return False, message

    def _fit_running(self) -> bool:
        return self._fit_future is not None and not self._fit_future.done()

    def _wait(self, future: concurrent.futures.Future) -> tuple[bool, str]:
        try:
            return future.result(timeout=self._param('fit_timeout_s'))
        except concurrent.futures.TimeoutError:
            return False, 'the fit is still running; ask again later'

    def destroy_node(self) -> None:
        """Stop the fit worker, then the node."""
        self._fitter.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            if self._journal is not None:
                self._journal.close()
                self._journal = None
        super().destroy_node()


def main(args=None) -> None:
    """Run the calibration node until shut down.

    Two executors: rclpy's multi-threaded executor ingests several times fewer messages per
    second than the single-threaded one, so the samples are taken by a single-threaded executor
    on the main thread, and the services, which may wait for a fit, are served by a
    multi-threaded executor of their own on a second thread. A service call never stalls the
    ingestion, and two clients calling during a fit are both answered.
    """
    held = init_holding_signals(args)
    try:
        node = CalibrationNode()
    except MagcalError as err:
        # A bad journal path, say: one line, not a traceback.
        print(f'calibration_node: error: {err}', flush=True)
        rclpy.try_shutdown()
        raise SystemExit(1) from None
    services = node.create_service_node()
    service_executor = MultiThreadedExecutor(num_threads=3)
    service_executor.add_node(services)
    service_thread = threading.Thread(target=service_executor.spin, name='services',
                                      daemon=True)
    try:
        # Stopped while it was built: neither thread runs, and the node exits at once.
        if not held.release():
            service_thread.start()
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # As in ros.node_support.run_node: a signal that shuts the context down in the middle of a
        # take makes it fail (seen: pybind11's "Unable to convert call argument" after the
        # fit, at the session's stop); that is a shutdown, not an error. Anything else is.
        if rclpy.ok():
            raise
    finally:
        service_executor.shutdown(timeout_sec=1.0)
        # Its thread out of rclpy's wait before the nodes and the context go: a process that
        # exits with it still inside was aborted now and then ("terminate called without an
        # active exception").
        if service_thread.ident is not None:
            service_thread.join(timeout=2.0)
        services.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
