"""Serial ports and one-transaction-at-a-time command exchange.

Ports are opened with ``serial.serial_for_url`` (a device path or any pyserial URL: ``loop://``,
``spy://``, a pty), exclusive, with read and write timeouts; a second process on the same port
fails at open with :class:`PortError`. Drivers hold a :class:`SerialTransport`, never inherit
from a port. Every pyserial error is translated into navctl's tree (``navctl.hardware.errors``).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from typing import Protocol, TypeVar

import serial
from pydantic import BaseModel, ConfigDict, Field

from navctl.hardware.errors import DeviceTimeoutError, HardwareError, PortError

log = logging.getLogger(__name__)
T = TypeVar("T")

try:  # termios.error (a vanished pty or USB adapter) is not an OSError
    import termios

    _PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError,
                                                     termios.error)
except ImportError:  # Windows
    _PORT_ERRORS = (serial.SerialException, OSError)


class Port(Protocol):
    """The part of ``serial.SerialBase`` navctl uses (the simulated port provides the same)."""

    timeout: float | None
    write_timeout: float | None

    @property
    def is_open(self) -> bool: ...
    def write(self, data: bytes) -> int | None: ...
    def read_until(self, expected: bytes = ..., size: int | None = ...) -> bytes: ...
    def reset_input_buffer(self) -> None: ...
    def close(self) -> None: ...


class SerialSettings(BaseModel):
    """How to reach one serial device. Terminators and timeouts are configuration."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    url: str = Field(description="device path or pyserial URL, e.g. /dev/ttyUSB0, loop://")
    baudrate: int = Field(115200, gt=0)
    timeout_s: float = Field(0.5, gt=0.0, description="read timeout per reply")
    write_timeout_s: float = Field(0.5, gt=0.0)
    retries: int = Field(1, ge=0, le=5, description="extra attempts after a timeout")


def open_port(settings: SerialSettings) -> serial.SerialBase:
    """Open ``settings.url`` exclusively with its timeouts, or raise :class:`PortError`."""
    try:
        return serial.serial_for_url(
            settings.url, baudrate=settings.baudrate, timeout=settings.timeout_s,
            write_timeout=settings.write_timeout_s, exclusive=True,
        )
    except (serial.SerialException, OSError, ValueError) as exc:
        reason = str(exc)
        if "lock" in reason.lower() or "busy" in reason.lower():
            reason = f"it is in use by another program ({reason})"
        raise PortError(f"cannot open serial port {settings.url!r}: {reason}") from exc


class SerialTransport:
    """Framed command/reply exchange over a port, one transaction at a time.

    ``eol_out`` ends every command; ``eol_in`` ends every reply line. Each transaction clears
    the input buffer, writes, and reads what it needs under a lock. A reply that does not end
    with ``eol_in`` within the port's timeout is a :class:`DeviceTimeoutError` naming the
    command and the bytes received; timeouts are retried ``retries`` times (navctl's commands
    are absolute settings and queries, so a repeat is harmless), never more.

    After a timeout (or a reply of the wrong shape, reported by the driver with
    :meth:`mark_suspect`) late replies may still arrive and be read as the answer to a later
    command. The transport is then *suspect* for the rest of the session: it drains what
    arrives before every further transaction (and no longer retries), and its answers are no
    longer taken as confirmations (``trusted`` is False). A transaction with a failed device
    therefore costs at most (retries + 1) x timeout, or 2 x timeout once it is suspect.
    """

    def __init__(self, port: Port, *, name: str, eol_out: bytes, eol_in: bytes,
                 retries: int = 1) -> None:
        self.port = port
        self.name = name
        self.eol_out = eol_out
        self.eol_in = eol_in
        self.retries = retries
        self.lock = threading.RLock()
        self.suspect = False

    @property
    def trusted(self) -> bool:
        """False once a reply timed out or was out of step (see the class docstring)."""
        return not self.suspect

    def mark_suspect(self) -> None:
        self.suspect = True

    def _drain(self) -> None:
        """Read and drop whatever arrives until the line is quiet for one timeout."""
        for _ in range(20):
            if not self._io(lambda: self.port.read_until(self.eol_in)):
                return

    def transaction(self, command: str, read: Callable[[], str]) -> str:
        """Clear the input, send ``command``, then ``read()`` (which uses :meth:`read_line`)."""
        with self.lock:
            retries = self.retries
            if self.suspect:  # it failed before: no retries, but drop late replies first
                self._drain()
                retries = 0
            for attempt in range(retries + 1):
                try:
                    self._io(self.port.reset_input_buffer)
                    self.write(command)
                    return read()
                except DeviceTimeoutError:
                    if attempt == retries:
                        self.suspect = True
                        raise
                    log.warning("%s: no reply to %r, retrying (%d of %d)", self.name, command,
                                attempt + 1, self.retries)
            raise AssertionError("unreachable")

    def query(self, command: str) -> str:
        """Send ``command`` and return its one reply line, without the terminator."""
        return self.transaction(command, lambda: self.read_line(command))

    def write(self, command: str) -> None:
        self._io(lambda: self.port.write(command.encode("ascii") + self.eol_out))

    def send(self, commands: Sequence[str]) -> None:
        """Send ``commands`` in one write, reading nothing (settings whose answer nobody
        waits for: the AOD's hops). Under the lock, after clearing the input buffer, so the
        answers of earlier ones do not pile up; the next transaction clears what arrives."""
        data = b"".join(c.encode("ascii") + self.eol_out for c in commands)
        with self.lock:
            self._io(self.port.reset_input_buffer)
            self._io(lambda: self.port.write(data))

    def read_line(self, command: str) -> str:
        """One reply line (terminator removed), or DeviceTimeoutError naming the bytes."""
        data = self._io(lambda: self.port.read_until(self.eol_in))
        if not data.endswith(self.eol_in):
            raise DeviceTimeoutError(
                f"{self.name}: no complete reply to {command!r} within "
                f"{self.port.timeout} s (received {data!r})", data)
        try:
            return data[: -len(self.eol_in)].decode("ascii").strip()
        except UnicodeDecodeError:
            return data[: -len(self.eol_in)].decode("latin-1").strip()

    def _io(self, action: Callable[[], T]) -> T:
        try:
            return action()
        except serial.SerialTimeoutException as exc:
            raise DeviceTimeoutError(f"{self.name}: write timed out ({exc})") from exc
        except _PORT_ERRORS as exc:
            raise HardwareError(f"{self.name}: serial port failed ({exc})") from exc

    def close(self) -> None:
        """Close the port (idempotent)."""
        with self.lock:
            if self.port.is_open:
                try:
                    self.port.close()
                except _PORT_ERRORS as exc:
                    log.warning("%s: closing the port failed: %s", self.name, exc)
