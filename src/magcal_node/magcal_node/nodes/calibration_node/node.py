"""The calibration node: accumulates magnetometer samples of a coil session and serves the fit.

Thin ROS plumbing around one :class:`~magcal_node.calibrator.engine.CalibrationEngine` (no
ROS: the samples, the fit worker, the candidate and the calibration in use, the budget, the
journal): messages are converted to plain numbers at this edge
(:mod:`magcal_node.ros.conversions`) and given to the engine, services become its requests,
and what it says is published.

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
(:mod:`magcal_node.ingest.journal`, kept by the engine), flushed to the file before each
``~/status`` that counts it, so a node killed with SIGKILL and started again with the same
journal resumes with every reading its last status acknowledged.

Parameter ``reference: attitude``: the readings against IGRF-14 rotated by the vehicle's
attitude, its currents as stray-field terms (:mod:`magcal_node.nodes.calibration_node.attitude`,
its own object).

Parameter ``reference_certificate`` (a path, ``''``: none): the reference's certificate
(:mod:`magcal_node.calibration.metrology.certificate`); each fit gets its uncertainty budget,
logged line by line and written by ``~/save_calibration`` beside the statistical covariance
(``combined_covariance``, ``expanded_uncertainty``...) and carried by ``~/calibration``
(``budget_lines``, ``budget_std``...). A certificate that does not load stops the node at
start with a one-line error.

Services: ``~/get_calibration`` (magcal_msgs/GetCalibration), ``~/reset`` (std_srvs/Trigger),
``~/save_calibration`` (magcal_msgs/SaveCalibration), ``~/set_method`` (magcal_msgs/SetMethod).

Fits run on the engine's worker thread, never on the executor thread that takes the samples;
the services are served by a second node (``<name>_services``, same service names) on an
executor of their own (see :func:`main`); service callbacks never raise (they answer
``success: false``).
"""

from __future__ import annotations

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from sensor_msgs.msg import MagneticField, Temperature

from magcal_msgs.msg import Calibration, CalibrationStatus, FieldCommand, ScalarField

from ...calibration import CalibrationResult, METHODS, MODELS
from ...calibrator.engine import (CalibrationEngine, JOURNAL_FLUSH_PERIOD_S,
                                  WAIT_FOR_SIDE_CHANNELS)
from ...calibrator.settings import EngineSettings, plain_file_name
from ...ingest.certificate_file import load_certificate
from ...ingest.messages import field_command_event, stamp_to_seconds
from ...ros.conversions import field_msg, field_readings, result_to_msg
from ...ros.diagnostics import calibration_node_status, DiagnosticsPublisher
from ...ros.node_support import batch_subscription, declare_table, ParameterRow, run_node
from .attitude import ATTITUDE_PARAMETERS, AttitudeMode
from .free_steps import FREE_PARAMETERS, free_samples
from .services import CalibrationServices
from .status import status_msg

#: Reader history of reliable magnetometer input (messages; ~20 MB at most when full).
INPUT_HISTORY_DEPTH = 100_000
#: Longest wall time [s] the automatic fit waits, once the readings of a sequence are all in,
#: for temperatures and scalar readings still on their way.
SIDE_CHANNEL_WAIT_S = 2.0

_DEFAULT = EngineSettings()

