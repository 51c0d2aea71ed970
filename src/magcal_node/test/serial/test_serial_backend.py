"""The serial backend: line parser, backoff, port reader on a pty, and the driver node on one.

No hardware: a pseudo-terminal pair stands for the sensor, and a symlink in ``tmp_path``
for the stable device path (like a udev name) that is pointed at a new pty to "replug" it.
"""

from __future__ import annotations

import os
import pathlib
import queue
import time
import tty

from magcal_node.calibration.errors import InputDataError
from magcal_node.serial.port import SerialLineReader
from magcal_node.serial.protocol import (ExponentialBackoff, LineFormat, LineFormatError,
                                         LineParseError)
import numpy as np
from numpy.testing import assert_allclose
import pytest


# -- line parser ---------------------------------------------------------------------------


def test_default_format_reads_nanotesla_csv():
    reading = LineFormat().parse('12034.5,-3302.25,45011.0\r\n')
    assert_allclose(reading.field_T, [12034.5e-9, -3302.25e-9, 45011.0e-9], rtol=1e-15)
    assert reading.temperature_sensor_C is None and reading.temperature_electronics_C is None


def test_fields_with_temperatures_and_skipped_columns_in_any_order():
    fmt = LineFormat(fields=('skip', 'bz', 'temp_electronics', 'bx', 'by', 'temp_sensor'),
                     separator='whitespace', units='uT')
    reading = fmt.parse('  1733 \t 45.5  31.25 12.0   -3.5\t20.5 ')
    assert_allclose(reading.field_T, [12.0e-6, -3.5e-6, 45.5e-6], rtol=1e-15)
    assert (reading.temperature_sensor_C, reading.temperature_electronics_C) == (20.5, 31.25)


@pytest.mark.parametrize('units, scale', [('T', 1.0), ('mT', 1e-3), ('uT', 1e-6),
                                          ('nT', 1e-9), ('G', 1e-4), ('mG', 1e-7)])
def test_units_convert_to_tesla(units, scale):
    reading = LineFormat(separator=';', units=units).parse('1.5;-2;0.25')
    assert_allclose(reading.field_T, np.array([1.5, -2.0, 0.25]) * scale, rtol=1e-15)


def test_counts_use_counts_per_tesla():
    reading = LineFormat(units='counts', counts_per_tesla=1e8).parse('5000,-2500,100')
    assert_allclose(reading.field_T, [5e-5, -2.5e-5, 1e-6], rtol=1e-15)


@pytest.mark.parametrize('line, fragment', [
    ('hello', 'expected 3 values, got 1'),
    ('1.0,2.0', 'expected 3 values, got 2'),
    ('1.0,2.0,3.0,4.0', 'expected 3 values, got 4'),
    ('1.0,,3.0', 'by is not a number'),
    ('1.0,2.0,3.0x', 'bz is not a number'),
    ('nan,2.0,3.0', 'bx is not finite'),
    ('1.0,inf,3.0', 'by is not finite'),
    ('\x00\x17\xff,\x01,\x02', 'bx is not a number'),
])
def test_garbage_and_partial_lines_raise(line, fragment):
    with pytest.raises(LineParseError, match=None) as info:
        LineFormat().parse(line)
    assert fragment in str(info.value)
    assert isinstance(info.value, InputDataError)


def test_blank_lines_are_not_readings():
    assert LineFormat().parse('') is None
    assert LineFormat().parse(' \r') is None


@pytest.mark.parametrize('kwargs, fragment', [
    ({'fields': ('bx', 'by', 'bq')}, "unknown serial field 'bq'"),
    ({'fields': ('bx', 'by')}, 'bz exactly once'),
    ({'fields': ('bx', 'bx', 'by', 'bz')}, 'bx exactly once'),
    ({'fields': ('bx', 'by', 'bz', 'temp_sensor', 'temp_sensor')}, 'more than once'),
    ({'separator': ''}, 'must not be empty'),
    ({'units': 'furlong'}, "unknown unit 'furlong'"),
    ({'units': 'counts'}, 'counts_per_tesla'),
])
def test_bad_line_formats_raise(kwargs, fragment):
    with pytest.raises(LineFormatError) as info:
        LineFormat(**kwargs)
    assert fragment in str(info.value)


def test_backoff_doubles_up_to_its_cap_and_resets():
    backoff = ExponentialBackoff(0.1, 1.0)
    assert_allclose([backoff.next_delay() for _ in range(6)], [0.1, 0.2, 0.4, 0.8, 1.0, 1.0])
    backoff.reset()
    assert backoff.next_delay() == 0.1
    with pytest.raises(ValueError):
        ExponentialBackoff(2.0, 1.0)


