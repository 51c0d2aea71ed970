"""The scalar reference: its pure model, and the node in its own process on a site field."""

from __future__ import annotations

from geometry_msgs.msg import Vector3Stamped
from helmholtz_sim.scalar_reference import ScalarReferenceModel
from magcal_msgs.msg import ScalarField
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time


def test_model_reads_the_modulus_with_the_stated_noise_and_offset():
    field = np.array([17e-6, 1.6e-6, 47.8e-6])
    exact = ScalarReferenceModel(noise_T=0.0, offset_T=2e-9)
    assert exact.read(field, 0.0) == pytest.approx(np.linalg.norm(field) + 2e-9, abs=1e-18)
    model = ScalarReferenceModel(noise_T=0.1e-9, rng_seed=4)
    times = 0.25 * np.arange(4000)
    readings = np.array([model.read(field, t) for t in times]) - np.linalg.norm(field)
    assert abs(readings.mean()) < 1e-11
    assert readings.std() == pytest.approx(0.1e-9, rel=0.05)
    assert model.variance_T2 == pytest.approx(1e-20)
    # The noise is a function of the rng_seed and the time, not of what was read before.
    again = ScalarReferenceModel(noise_T=0.1e-9, rng_seed=4)
    assert again.read(field, times[9]) - np.linalg.norm(field) == readings[9]
    other = ScalarReferenceModel(noise_T=0.1e-9, rng_seed=5)
    assert other.read(field, times[9]) - np.linalg.norm(field) != readings[9]
    with pytest.raises(ValueError):
        ScalarReferenceModel(noise_T=-1.0)
    with pytest.raises(ValueError):
        ScalarReferenceModel(rng_seed=-1)


@pytest.mark.ros
def test_node_samples_the_site_field_on_its_sim_time_grid(ros):
    got: list[ScalarField] = []
    latched = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    ros.node.create_subscription(ScalarField, 'scalar_field', got.append, latched)
    pub = ros.node.create_publisher(Vector3Stamped, 'sim/site_field',
                                    QoSProfile(depth=1000,
                                               reliability=ReliabilityPolicy.RELIABLE))
    process = ros.launch('helmholtz_sim.scalar_reference',
                         {'rate_hz': 4.0, 'noise_T': 0.0, 'offset_T': 1e-9,
                          'frame_id': 'ovh'})
    assert ros.spin_until(lambda: pub.get_subscription_count() == 1), ros.output(process)
    for k in range(21):  # 0 .. 1 s of sim time every 50 ms, a field growing with time
        msg = Vector3Stamped()
        msg.header.stamp = Time(nanoseconds=k * 50_000_000).to_msg()
        msg.vector.x, msg.vector.z = 30e-6, 40e-6 + k * 1e-9
        pub.publish(msg)
    assert ros.spin_until(lambda: len(got) >= 5), ros.output(process)
    stamps = [Time.from_msg(m.header.stamp).nanoseconds for m in got]
    assert stamps == [0, 250_000_000, 500_000_000, 750_000_000, 1_000_000_000]
    for m, k in zip(got, (0, 5, 10, 15, 20)):
        assert m.field == pytest.approx(np.hypot(30e-6, 40e-6 + k * 1e-9) + 1e-9, abs=1e-17)
        assert m.variance == 0.0 and m.header.frame_id == 'ovh'
