"""The rotating_platform node in its own process: contract of its topics on a short run."""

from __future__ import annotations

from geometry_msgs.msg import Vector3Stamped
from magcal_msgs.msg import FieldCommand
import numpy as np
from numpy.testing import assert_allclose
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import Temperature
from std_srvs.srv import Trigger

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: 12 attitudes at 2 plateaus, 0.3 s steps: 2 x (1 + 12 x 0.3) s = 9.2 s of sim at 5x.
SHORT = {'attitudes': 12, 'chamber_sensor_C': [10.0, 40.0],
         'chamber_electronics_C': [30.0, 15.0], 'plateau_settle_s': 1.0,
         'settle_time_s': 0.1, 'dwell_time_s': 0.2, 'start_delay_s': 0.5, 'align_s': 1.0,
         'speed': 5.0, 'date': '2026-12-14', 'diurnal_period_s': 100.0}


def _ns(stamp) -> int:
    return Time.from_msg(stamp).nanoseconds


@pytest.mark.ros
def test_platform_announces_attitudes_publishes_program_and_site_field(ros):
    commands: list[FieldCommand] = []
    chamber: list[Temperature] = []
    produced: dict[int, np.ndarray] = {}
    site: dict[int, np.ndarray] = {}
    node = ros.node
    node.create_subscription(FieldCommand, 'field_command', commands.append, LATCHED)
    node.create_subscription(Temperature, 'sim/chamber_temperature', chamber.append, LATCHED)

    def keep(into):
        return lambda m: into.__setitem__(_ns(m.header.stamp),
                                          np.array([m.vector.x, m.vector.y, m.vector.z]))
    node.create_subscription(Vector3Stamped, 'sim/produced_field', keep(produced), RELIABLE)
    node.create_subscription(Vector3Stamped, 'sim/site_field', keep(site), RELIABLE)
    platform = ros.launch('helmholtz_sim.rotating_platform', SHORT)
    assert ros.spin_until(lambda: produced and site), ros.output(platform)
    assert not commands and not chamber
    assert ros.call(Trigger, '/rotating_platform/start').success
    assert not ros.call(Trigger, '/rotating_platform/start').success
    assert ros.spin_until(lambda: any(c.step_index == c.step_count for c in commands),
                          timeout_s=60.0), ros.output(platform)
    end_ns = _ns(commands[-1].header.stamp)
    assert ros.spin_until(lambda: max(produced) >= end_ns and max(site) >= end_ns)

    got = [(c.step_index, c.settled) for c in commands]
    assert got == [(k, s) for k in range(24) for s in (False, True)] + [(24, False)]
    stamps = [_ns(c.header.stamp) for c in commands]
    assert stamps[0] % 1_000_000_000 == 0                 # aligned to a whole second
    assert stamps[1] - stamps[0] == 1_100_000_000         # plateau settle + step settle
    assert stamps[3] - stamps[2] == 100_000_000
    assert stamps[24] - stamps[23] == 200_000_000          # plateau 1 turns after a dwell
    assert stamps[25] - stamps[24] == 1_100_000_000
    program = [(_ns(m.header.stamp), m.header.frame_id, m.temperature) for m in chamber]
    assert program == [(stamps[0], 'sensor', 10.0), (stamps[0], 'electronics', 30.0),
                       (stamps[24], 'sensor', 40.0), (stamps[24], 'electronics', 15.0)]
    # the site field every 0.25 s; turning the platform keeps its modulus at the sensor
    assert all(t % 250_000_000 == 0 for t in site)
    common = sorted(set(site) & set(produced))
    assert len(common) > 30
    assert_allclose([np.linalg.norm(produced[t]) for t in common],
                    [np.linalg.norm(site[t]) for t in common], rtol=1e-12)
    assert 40e-6 < np.linalg.norm(site[common[0]]) < 60e-6
    # announcements carry the attitude's field; the directions differ step to step
    fields = np.array([[c.field.x, c.field.y, c.field.z] for c in commands[1:24:2]])
    assert_allclose(np.linalg.norm(fields, axis=1), np.linalg.norm(site[common[0]]),
                    rtol=1e-4)  # the 100 s diurnal variation moves it
    assert np.min(np.linalg.norm(np.diff(fields, axis=0), axis=1)) > 1e-6
    out = ros.output(platform)
    assert 'IGRF-14 |B|' in out and 'sequence 1 complete: 24 steps' in out


def test_config_files_spell_out_every_default():
    import pathlib

    from helmholtz_sim.rotating_platform import PARAMETERS
    import yaml

    config = pathlib.Path(__file__).resolve().parents[1] / 'config'
    values = yaml.safe_load((config / 'rotating_platform.yaml').read_text())
    params = values['/**/rotating_platform']['ros__parameters']
    assert params == {row.name: row.default for row in PARAMETERS}
    reference = yaml.safe_load((config / 'scalar_reference.yaml').read_text())
    assert set(reference['/**/scalar_reference']['ros__parameters']) == {
        'use_sim_time', 'rate_hz', 'noise_T', 'offset_T', 'rng_seed', 'frame_id'}
