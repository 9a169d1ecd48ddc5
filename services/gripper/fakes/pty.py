"""Pseudo-terminal plumbing for serial device fakes.

:class:`PtyDevice` owns a pty pair: the driver opens ``slave_path`` with pyserial
exactly as it would open ``/dev/ttyUSB0``; a thread reads the master side and calls
``on_bytes`` (the device's firmware), which writes replies back with ``write``.
:class:`PtyBridge` joins two ptys like a null-modem cable (for a fake that itself
opens a serial port, e.g. a pymodbus RTU server).
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import threading
import tty
from collections.abc import Callable

log = logging.getLogger(__name__)


def _open_pty() -> tuple[int, int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo, no line discipline: bytes pass unchanged
    tty.setraw(master)
    return master, slave, os.ttyname(slave)


class PtyDevice:
    """A serial endpoint whose far side is Python code."""

    def __init__(self, on_bytes: Callable[[bytes], None], name: str = "pty-device") -> None:
        self.master, self._slave, self.slave_path = _open_pty()
        self._on_bytes = on_bytes
        self._stop_r, self._stop_w = os.pipe()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._write_lock = threading.Lock()
        self._thread.start()

    def write(self, data: bytes) -> None:
        with self._write_lock:
            view = memoryview(data)
            while view:
                n = os.write(self.master, view)
                view = view[n:]

    def _run(self) -> None:
        while True:
            r, _, _ = select.select([self.master, self._stop_r], [], [])
            if self._stop_r in r:
                return
            try:
                chunk = os.read(self.master, 4096)
            except OSError:  # host side closed and reopened: keep serving
                continue
            if chunk:
                try:
                    self._on_bytes(chunk)
                except Exception:  # a firmware bug must not kill the device thread
                    log.exception("%s: error handling %r", self._thread.name, chunk[:32])

    def close(self) -> None:
        os.write(self._stop_w, b"x")
        self._thread.join(timeout=5)
        for fd in (self.master, self._slave, self._stop_r, self._stop_w):
            with contextlib.suppress(OSError):
                os.close(fd)


class PtyBridge:
    """Two pty slaves joined back to back (a null-modem cable); ``cut()`` unplugs it."""

    def __init__(self) -> None:
        self._a, self._a_slave, self.path_a = _open_pty()
        self._b, self._b_slave, self.path_b = _open_pty()
        self.connected = threading.Event()
        self.connected.set()
        self._stop_r, self._stop_w = os.pipe()
        self._thread = threading.Thread(target=self._run, name="pty-bridge", daemon=True)
        self._thread.start()

    def cut(self) -> None:
        """Bytes are dropped from now on, as with a pulled cable."""
        self.connected.clear()

    def mend(self) -> None:
        self.connected.set()

    def _run(self) -> None:
        peers = {self._a: self._b, self._b: self._a}
        while True:
            r, _, _ = select.select([self._a, self._b, self._stop_r], [], [])
            if self._stop_r in r:
                return
            for fd in r:
                try:
                    chunk = os.read(fd, 4096)
                except OSError:
                    continue
                if chunk and self.connected.is_set():
                    with contextlib.suppress(OSError):
                        os.write(peers[fd], chunk)

    def close(self) -> None:
        os.write(self._stop_w, b"x")
        self._thread.join(timeout=5)
        for fd in (self._a, self._a_slave, self._b, self._b_slave, self._stop_r, self._stop_w):
            with contextlib.suppress(OSError):
                os.close(fd)
