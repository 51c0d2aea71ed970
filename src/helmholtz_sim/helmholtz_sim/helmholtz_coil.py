"""ROS 2 node ``helmholtz_coil``: the simulated calibration lab and the source of sim time.

Thin plumbing around the pure modules :mod:`.field_sequence` (which fields), :mod:`.coil_model`
(what the coil makes of them) and :mod:`.coil_schedule` (when). All quantities SI.

Topics (published):
- ``field_command`` (magcal_msgs/FieldCommand; reliable, transient local, depth
  ``2 * steps + 16`` so a late subscriber still gets every step of a run): one message when a
  step begins (``settled=False``) and one when it has settled (``settled=True``), stamped with
  the sim time at which that state begins; after the last step a *sequence complete* marker
  with ``step_index == step_count``, field zero, ``settled=False``. ``stop`` publishes the
  interrupted step's index with field zero and ``settled=False``.
- ``sim/produced_field`` (geometry_msgs/Vector3Stamped; reliable, volatile, depth 100 000):
  simulation only, the true field at the sensor in the coil frame [T], every tick.
- ``/clock`` (rosgraph_msgs/Clock; reliable, depth 10): the sim time.

Services (std_srvs/Trigger): ``~/start`` (begin, or resume a stopped step), ``~/stop`` (coil
off, resumable), ``~/restart`` (step 0 now with a new sequence id). With ``start_at_s`` set,
step 0 begins at that sim time when the start comes before it, so the timeline does not depend
on when the request came; ``speed_until_start`` paces sim time until the start, and again
from ``idle_after_s`` after the sequence completed.

Sim time: tick ``n`` is at ``start_time_s + n * tick_s``, and sim time runs at ``speed``
times wall time. A steady (wall) timer wakes every ``wakeup_period_s`` (or every
``tick_s / speed`` if that is longer), runs the ticks that are due by then (publishing
``sim/produced_field`` for each) and publishes ``/clock`` once, with the last tick's time. So
``/clock`` costs every sim-time node at most ``1 / wakeup_period_s`` callbacks per wall second
whatever the speed. A wakeup runs at most ``max_ticks_per_wakeup`` ticks; beyond that (an
overloaded machine) sim time slips: it runs slower than ``speed`` but stamps stay consistent.
Every stamp comes from the tick counter, never from the wall clock. Run the other nodes with
``use_sim_time:=true``; ``start_delay_s`` is in sim seconds.
"""

from __future__ import annotations

import sys
import time
from typing import Callable

from geometry_msgs.msg import Vector3Stamped
from magcal_msgs.msg import FieldCommand
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from std_srvs.srv import Trigger

from .coil_model import CoilErrors, CoilModel, ERROR_SCALAR_PARAMETERS, ERROR_VECTOR_PARAMETERS
from .field_sequence import field_sequence
from .coil_schedule import CoilSchedule, CommandEvent, Timing
from magcal_node.ros.node_support import declare_table, ParameterRow, run_node
from .messages import answer_trigger, field_command_msg, time_msg
from .pacing import TickPacing

_DEFAULTS = CoilErrors()