#: The node's own parameters (read-only unless a row says otherwise), as declare_table.
PARAMETERS = (
    ParameterRow('model', _DEFAULT.model, f'Inverse model to fit: {", ".join(MODELS)}.',
                 read_only=False),
    ParameterRow('method', _DEFAULT.method,
                 f'Estimator: {", ".join(METHODS)}; auto = vector against the coil commands.',
                 read_only=False),
    ParameterRow('reference', _DEFAULT.reference,
                 "What the readings are calibrated against: 'vector' (the coil's commanded "
                 "field of each step), 'scalar' (the scalar_field topic: an absolute scalar "
                 "magnetometer), 'field' (a known constant modulus, field_T) or 'attitude' "
                 "(the vehicle's attitude and IGRF-14, with its current channels: "
                 'calibration_node/attitude.py).'),
    ParameterRow('field_T', _DEFAULT.field_T,
                 "The field modulus at the site [T] for reference 'field' (e.g. from IGRF).",
                 range=(0.0, 1e-2)),
    ParameterRow('robust', _DEFAULT.robust, 'Huber-weight the fit and count rejected samples.',
                 read_only=False),
    ParameterRow('min_steps', _DEFAULT.min_steps,
                 "Settled steps needed before fitting (0: the method's minimum).",
                 range=(0, 1_000_000), read_only=False),
    ParameterRow('extra_settle_s', _DEFAULT.extra_settle_s,
                 'Readings discarded after the coil reports settled [s].', range=(0.0, 3600.0)),
    ParameterRow('outlier_cut', _DEFAULT.outlier_cut,
                 'Readings farther than this many robust sigmas from a step median are '
                 'rejected.', range=(2.0, 100.0)),
    ParameterRow('min_readings_per_step', _DEFAULT.min_readings_per_step,
                 'Usable readings a step needs to give a sample.', range=(1, 1_000_000)),
    ParameterRow('frame_id', _DEFAULT.frame_id,
                 'Accept readings of this sensor frame only (empty: the first frame seen).'),
    ParameterRow('autofit', _DEFAULT.autofit, 'Fit when the coil sequence completes.',
                 read_only=False),
    ParameterRow('output_dir', '',
                 'Directory calibration files are saved in (empty: the working directory); '
                 'save requests cannot name a file outside it.'),
    ParameterRow('output_file', 'calibration.yaml', 'Default file name of ~/save_calibration.',
                 read_only=False),
    ParameterRow('reliable_input', False,
                 'Subscribe to magnetic_field and the temperatures with reliable QoS (a deep '
                 'history) instead of sensor-data QoS.'),
    ParameterRow('fit_timeout_s', _DEFAULT.fit_timeout_s,
                 'Longest a service call waits for a fit [s].', range=(0.1, 3600.0),
                 read_only=False),
    ParameterRow('journal', '',
                 'Append every reading, coil step, temperature and scalar reference to this '
                 'journal file, and resume from it when it exists (empty: no journal).'),
    ParameterRow('max_time_jump_s', _DEFAULT.max_time_jump_s,
                 'A reading stamped this much [s] away from the latest one is a clock jump and '
                 'is rejected (0: no check).', range=(0.0, 1e9)),
    ParameterRow('reference_certificate', _DEFAULT.reference_certificate,
                 "Path of the reference's certificate (YAML, kind coil or scalar): every fit "
                 'gets its uncertainty budget, logged and saved with the calibration (empty: '
                 'none).'),
)


