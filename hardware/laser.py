"""Lasers: the checks every laser gets (:class:`LaserBase`) and the Cobolt-compatible driver.

Public methods check, private hooks act: ``set_power_w`` refuses NaN, infinities and negative
powers, clamps to ``max_power_w`` (which may not exceed what the laser itself allows) and only
then calls ``_do_set_power_w``. ``set_emission`` reads the state back and explains a refusal
(open interlock, fault code). Safety limits live here, once.

Cobolt protocol (docs/protocols.md): commands end with CR, replies with CR LF; every command is
answered with ``OK``, a value, or a line starting ``Syntax error``. Right after connecting the
driver sends ``@cobas 0``, ``l0`` and ``p 0`` and reads ``l?`` back, before anything else; it
never sends ``@cob1``.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from types import TracebackType
from typing import Self

from navctl.hardware.errors import (
    ConfigError,
    DeviceFaultError,
    DeviceReplyError,
    DeviceTimeoutError,
    HardwareError,
    WrongDeviceError,
)
from navctl.hardware.serial_port import Port, SerialSettings, SerialTransport, open_port

log = logging.getLogger(__name__)

#: The Cobolt driver's power resolution: ``p`` is sent with 4 decimals (W).
POWER_STEP_W = 1e-4


class LaserBase(ABC):
    """Shared checks of every laser driver; subclasses implement the ``_do_`` hooks."""

    def __init__(self, max_power_w: float) -> None:
        if not (math.isfinite(max_power_w) and max_power_w > 0):
            raise ConfigError(f"laser max_power_w must be a number > 0 W, got {max_power_w!r}")
        self._max_power_w = float(max_power_w)
        self._closed = False

    @property
    def max_power_w(self) -> float:
        """The most navctl will ever ask for (W)."""
        return self._max_power_w

    def set_power_w(self, power_w: float) -> float:
        """Set the output power; returns the power actually set (clamped to ``max_power_w``)."""
        if not math.isfinite(power_w) or power_w < 0:
            raise ValueError(f"laser power must be a finite number >= 0 W, got {power_w!r}")
        if power_w > self._max_power_w:
            log.warning("laser power %.4f W clamped to the maximum %.4f W", power_w,
                        self._max_power_w)
            power_w = self._max_power_w
        self._check_open()
        self._do_set_power_w(power_w)
        return power_w

    def set_emission(self, on: bool) -> None:
        """Switch emission on or off and read the state back."""
        self._check_open()
        self._do_set_emission(on)
        if self._do_emission() != on:
            reason = self.why_not_emitting() if on else None
            raise DeviceFaultError(f"laser will not emit: {reason}" if reason else
                                   f"laser emission did not switch {'on' if on else 'off'}")

    def emission(self) -> bool:
        self._check_open()
        return self._do_emission()

    def power_w(self) -> float:
        """The power set point the laser reports (W)."""
        self._check_open()
        return self._do_power_w()

    @property
    def power_step_w(self) -> float:
        """The resolution of a power setting (W); 0 for a driver that sets any value."""
        return 0.0

    def close(self) -> None:
        """Emission off (guarded), then release the device. Idempotent."""
        if self._closed:
            return
        try:
            self._do_set_emission(False)
        except HardwareError as exc:
            log.warning("laser: switching emission off while closing failed: %s", exc,
                        exc_info=True)
        finally:
            self._closed = True
            self._do_close()

    def _check_open(self) -> None:
        if self._closed:
            raise HardwareError("the laser is closed")

    def why_not_emitting(self) -> str | None:
        """Why the laser does not emit (an open interlock, a fault code), if it can tell;
        None otherwise (a hook: the base class cannot)."""
        return None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @abstractmethod
    def _do_set_power_w(self, power_w: float) -> None: ...

    @abstractmethod
    def _do_set_emission(self, on: bool) -> None: ...

    @abstractmethod
    def _do_emission(self) -> bool: ...

    @abstractmethod
    def _do_power_w(self) -> float: ...

    @abstractmethod
    def _do_close(self) -> None: ...


class CoboltLaser(LaserBase):
    """A Cobolt-compatible DPSS laser on a serial port (see the module docstring).

    ``max_power_w`` is the configured limit; it may not exceed ``gmlp?`` (the laser's own).
    """

    def __init__(self, port: Port, max_power_w: float, retries: int = 1, name: str = "laser",
                 eol_out: bytes = b"\r", eol_in: bytes = b"\r\n") -> None:
        super().__init__(max_power_w)
        self.io = SerialTransport(port, name=name, eol_out=eol_out, eol_in=eol_in, retries=retries)
        try:
            self._connect()
        except BaseException:
            self.io.close()
            self._closed = True
            raise

    @classmethod
    def open(cls, settings: SerialSettings, max_power_w: float, eol_out: bytes = b"\r",
             eol_in: bytes = b"\r\n") -> CoboltLaser:
        """Open the port described by ``settings`` and connect."""
        return cls(open_port(settings), max_power_w, retries=settings.retries, eol_out=eol_out,
                   eol_in=eol_in)

    def _connect(self) -> None:
        # Off before anything else, whatever state the laser woke up in.
        try:
            reply = self.io.query("@cobas 0")
        except DeviceTimeoutError as exc:  # an MPDS driver frames its replies with LF CR
            if not (exc.received.strip() == b"?" or exc.received.endswith(b"\n\r")):
                raise
            reply = exc.received.decode("latin-1").strip() or "(an empty line, framed LF CR)"
            raise WrongDeviceError(f"{self.io.name}: answered {reply!r} to '@cobas 0', as an "
                                   "MPDS AOD driver does, not a Cobolt laser: are the laser "
                                   "and AOD ports swapped?") from None
        if reply == "?":  # what an MPDS AOD driver answers to a command it does not know
            raise WrongDeviceError(f"{self.io.name}: answered '?' to '@cobas 0', as an MPDS "
                                   "AOD driver does, not a Cobolt laser: are the laser and AOD "
                                   "ports swapped?")
        if reply != "OK":
            self.io.mark_suspect()
            raise DeviceReplyError(f"laser: expected OK to '@cobas 0', got {reply!r}")
        self._ok("l0")
        self._ok("p 0")
        if self._do_emission():
            raise DeviceFaultError("laser: still emitting after l0; refusing to continue")
        device_max = self._float("gmlp?")
        if self.max_power_w > device_max:
            raise ConfigError(f"laser max_power_w {self.max_power_w} W exceeds what the laser "
                              f"allows (gmlp? = {device_max} W); configure at most {device_max}")
        self.device_max_power_w = device_max
        self.serial_number = self.io.query("sn?")
        log.info("laser %s connected: off, max %.4f W (laser allows %.4f W)",
                 self.serial_number, self.max_power_w, device_max)

    # -- checked exchanges ------------------------------------------------------------------

    def _reply(self, command: str) -> str:
        reply = self.io.query(command)
        if reply.lower().startswith("syntax error") or not reply:
            self.io.mark_suspect()
            raise DeviceReplyError(f"laser refused {command!r}: {reply!r}")
        return reply

    def _ok(self, command: str) -> None:
        reply = self._reply(command)
        if reply != "OK":
            self.io.mark_suspect()
            raise DeviceReplyError(f"laser: expected OK to {command!r}, got {reply!r}")

    def _float(self, command: str) -> float:
        reply = self._reply(command)
        try:
            value = float(reply)
        except ValueError:
            self.io.mark_suspect()
            raise DeviceReplyError(f"laser: expected a number for {command!r}, "
                                   f"got {reply!r}") from None
        if not math.isfinite(value):
            raise DeviceReplyError(f"laser: {command!r} answered {reply!r}")
        return value

    def _int(self, command: str) -> int:
        reply = self._reply(command)
        try:
            return int(reply)
        except ValueError:
            self.io.mark_suspect()
            raise DeviceReplyError(f"laser: expected an integer for {command!r}, "
                                   f"got {reply!r}") from None

    # -- hooks --------------------------------------------------------------------------------

    @property
    def power_step_w(self) -> float:
        """``p`` is sent with 4 decimals: 0.1 mW."""
        return POWER_STEP_W

    def _do_set_power_w(self, power_w: float) -> None:
        self._ok(f"p {power_w:.4f}")
        readback = self._float("p?")
        if abs(readback - power_w) > max(1e-4, 1e-3 * power_w):
            raise DeviceReplyError(f"laser: set {power_w:.4f} W but p? reads {readback} W")

    def _do_set_emission(self, on: bool) -> None:
        self._ok("l1" if on else "l0")

    def _do_emission(self) -> bool:
        state = self._int("l?")
        if state not in (0, 1):
            raise DeviceReplyError(f"laser: l? answered {state}, expected 0 or 1")
        return state == 1

    def _do_power_w(self) -> float:
        return self._float("p?")

    def why_not_emitting(self) -> str | None:
        if self._int("ilk?") != 0:
            return "the interlock is open"
        code = self._int("f?")
        return f"it reports fault code {code}" if code != 0 else None

    @property
    def replies_trusted(self) -> bool:
        """False once a reply timed out or came out of step: read-backs are then unknown."""
        return self.io.trusted

    def measured_power_w(self) -> float:
        """The output power the laser measures (W)."""
        self._check_open()
        return self._float("pa?")

    def fault_code(self) -> int:
        """0 for no fault."""
        self._check_open()
        return self._int("f?")

    def interlock_open(self) -> bool:
        self._check_open()
        return self._int("ilk?") != 0

    def _do_close(self) -> None:
        self.io.close()