class HelmholtzCoil(TickPacing, Node):
    """The simulated three-axis Helmholtz coil (see the module docstring)."""

    def __init__(self) -> None:
        """Declare the parameters, build the schedule, create publishers, services, timer."""
        super().__init__('helmholtz_coil')
        self._declare_parameters()
        get = self.param
        self._frame_id = str(get('frame_id'))
        self._tick_s = float(get('tick_s'))
        self._speed = float(get('speed'))
        steps = int(get('steps'))
        rng_seed = int(get('rng_seed'))
        sequence = field_sequence(steps, float(get('field_T')), rng_seed,
                                  bool(get('include_axes_and_diagonals')))
        errors = CoilErrors.ideal() if get('ideal') else CoilErrors.from_parameters(
            {name: get(name) for name in ERROR_VECTOR_PARAMETERS + ERROR_SCALAR_PARAMETERS})
        timing = Timing.from_seconds(self._tick_s, float(get('settle_time_s')),
                                     float(get('dwell_time_s')), float(get('start_delay_s')))
        start_ns = int(round(float(get('start_time_s')) * 1e9))
        self._schedule = CoilSchedule(sequence, CoilModel(errors, self._tick_s, rng_seed),
                                      timing, start_ns=start_ns)

        command_qos = QoSProfile(depth=2 * steps + 16,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._command_pub = self.create_publisher(FieldCommand, 'field_command', command_qos)
        # A deep writer history, so a sample a starved driver missed can still be resent.
        self._field_pub = self.create_publisher(
            Vector3Stamped, 'sim/produced_field',
            QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE))
        self._clock_pub = self.create_publisher(ClockMsg, '/clock', 10)
        self.create_service(Trigger, '~/start', self._on_start)
        self.create_service(Trigger, '~/stop', self._on_stop)
        self.create_service(Trigger, '~/restart', self._on_restart)
        self.add_post_set_parameters_callback(self._on_parameters_set)

        self._run_wall = 0.0
        self._run_stamp_ns = 0
        self._slipped_ticks = 0
        self._start_pacing(get, Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'{steps} steps of {get("field_T") * 1e6:g} uT, {"ideal" if get("ideal") else "real"}'
            f' coil, tick {self._tick_s:g} s at {self._speed:g}x wall time')
        if get('autostart'):
            self._log_answer('autostart', *self._schedule.start(self._start_at_tick))

    # -- parameters ----------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        """Declare every parameter with its descriptor (SI units in the descriptions)."""
        d = _DEFAULTS
        self.param = declare_table(self, [
            ParameterRow('steps', 200,
                         'Number of field vectors in the sequence.', range=(1, 100000)),
            ParameterRow('field_T', 50e-6,
                         'Modulus of every commanded field vector [T].', range=(1e-9, 1e-2)),
            ParameterRow('rng_seed', 0,
                         'RNG seed of the sequence rotation and of the coil noise.'),
            ParameterRow('include_axes_and_diagonals', True,
                         'Put +-x, +-y, +-z and the 45 degree diagonals of each coordinate '
                         'plane in the sequence (they expose non-orthogonality most).'),
            ParameterRow('settle_time_s', 0.2,
                         'Time from a command change to settled=true [s, sim].',
                         range=(0.0, 3600.0)),
            ParameterRow('dwell_time_s', 0.5,
                         'Time the settled field is held [s, sim].', range=(1e-6, 3600.0)),
            ParameterRow('tick_s', 0.01,
                         'Sim time step: sim/produced_field is published every tick [s].',
                         range=(1e-5, 1.0)),
            ParameterRow('speed', 10.0,
                         'Sim seconds per wall second (may be changed at run time).',
                         range=(0.001, 1000.0), read_only=False),
            ParameterRow('wakeup_period_s', 0.005,
                         'Wall time between two wakeups of the tick timer, and so between two '
                         '/clock messages (at least tick_s / speed) [s, wall].',
                         range=(1e-4, 1.0)),
            ParameterRow('max_ticks_per_wakeup', 50,
                         'Most ticks one timer wakeup runs to catch up with wall time; beyond '
                         'that sim time slips behind speed.', range=(1, 100000)),
            ParameterRow('start_time_s', 0.0, 'Sim time of the first tick [s].', range=(0.0, 1e9)),
            ParameterRow('start_delay_s', 10.0,
                         'Sim seconds from start (autostart: from the first tick) to the first '
                         'step, so subscribers can connect [s, sim].', range=(0.0, 1e6)),
            ParameterRow('autostart', True, 'Start the sequence when the node starts.'),
            ParameterRow('start_at_s', 0.0,
                         'Sim time at which step 0 begins when the sequence is started, if that '
                         'is later than start_delay_s after the start; then the timeline, and '
                         'with seeded noise every reading, is the same whenever the start comes '
                         '(0: start_delay_s after the start) [s, sim].', range=(0.0, 1e9)),
            ParameterRow('speed_until_start', 0.0,
                         'Sim seconds per wall second while no sequence runs: until it is '
                         'started, then speed, and from idle_after_s after it completed until '
                         'the next start or restart. A slow pace gives the other nodes wall '
                         'time to come up before start_at_s, and costs little once the sequence '
                         'is done (0: speed).', range=(0.0, 1000.0)),
            ParameterRow('idle_after_s', 2.0,
                         'Sim time the coil keeps speed after the sequence completed, for the '
                         'last temperatures to pass its end, before speed_until_start [s, sim].',
                         range=(0.0, 3600.0)),
            ParameterRow('frame_id', 'coil', 'Frame of field_command and sim/produced_field.'),
            ParameterRow('ideal', False,
                         'Exact coil: no coil errors, residual field, noise or lag.'),
            ParameterRow('coil_constant_error_ppm', list(d.coil_constant_error_ppm),
                         'Coil constant error of the x, y, z axes [ppm].'),
            ParameterRow('coil_nonorthogonality_rad', list(d.coil_nonorthogonality_rad),
                         'Coil axis angles u1, u2, u3 of the seed eq. 6 [rad].'),
            ParameterRow('residual_field_T', list(d.residual_field_T),
                         'Residual Earth field after compensation, constant part, x y z [T].'),
            ParameterRow('residual_drift_amplitude_T', list(d.residual_drift_amplitude_T),
                         'Amplitude of the sinusoidal drift of the residual field, x y z [T].'),
            ParameterRow('residual_drift_period_s', d.residual_drift_period_s,
                         'Period of the residual field drift [s].', range=(1e-3, 1e9)),
            ParameterRow('residual_random_walk_T_per_sqrt_s', d.residual_random_walk_T_per_sqrt_s,
                         'Random walk of the residual field per axis [T/sqrt(s)].',
                         range=(0.0, 1e-3)),
            ParameterRow('field_noise_T', d.field_noise_T,
                         'White field noise, rms per axis per tick [T].', range=(0.0, 1e-3)),
            ParameterRow('coil_time_constant_s', d.time_constant_s,
                         'Time constant of the coil current loop [s] (0: instant).',
                         range=(0.0, 100.0)),
        ])

    def _on_parameters_set(self, parameters: list[Parameter]) -> None:
        """Apply a new ``speed`` (the only parameter that may change at run time)."""
        for parameter in parameters:
            if parameter.name == 'speed':
                self._speed = float(parameter.value)
                self._set_pacing(self._speed)
                self.get_logger().info(f'speed set to {self._speed:g}x wall time')

    # -- ticks ---------------------------------------------------------------------------

    def _on_timer(self) -> None:
        """Run the ticks due by wall time, publish their messages, then ``/clock`` once."""
        now = time.monotonic()
        todo = self._due()
        if todo <= 0:
            return
        stamp_ns = 0
        for _ in range(todo):
            tick = self._schedule.advance()
            self._ticks_done += 1
            stamp_ns = tick.stamp_ns
            for event in tick.events:
                self._publish_command(event, now)
            msg = Vector3Stamped()
            msg.header.stamp = time_msg(stamp_ns)
            msg.header.frame_id = self._frame_id
            msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in tick.produced_field_T)
            self._field_pub.publish(msg)
        self._clock_pub.publish(ClockMsg(clock=time_msg(stamp_ns)))
        self._pace_after_ticks()

    def _publish_command(self, event: CommandEvent, wall_now: float) -> None:
        """Publish one FieldCommand and log the sequence's milestones."""
        msg = field_command_msg(event, self._frame_id)
        self._command_pub.publish(msg)
        log = self.get_logger()
        if event.step_index == 0 and not event.settled:
            self._run_wall, self._run_stamp_ns = wall_now, event.stamp_ns
            self._slipped_ticks = 0
            log.info(f'sequence {event.sequence_id}: step 0 at sim time '
                     f'{event.stamp_ns * 1e-9:.3f} s')
        elif event.complete:
            self._sequence_completed()
            sim = (event.stamp_ns - self._run_stamp_ns) * 1e-9
            wall = max(wall_now - self._run_wall, 1e-9)
            log.info(f'sequence {event.sequence_id} complete: {event.step_count} steps, '
                     f'{sim:.2f} s sim in {wall:.2f} s wall ({sim / wall:.1f}x; '
                     f'{self._slipped_ticks} ticks slipped)')
        else:
            log.debug(f'step {event.step_index}/{event.step_count} '
                      f'{"settled" if event.settled else "commanded"}')

    # -- services ------------------------------------------------------------------------

    def _on_start(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """Begin the sequence (at start_at_s if that is later), or resume a stopped one."""
        return self._running_at_speed(self._answer(
            'start', lambda: self._schedule.start(self._start_at_tick), response))

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response
                 ) -> Trigger.Response:
        """Switch the coil off; start resumes the interrupted step."""
        return self._answer('stop', self._schedule.stop, response)

    def _on_restart(self, request: Trigger.Request, response: Trigger.Response
                    ) -> Trigger.Response:
        """Begin step 0 with a new sequence id."""
        return self._running_at_speed(self._answer('restart', self._schedule.restart, response))

    def _running_at_speed(self, response: Trigger.Response) -> Trigger.Response:
        """Leave speed_until_start's pace for speed once a request began the sequence."""
        if response.success:
            self._set_pacing(self._speed)
        return response

    def _answer(self, name: str, action: Callable[[], tuple[bool, str]],
                response: Trigger.Response) -> Trigger.Response:
        """Run a schedule request; never let it raise out of the service callback."""
        answer_trigger(name, action, response)
        self._log_answer(name, response.success, response.message)
        return response

    def _log_answer(self, name: str, success: bool, message: str) -> None:
        """Log the outcome of a request."""
        if success:
            self.get_logger().info(f'{name}: {message}')
        else:
            self.get_logger().warning(f'{name} refused: {message}')


def main(args: list[str] | None = None) -> int:
    """Run the node until shutdown; return a process exit code."""
    return run_node(HelmholtzCoil, 'helmholtz_coil', args)


if __name__ == '__main__':
    sys.exit(main())
