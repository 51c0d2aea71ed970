"""The test harnesses' ROS domains (test/ros_domains.py): locked, and checked free."""

from __future__ import annotations

import fcntl
import sys

import pytest

#: Every test here probes the graph with the session's check (an rclpy node per probe).
pytestmark = pytest.mark.ros

ros_domains = sys.modules['magcal_test_ros_domains']  # loaded by the workspace's conftest.py


def test_domains_held_at_once_are_distinct_and_free_again_after_release(run_domain):
    first, second = ros_domains.reserve(), ros_domains.reserve()
    try:
        assert len({run_domain, first.domain, second.domain}) == 3
        assert all(d in ros_domains.DOMAINS for d in (first.domain, second.domain))
        # Another process (another open file) cannot lock a held domain.
        with open(ros_domains.LOCK_DIR / f'{first.domain}.lock', 'a') as other:
            with pytest.raises(BlockingIOError):
                fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
    finally:
        first.release()
        second.release()
    with open(ros_domains.LOCK_DIR / f'{first.domain}.lock', 'a') as other:
        fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)


def test_a_domain_with_a_node_on_it_is_not_handed_out(monkeypatch):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    reservation = ros_domains.reserve()
    domain = reservation.domain
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node('someone_elses_node', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        # Unlocked, but a node runs there: the session's check refuses it.
        reservation.release()
        monkeypatch.setattr(ros_domains, 'DOMAINS', range(domain, domain + 1))
        with pytest.raises(ros_domains.NoFreeDomainError, match='someone_elses_node'):
            ros_domains.reserve()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
