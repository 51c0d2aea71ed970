"""ROS 2 node ``scalar_reference``: a simulated absolute scalar magnetometer (Overhauser class).

It stands at the site next to the platform and measures the modulus of the site's field,
which turning the platform does not change. Input ``sim/site_field``
(geometry_msgs/Vector3Stamped, reliable, depth 1000, from ``rotating_platform``): the true
field at the site [T]. It is sampled on the sim-time grid ``k / rate_hz`` (each sample holds
the latest site field stamped at or before it, :class:`~magcal_node.sensor.model.SampleGrid`;
over lost input no sample), read through :class:`ScalarReferenceModel` and published.

Output ``scalar_field`` (magcal_msgs/ScalarField, reliable, transient local, depth 10000, as
the calibration node subscribes): ``field`` [T], ``variance`` = ``noise_T**2`` [T^2],
stamped with the grid's sim time, frame_id ``frame_id``. Run with ``use_sim_time:=true``.

Parameters: ``rate_hz`` (default 4 Hz of sim time: an Overhauser's 1-5 Hz), ``noise_T``
(default 0.1 nT rms: an Overhauser's 0.01-0.1 nT sensitivity at that rate, with margin),
``offset_T`` (the reading's absolute error, e.g. the field difference between the two
sensors' places; default 0), ``rng_seed``, ``frame_id``.
"""

from __future__ import annotations

import sys

from geometry_msgs.msg import Vector3Stamped
from magcal_msgs.msg import ScalarField
import numpy as np
from numpy.typing import ArrayLike
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time

from magcal_node.sensor.model import noise_generator, SampleGrid, SCALAR_REFERENCE_NOISE
from magcal_node.ros.node_support import declare_table, ParameterRow, run_node


class ScalarReferenceModel:
    """``F = |B| + offset + n``, ``n ~ N(0, noise^2)``.

    The noise of a reading is the draw of ``rng_seed`` for its sim time: the same whenever that
    time is read, whatever was read before (as the simulated magnetometer's,
    :class:`~magcal_node.sensor.model.SensorModel`), so a session is reproducible.
    """

    def __init__(self, noise_T: float = 0.1e-9, offset_T: float = 0.0, rng_seed: int = 0) -> None:
        """Set the noise [T rms], the absolute offset [T] and the rng_seed."""
        if not noise_T >= 0.0:
            raise ValueError(f'noise_T must not be negative, not {noise_T}')
        self.noise_T = float(noise_T)
        self.offset_T = float(offset_T)
        if rng_seed < 0:
            raise ValueError(f'rng_seed must not be negative, not {rng_seed}')
        self.rng_seed = int(rng_seed)

    @property
    def variance_T2(self) -> float:
        """Return the variance of a reading [T^2]."""
        return self.noise_T ** 2

    def read(self, field_T: ArrayLike, t_s: float) -> float:
        """Return the reading [T] of the modulus of ``field_T`` [T] at sim time ``t_s`` [s]."""
        modulus = float(np.linalg.norm(np.asarray(field_T, dtype=float)))
        noise = 0.0
        if self.noise_T > 0.0:
            rng = noise_generator(self.rng_seed, SCALAR_REFERENCE_NOISE, t_s)
            noise = float(rng.normal(0.0, self.noise_T))
        return modulus + self.offset_T + noise


class ScalarReference(Node):
    """The scalar reference node (see the module docstring)."""

    def __init__(self) -> None:
        """Declare the parameters, subscribe to the site field, publish the readings."""
        super().__init__('scalar_reference')

        get = declare_table(self, [
            ParameterRow('rate_hz', 4.0,
                         'Readings per second of sim time [Hz].', range=(0.001, 1000.0)),
            ParameterRow('noise_T', 0.1e-9,
                         'White noise of a reading, rms [T].', range=(0.0, 1e-6)),
            ParameterRow('offset_T', 0.0,
                         'Absolute error of the readings [T].', range=(-1e-5, 1e-5)),
            ParameterRow('rng_seed', 0, 'RNG seed of the reading noise.'),
            ParameterRow('frame_id', 'overhauser', 'frame_id of the readings.'),
        ])
        self._model = ScalarReferenceModel(float(get('noise_T')), float(get('offset_T')),
                                           int(get('rng_seed')))
        self._frame_id = str(get('frame_id'))
        self._grid = SampleGrid(int(round(1e9 / float(get('rate_hz')))))
        self._pub = self.create_publisher(
            ScalarField, 'scalar_field',
            QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.create_subscription(Vector3Stamped, 'sim/site_field', self._on_field,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.readings = 0
        self.get_logger().info(
            f'scalar reference: {get("rate_hz"):g} Hz of sim time, noise '
            f'{self._model.noise_T * 1e9:g} nT rms')

    def _on_field(self, msg: Vector3Stamped) -> None:
        """Publish the readings whose grid times this site field completes."""
        stamp_ns = Time.from_msg(msg.header.stamp).nanoseconds
        field = (msg.vector.x, msg.vector.y, msg.vector.z)
        for grid_ns, held in self._grid.push(stamp_ns, field):
            out = ScalarField()
            out.header.stamp = Time(nanoseconds=grid_ns).to_msg()
            out.header.frame_id = self._frame_id
            out.field = self._model.read(held, grid_ns * 1e-9)
            out.variance = self._model.variance_T2
            self._pub.publish(out)
            self.readings += 1


def main(args: list[str] | None = None) -> int:
    """Run the node until shutdown; return a process exit code."""
    return run_node(ScalarReference, 'scalar_reference', args)


if __name__ == '__main__':
    sys.exit(main())
