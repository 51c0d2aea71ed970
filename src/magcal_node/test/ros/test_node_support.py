"""ros.node_support.declare_table: every row of a table becomes a parameter with its descriptor."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.ros


def table():
    """Return the rows every test declares (rclpy loads only when a test runs)."""
    from magcal_node.ros.node_support import ParameterRow

    return (
        ParameterRow('rate_hz', 100.0, 'Samples per second [Hz].', range=(0.001, 1000.0)),
        ParameterRow('baud', 115200, 'Baud rate [1/s].', range=(50, 4000000)),
        ParameterRow('backend', 'sim', 'Where readings come from.', range='sim | serial'),
        ParameterRow('speed', 10.0, 'Sim seconds per wall second.', range=(0.001, 1000.0),
                     read_only=False),
        ParameterRow('fields', ['bx', 'by', 'bz'], 'Meaning of each value of a line.'),
    )


@pytest.fixture
def node(run_domain):
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=run_domain)
    made = rclpy.create_node('declare_table_test', context=context)
    yield made
    made.destroy_node()
    rclpy.shutdown(context=context)


def test_every_row_gets_its_default_description_range_and_read_only_flag(node):
    from magcal_node.ros.node_support import declare_table

    TABLE = table()
    get = declare_table(node, TABLE)
    names = [row.name for row in TABLE]
    rate, baud, backend, speed, fields = node.describe_parameters(names)
    assert [get(name) for name in names] == [row.default for row in TABLE]
    assert [d.description for d in (rate, baud, backend, speed, fields)] == [
        row.description for row in TABLE]
    assert [(r.from_value, r.to_value) for r in rate.floating_point_range] == [(0.001, 1000.0)]
    assert not rate.integer_range
    assert [(r.from_value, r.to_value, r.step) for r in baud.integer_range] == [
        (50, 4000000, 1)]
    assert not baud.floating_point_range
    assert backend.additional_constraints == 'sim | serial'
    assert not backend.floating_point_range and not backend.integer_range
    assert [d.read_only for d in (rate, baud, backend, speed, fields)] == [
        True, True, True, False, True]


def test_a_read_only_parameter_refuses_a_change_and_a_writable_one_takes_it(node):
    from rclpy.parameter import Parameter

    from magcal_node.ros.node_support import declare_table

    get = declare_table(node, table())
    refused, taken = node.set_parameters([Parameter('rate_hz', value=5.0),
                                          Parameter('speed', value=2.0)])
    assert not refused.successful and taken.successful
    assert get('rate_hz') == 100.0 and get('speed') == 2.0


def test_a_stop_signal_while_a_node_is_built_is_held_then_reported():
    import os
    import signal

    from rclpy.signals import (get_current_signal_handlers_options, SignalHandlerOptions,
                               uninstall_signal_handlers)

    from magcal_node.ros.node_support import HeldSignals

    before = signal.getsignal(signal.SIGTERM)
    held = HeldSignals()
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(100):   # the handler runs between two bytecodes of this thread
            if held.signals:
                break
        assert held.signals == [signal.SIGTERM]
    finally:
        came = held.release()
        options = get_current_signal_handlers_options()
        uninstall_signal_handlers()
    assert came
    assert options == SignalHandlerOptions.ALL
    assert signal.getsignal(signal.SIGTERM) == before