# -- port reader on a pty ------------------------------------------------------------------

class FakeSensor:
    """A pty pair whose slave is reached through a stable symlink; ``replug`` makes a new one."""

    def __init__(self, link: pathlib.Path) -> None:
        self.link = link
        self.master = -1
        self.slave = -1
        self.plug()

    def plug(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tmp = self.link.with_suffix('.new')
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.ttyname(self.slave))
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        os.close(self.master)
        os.close(self.slave)
        self.link.unlink()

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def _next(q: queue.Queue, timeout_s: float = 10.0):
    return q.get(timeout=timeout_s)


def _until_event(q: queue.Queue, kind: str, timeout_s: float = 10.0) -> list:
    seen = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        item = q.get(timeout=max(0.01, deadline - time.monotonic()))
        seen.append(item)
        if item[0] == kind:
            return seen
    raise AssertionError(f'no {kind} event; saw {seen}')


def test_reader_joins_split_lines_and_survives_a_replug(tmp_path):
    sensor = FakeSensor(tmp_path / 'magnetometer')
    q: queue.Queue = queue.Queue()
    reader = SerialLineReader(str(sensor.link), 115200, lambda line: q.put(('line', line)),
                              lambda kind, detail: q.put((kind, detail)),
                              ExponentialBackoff(0.02, 0.1), timeout_s=0.02)
    reader.start()
    try:
        _until_event(q, 'opened')
        sensor.write(b'1,2,3\r\n4,5')
        assert _next(q) == ('line', b'1,2,3')
        sensor.write(b',6\n\n7,8,9\n')
        assert [_next(q) for _ in range(3)] == [('line', b'4,5,6'), ('line', b''),
                                                ('line', b'7,8,9')]
        sensor.write(b'10,11')  # cut short by the unplug
        time.sleep(0.1)  # let the reader take the partial bytes before the port goes
        sensor.unplug()
        events = _until_event(q, 'lost')
        assert ('dropped_partial', repr(b'10,11')) in events
        sensor.plug()
        _until_event(q, 'opened')
        sensor.write(b'12,13,14\n')
        assert _next(q) == ('line', b'12,13,14')
    finally:
        reader.stop()
        sensor.close()
    assert not reader.running


def test_reader_retries_a_missing_port_with_backoff(tmp_path):
    q: queue.Queue = queue.Queue()
    link = tmp_path / 'absent'
    reader = SerialLineReader(str(link), 9600, lambda line: q.put(('line', line)),
                              lambda kind, detail: q.put((kind, detail)),
                              ExponentialBackoff(0.01, 0.04), timeout_s=0.02)
    reader.start()
    try:
        failures = [_next(q) for _ in range(4)]
        assert [kind for kind, _ in failures] == ['open_failed'] * 4
        assert [detail.rsplit(' in ', 1)[1] for _, detail in failures] == [
            '0.01 s', '0.02 s', '0.04 s', '0.04 s']
        sensor = FakeSensor(link)
        _until_event(q, 'opened')
        sensor.close()
    finally:
        reader.stop()


# -- the driver node on a pty --------------------------------------------------------------

