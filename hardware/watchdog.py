"""A heartbeat for an external hardware watchdog (docs/watchdog.md).

Software cannot switch the light off from a process that has died (SIGKILL, a crash, a power
cut, a frozen machine). A watchdog can: a small device between navctl and the light's
blanking input (the AOD driver's external blanking, or the laser's interlock) that blanks
unless a line arrives at least every ``timeout_s``. :class:`Heartbeat` writes that line,
``command`` (default ``HB``) and a newline, every ``timeout_s / 4`` from a thread of its own
(so a long compilation or a slow disk in the main thread never delays it), from before the
first device is armed until the teardown has read the devices back; then it writes ``stop``
once (a watchdog may then stay blanked without alarm) and closes the port.

The port is any pyserial URL, opened exclusively with a write timeout. A write that fails is
logged once; the watchdog then blanks on its own, which is what it is for.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from navctl.hardware.errors import HardwareError
from navctl.hardware.serial_port import Port, SerialSettings, open_port

log = logging.getLogger(__name__)


class Heartbeat:
    """Writes ``command`` every ``timeout_s / 4`` on ``port`` (see the module docstring)."""

    def __init__(self, port: Port, command: str = "HB", timeout_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic, name: str = "watchdog") -> None:
        if not command or not command.isprintable() or len(command) > 32:
            raise ValueError(f"watchdog command must be 1 to 32 printable characters, got "
                             f"{command!r}")
        self.port, self.command, self.timeout_s = port, command, timeout_s
        self.interval_s = timeout_s / 4
        self.clock, self.name = clock, name
        self.beats = 0
        self.failed: str | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    @classmethod
    def open(cls, settings: SerialSettings, command: str = "HB",
             timeout_s: float = 2.0) -> Heartbeat:
        return cls(open_port(settings), command, timeout_s)

    def start(self) -> None:
        """The first beat now (so the watchdog is fed before anything is armed), then one
        every interval, until :meth:`stop`."""
        self._write(self.command)
        self._thread = threading.Thread(target=self._run, name="watchdog", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._write(self.command)

    def _write(self, line: str) -> None:
        with self._lock:
            try:
                self.port.write(line.encode("ascii") + b"\n")
            except Exception as exc:  # a vanished port: the watchdog will blank, as designed
                if self.failed is None:
                    log.error("%s: writing the heartbeat failed (%s); the watchdog will blank "
                              "the light", self.name, exc)
                self.failed = str(exc)
                return
            if line == self.command:
                self.beats += 1

    def stop(self) -> None:
        """No more beats; then ``stop`` once, and the port closed. Idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.interval_s + 1.0)
        self._write("stop")
        try:
            self.port.close()
        except Exception as exc:
            raise HardwareError(f"{self.name}: closing the port failed ({exc})") from exc
