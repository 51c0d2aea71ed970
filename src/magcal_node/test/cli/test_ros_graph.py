"""The CLI's ROS graph helpers: signals are raised at safe points, never inside rclpy."""

from __future__ import annotations

import os
import signal

import pytest

from magcal_node.cli.ros_graph import deferred_interrupts, raise_pending_interrupt


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_is_raised_at_the_next_safe_point_not_where_it_lands(sig):
    reached = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupts():
            os.kill(os.getpid(), sig)
            # The handler ran (CPython runs it before the next bytecode) and raised nothing.
            reached.append('after the signal')
            raise_pending_interrupt()
            reached.append('after the safe point')
    assert reached == ['after the signal']


def test_a_signal_no_safe_point_took_is_raised_on_leaving_and_the_handlers_come_back():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupts():
            os.kill(os.getpid(), signal.SIGINT)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    # nothing is left pending for a later context
    with deferred_interrupts():
        raise_pending_interrupt()