@pytest.mark.ros
def test_driver_parses_a_noisy_stream_and_resumes_after_a_replug(tmp_path, harness_factory):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import MagneticField, Temperature

    sensor = FakeSensor(tmp_path / 'magnetometer')
    driver = harness_factory({
        'backend': 'serial', 'port': str(sensor.link), 'baud': 57600,
        'fields': '[skip, bx, by, bz, temp_sensor]', 'units': 'nT', 'reliable': 'true',
        'frame_id': 'fluxgate', 'measurement_noise_T': '2.0e-10', 'temperature_noise_C': '0.1',
        'diagnostics_period_s': '0.1', 'reconnect_initial_s': '0.05', 'reconnect_max_s': '0.2'})
    fields: list[MagneticField] = []
    temps: list[Temperature] = []
    status: list[dict] = []
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node = driver.node
    node.create_subscription(MagneticField, 'magnetic_field', fields.append, reliable)
    node.create_subscription(Temperature, 'temperature/sensor', temps.append, reliable)
    node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: status.append({kv.key: kv.value for kv in m.status[0].values}), 10)

    def diag(key: str, value: str):
        return lambda: bool(status) and status[-1].get(key) == value

    try:
        assert driver.spin_until(diag('port_open', 'true')), driver.output()
        assert driver.spin_until(lambda: node.count_publishers('magnetic_field') == 1)
        good = [(1, 12034.5, -3302.25, 45011.0, 21.5), (2, -1.0e4, 2.5e4, 3.75e4, 21.25),
                (3, 0.0, -0.5, 1e-3, 21.0)]
        stream = (b'\x00\xff\xfegarbage on power-up\n'
                  b'1,12034.5,-3302.25,45011.0,21.5\r\n'
                  b'2,-1.0e4,2.5e4,3.75e4\n'           # partial: temp missing
                  b'#,1,2,3,four\n'                     # not a number
                  b'\n'                                 # blank: ignored, not bad
                  b'2,-1.0e4,2.5e4,3.75e4,21.25\n'
                  b'3,0.0,-0.5,1e-3,21.0,99\n'          # one value too many
                  b'3,0.0,-0.5,1e-3,21.0\n')
        sensor.write(stream[:40])
        time.sleep(0.05)  # a line split across two reads
        sensor.write(stream[40:])
        assert driver.spin_until(lambda: len(fields) >= 3 and len(temps) >= 3), driver.output()
        assert driver.spin_until(diag('lines_rejected', '4')), status[-1:]
        assert status[-1]['lines_blank'] == '1'
        raw = np.array([[f.magnetic_field.x, f.magnetic_field.y, f.magnetic_field.z]
                        for f in fields])
        assert_allclose(raw, np.array([g[1:4] for g in good]) * 1e-9, rtol=1e-15, atol=0)
        assert [t.temperature for t in temps] == [g[4] for g in good]
        assert_allclose(np.array(fields[0].magnetic_field_covariance).reshape(3, 3),
                        np.eye(3) * 4e-20, rtol=1e-12)
        assert temps[0].variance == pytest.approx(0.01)
        assert {f.header.frame_id for f in fields} == {'fluxgate'}
        stamps = [f.header.stamp.sec * 10**9 + f.header.stamp.nanosec for f in fields]
        assert stamps[0] > 0 and stamps == sorted(stamps)

        sensor.unplug()
        assert driver.spin_until(diag('port_losses', '1')), status[-1:]
        assert driver.process.poll() is None
        sensor.plug()
        assert driver.spin_until(diag('port_opens', '2')), status[-1:]
        sensor.write(b'4,1.0,2.0,3.0,22.0\n5,4.0,5.0,6.0,22.5\n')
        assert driver.spin_until(lambda: len(fields) >= 5), driver.output()
        raw = [[f.magnetic_field.x, f.magnetic_field.y, f.magnetic_field.z] for f in fields[3:]]
        assert_allclose(raw, [[1e-9, 2e-9, 3e-9], [4e-9, 5e-9, 6e-9]], rtol=1e-15)
        assert status[-1]['port_open'] == 'true'
        assert driver.stop() == 0
        log = driver.output()
        assert 'skipped a bad line' in log and 'port lost' in log
    finally:
        sensor.close()


@pytest.mark.ros
def test_driver_refuses_a_bad_line_format(tmp_path, harness_factory):
    driver = harness_factory({'backend': 'serial', 'port': str(tmp_path / 'tty'),
                              'fields': '[bx, by]'})
    assert driver.process.wait(timeout=30) == 1
    assert 'bz exactly once' in driver.output()


def test_a_port_that_sends_only_garbage_is_an_error_within_two_seconds(tmp_path,
                                                                       harness_factory):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    sensor = FakeSensor(tmp_path / 'magnetometer')
    driver = harness_factory({'backend': 'serial', 'port': str(sensor.link)},
                             ros_args=('-r', '__ns:=/rig1'))
    status: list = []
    driver.node.create_subscription(DiagnosticArray, '/diagnostics',
                                    lambda m: status.extend(m.status), 10)
    try:
        assert driver.spin_until(lambda: any(s.level == DiagnosticStatus.WARN
                                             and 'no lines yet' in s.message
                                             for s in status)), driver.output()
        assert status[-1].name == '/rig1/magnetometer_driver'
        start = time.monotonic()
        errors: list = []

        def garbage_until_error() -> bool:
            sensor.write(b'\x00\xfe#?! no numbers here\r\n')
            errors.extend(s for s in status if s.level == DiagnosticStatus.ERROR)
            return bool(errors)

        assert driver.spin_until(garbage_until_error, timeout_s=10.0), status[-3:]
        assert time.monotonic() - start < 2.0, time.monotonic() - start
        values = {kv.key: kv.value for kv in errors[0].values}
        assert 'lines rejected in the last period' in errors[0].message
        assert float(values['rejected_fraction_in_period']) == 1.0
        assert values['port_open'] == 'true'
    finally:
        sensor.close()
