r"""A serial port read line by line in a background thread, reopened when it goes away.

No ROS here: the driver node gives callbacks. The thread owns the port:

- it opens ``port`` (a device or a stable symlink to one) with pyserial; when that fails it
  waits :class:`~magcal_node.serial.protocol.ExponentialBackoff` delays (doubling, capped) and
  tries again, for ever, until :meth:`SerialLineReader.stop`;
- it reads whatever bytes have arrived (``timeout`` bounds each wait, so a stop is seen
  within it), splits them on ``\n`` and hands every complete line to ``on_line`` as bytes
  without its line end; a line longer than ``max_line_bytes`` is dropped;
- when the port fails (unplugged, pty closed: pyserial raises), the bytes of an unfinished
  line are dropped and the port is reopened as above.

Every state change goes to ``on_event(kind, detail)`` with ``kind`` one of ``'opened'``,
``'open_failed'``, ``'lost'``, ``'dropped_partial'`` (an unfinished line was lost with the
port) and ``'dropped_overlong'``. Both callbacks run on the reader thread: keep them short
and thread-safe (the driver puts into a queue and wakes its executor).
"""

from __future__ import annotations

import threading
from typing import Callable

import serial

from .protocol import ExponentialBackoff

LineCallback = Callable[[bytes], None]
EventCallback = Callable[[str, str], None]


class SerialLineReader:
    """Read lines from a serial port on a thread of its own (see the module docstring)."""

    def __init__(self, port: str, baud: int, on_line: LineCallback, on_event: EventCallback,
                 backoff: ExponentialBackoff | None = None, timeout_s: float = 0.1,
                 max_line_bytes: int = 4096) -> None:
        """Prepare to read ``port`` at ``baud``; nothing is opened before :meth:`start`."""
        self.port = port
        self.baud = int(baud)
        self._on_line = on_line
        self._on_event = on_event
        self._backoff = backoff or ExponentialBackoff()
        self._timeout_s = float(timeout_s)
        self._max_line_bytes = int(max_line_bytes)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f'serial {port}', daemon=True)

    def start(self) -> None:
        """Start the reader thread."""
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Ask the thread to stop and wait for it (at most ``timeout_s`` [s])."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        """Return whether the reader thread is alive."""
        return self._thread.is_alive()

    def _run(self) -> None:
        """Open, read until the port fails, back off, reopen: until stopped."""
        while not self._stop.is_set():
            try:
                port = serial.Serial(self.port, self.baud, timeout=self._timeout_s)
            except (serial.SerialException, OSError, ValueError) as err:
                delay = self._backoff.next_delay()
                self._on_event('open_failed', f'{err}; next attempt in {delay:g} s')
                self._stop.wait(delay)
                continue
            self._backoff.reset()
            self._on_event('opened', f'{self.port} at {self.baud} baud')
            try:
                self._read(port)
            except (serial.SerialException, OSError) as err:
                self._on_event('lost', str(err))
                self._stop.wait(self._backoff.next_delay())
            finally:
                port.close()

    def _read(self, port: serial.Serial) -> None:
        """Pass complete lines on until stopped; raise when the port fails."""
        pending = bytearray()
        try:
            while not self._stop.is_set():
                chunk = port.read(max(1, port.in_waiting))
                if not chunk:
                    continue
                pending += chunk
                *lines, rest = pending.split(b'\n')
                pending = bytearray(rest)
                for line in lines:
                    self._on_line(bytes(line.rstrip(b'\r')))
                if len(pending) > self._max_line_bytes:
                    self._on_event('dropped_overlong',
                                   f'{len(pending)} bytes without a line end')
                    pending.clear()
        except (serial.SerialException, OSError):
            if pending.strip():
                self._on_event('dropped_partial', repr(bytes(pending[:60])))
            raise