class CalibrationNode(Node):
    """Give the engine the samples, publish what it says, serve its fits."""

    def __init__(self, **kwargs) -> None:
        """Declare parameters, topics and services; MagcalError (one line) for a bad one."""
        super().__init__('calibration_node', **kwargs)
        self.param = declare_table(self, PARAMETERS + FREE_PARAMETERS + ATTITUDE_PARAMETERS)
        self.add_on_set_parameters_callback(self._check_parameters)
        get = self.param
        certificate_path = get('reference_certificate')
        certificate = load_certificate(certificate_path) if certificate_path else None
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._side_channel_timer = None
        attitude = AttitudeMode(self) if get('reference') == 'attitude' else None
        self.engine = CalibrationEngine(
            EngineSettings(**{name: get(name) for name in EngineSettings.names()}),
            free=None if attitude else free_samples(get),
            attitude=attitude.samples if attitude else None, certificate=certificate,
            topics={name: self.resolve_topic_name(name)
                    for name in ('magnetic_field', 'field_command', 'scalar_field')},
            log=self.get_logger(), to_message=self._to_message, on_result=self._on_result,
            on_status=self._publish_status)
        self._attitude = attitude
        if attitude is not None:
            attitude.start(self.engine)

        command_qos = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # Reliable input keeps a deep reader history: DDS acknowledges a sample once it is in
        # the history, so a burst waits there for this (Python, slower) callback instead of
        # being overwritten. Measured here: no loss at 2 kHz with depth 1e5, loss with 1e3.
        mag_qos = (QoSProfile(depth=INPUT_HISTORY_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
                   if get('reliable_input') else qos_profile_sensor_data)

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
        if get('journal'):
            self.engine.open_journal(get('journal'), self.get_fully_qualified_name())
            self.create_timer(JOURNAL_FLUSH_PERIOD_S, self.engine.flush_journal)
        self.create_timer(0.5, self._publish_status)
        self.get_logger().info('calibration node ready: waiting for readings and coil commands')

    # -- parameters -------------------------------------------------------------------------

    def _check_parameters(self, params) -> SetParametersResult:
        """Refuse a bad model, method or output_file; give the engine the new settings."""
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
        engine = getattr(self, 'engine', None)
        changes = {p.name: p.value for p in params if p.name in EngineSettings.names()}
        if engine is not None and changes:
            engine.configure(**changes)
        return SetParametersResult(successful=True)

    # -- subscriptions ----------------------------------------------------------------------

    def _on_readings(self, msgs: list) -> None:
        """Take a batch of readings.

        See :func:`~magcal_node.ros.node_support.batch_subscription`.
        """
        stamps, raw, covariance = field_readings(msgs)
        in_use = self.engine.add_readings(stamps, raw, [msg.header.frame_id for msg in msgs])
        if self.engine.mode != 'free':
            self._autofit()
        if in_use is not None:
            self._publish_corrected(msgs, stamps, raw, covariance, *in_use)

    def _on_command(self, msg: FieldCommand) -> None:
        if self.engine.add_command(field_command_event(msg)):
            self._publish_status()
        self._autofit()

    def _on_scalar(self, msg: ScalarField) -> None:
        self.engine.add_scalar(stamp_to_seconds(msg.header.stamp), msg.field, msg.variance)
        if self.engine.mode != 'free':
            self._autofit()

    def _on_temperatures(self, which: str, msgs: list) -> None:
        self.engine.add_temperatures(
            which, [(stamp_to_seconds(msg.header.stamp), msg.temperature) for msg in msgs])
        self._autofit()

    def _autofit(self, waited: bool = False) -> None:
        """Let the engine start its automatic fit; wait for the side channels when it asks.

        The wait is at most SIDE_CHANNEL_WAIT_S of wall time (a one-shot timer calls back
        with ``waited``).
        """
        if (self.engine.autofit(waited) == WAIT_FOR_SIDE_CHANNELS
                and self._side_channel_timer is None):
            self._side_channel_timer = self.create_timer(
                SIDE_CHANNEL_WAIT_S, self._on_side_channel_wait, clock=self._wall)

    def _on_side_channel_wait(self) -> None:
        """Fit after waiting SIDE_CHANNEL_WAIT_S for side channels that did not come."""
        if self._side_channel_timer is not None:
            self.destroy_timer(self._side_channel_timer)
            self._side_channel_timer = None
        self._autofit(waited=True)

    # -- publications -----------------------------------------------------------------------

    def _publish_corrected(self, msgs: list, stamps, raw, covariance, correction,
                           keep) -> None:
        """Publish the readings of a batch marked ``keep`` corrected, with their covariance.

        The corrected topic is volatile: with no subscriber nothing would be delivered, so
        nothing is computed either.
        """
        if not np.any(keep) or self._corrected_pub.get_subscription_count() == 0:
            return
        index = np.flatnonzero(keep)
        out = self.engine.correct(correction, raw[index], covariance[index], stamps[index])
        for k, i in enumerate(index):
            header = msgs[i].header
            self._corrected_pub.publish(
                field_msg(header.stamp, header.frame_id, out.field[k], out.covariance[k]))

    def _to_message(self, result: CalibrationResult, budget: dict | None) -> Calibration:
        return result_to_msg(result, self.get_clock().now().to_msg(), budget)

    def _on_result(self, result: CalibrationResult, msg: Calibration) -> None:
        """Publish a good fit on the latched ``~/calibration`` (the engine's worker thread)."""
        self._calibration_pub.publish(msg)

    def _publish_status(self) -> None:
        topic = self.resolve_topic_name('field_command')
        status = self.engine.status(self._wall.now().nanoseconds * 1e-9,
                                    lambda: self.count_publishers(topic))
        self._status_pub.publish(status_msg(status, self.get_clock().now().to_msg()))

    def _publish_diagnostics(self) -> None:
        health = self.engine.health()
        level, message, values = calibration_node_status(
            health.state, health.state_message, health.steps_seen, health.steps_expected,
            health.coverage, health.latest, health.in_use, health.in_use_age_s,
            health.correcting)
        self._diagnostics.publish(level, message, values, hardware_id=health.frame_id)

    def destroy_node(self) -> None:
        """Stop the engine's fit worker and journal, then the node."""
        self.engine.close()
        super().destroy_node()


def serve(node: CalibrationNode) -> Node:
    """Return the node that serves the calibration node's services (see :func:`main`)."""
    return CalibrationServices(node, node.engine, node.param).node


def main(args=None) -> int:
    """Run the calibration node until shut down; return the exit code.

    Two executors: rclpy's multi-threaded executor ingests several times fewer messages per
    second than the single-threaded one, so the samples are taken by a single-threaded executor
    on the main thread, and the services, which may wait for a fit, are served by a
    multi-threaded executor of their own on a second thread (:func:`run_node`'s ``services``).
    A service call never stalls the ingestion, and two clients calling during a fit are both
    answered.
    """
    return run_node(CalibrationNode, 'calibration_node', args, services=serve)


if __name__ == '__main__':
    raise SystemExit(main())
