"""The acousto-optic deflector's RF driver, AA Opto-Electronic MPDS-compatible.

Protocol (docs/protocols.md): commands end with CR, replies with LF CR. ``L{ch}O1`` /
``L{ch}O0`` switch a channel's RF on/off (the fast blanking of the beam), ``L{ch}D{dBm}`` sets
its power (0 to 22 dBm), ``S`` reports one line per channel (``l1 F=95.000 P=18.00 ON``),
``q`` the product id.
Firmware versions answer a setting with nothing, an empty line or an echo, and ``?`` to a
command they did not accept. So the driver clears the input, sends the setting(s) and then
``S`` at once, and reads until it has every channel's status line: a ``?`` before them is a
refusal, echoes and empty lines are skipped, and the setting is confirmed from the status.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from types import TracebackType
from typing import Self

from navctl.hardware.errors import (
    DeviceReplyError,
    DeviceTimeoutError,
    HardwareError,
    WrongDeviceError,
)
from navctl.hardware.protocols import ChannelStatus
from navctl.hardware.serial_port import Port, SerialSettings, SerialTransport, open_port

log = logging.getLogger(__name__)

MAX_RF_DBM = 22.0
_STATUS = re.compile(r"^l(\d+)\s+F=\s*([-\d.]+)\s+P=\s*([-\d.]+)\s+(ON|OFF)$", re.IGNORECASE)


class MPDSDeflector:
    """An MPDS-compatible RF driver; channel 1 drives the x deflector, channel 2 the y one."""

    def __init__(self, port: Port, channels: Sequence[int] = (1, 2), retries: int = 1,
                 rf_power_dbm: float | None = None, name: str = "AOD",
                 eol_out: bytes = b"\r", eol_in: bytes = b"\n\r") -> None:
        if not channels or any(c < 1 for c in channels):
            raise ValueError(f"AOD channels must be numbers >= 1, got {list(channels)!r}")
        self._channels = tuple(channels)
        self.io = SerialTransport(port, name=name, eol_out=eol_out, eol_in=eol_in,
                                  retries=retries)
        self._closed = False
        try:
            try:
                self.product = self._query_line("q")
            except DeviceTimeoutError as exc:  # a Cobolt laser frames its answer with CR LF
                if not exc.received.lower().startswith((b"syntax error", b"ok")):
                    raise
                self.product = exc.received.decode("latin-1").strip()
            if self.product == "OK" or self.product.lower().startswith("syntax error"):
                raise WrongDeviceError(f"{name}: answered {self.product!r} to 'q', as a Cobolt "
                                       "laser does, not an MPDS AOD driver: are the laser and "
                                       "AOD ports swapped?")
            self.set_rf(False)
            if rf_power_dbm is not None:
                for channel in self._channels:
                    self.set_rf_power_dbm(channel, rf_power_dbm)
        except BaseException:
            self.io.close()
            self._closed = True
            raise
        log.info("AOD %s connected: RF off on channels %s", self.product, self._channels)

    @classmethod
    def open(cls, settings: SerialSettings, channels: Sequence[int] = (1, 2),
             rf_power_dbm: float | None = None, eol_out: bytes = b"\r",
             eol_in: bytes = b"\n\r") -> MPDSDeflector:
        return cls(open_port(settings), channels, settings.retries, rf_power_dbm,
                   eol_out=eol_out, eol_in=eol_in)

    @property
    def channels(self) -> tuple[int, ...]:
        return self._channels

    # -- public, checked --------------------------------------------------------------------

    def set_rf(self, on: bool, channels: tuple[int, ...] | None = None) -> None:
        """RF on/off on ``channels`` (default: all), confirmed from the status."""
        targets = self._targets(channels)
        status = self._apply([f"L{c}O{1 if on else 0}" for c in targets])
        wrong = [c for c in targets if status[c].on != on]
        if wrong:
            raise DeviceReplyError(f"AOD: RF of channel(s) {wrong} did not switch "
                                   f"{'on' if on else 'off'} (status {status})")

    def set_rf_power_dbm(self, channel: int, power_dbm: float) -> None:
        """RF power of one channel, 0 to 22 dBm (outside: refused before sending)."""
        self._targets((channel,))
        if not (math.isfinite(power_dbm) and 0.0 <= power_dbm <= MAX_RF_DBM):
            raise ValueError(f"AOD RF power must be in [0, {MAX_RF_DBM}] dBm, got {power_dbm!r}")
        status = self._apply([f"L{channel}D{power_dbm:.2f}"])
        if abs(status[channel].power_dbm - power_dbm) > 0.01:
            raise DeviceReplyError(f"AOD: channel {channel} power reads "
                                   f"{status[channel].power_dbm} dBm, set {power_dbm:.2f}")

    @property
    def replies_trusted(self) -> bool:
        """False once a reply timed out or came out of step: read-backs are then unknown."""
        return self.io.trusted

    def ping(self) -> None:
        """Ask for the product id and compare it with the one given at connect: a driver
        whose replies fell out of step answers something else."""
        self._targets(None)
        reply = self.io.query("q")
        if reply != self.product:
            self.io.mark_suspect()
            raise DeviceReplyError(f"AOD: q answered {reply!r}, expected {self.product!r} "
                                   "(replies out of step?)")

    def status(self) -> dict[int, ChannelStatus]:
        """Every channel's frequency, power and RF state, from ``S``."""
        return self._apply([])

    def close(self) -> None:
        """RF off on every channel (guarded), then release the port. Idempotent."""
        if self._closed:
            return
        try:
            self.set_rf(False)
        except (HardwareError, ValueError) as exc:
            log.warning("AOD: switching RF off while closing failed: %s", exc, exc_info=True)
        finally:
            self._closed = True
            self.io.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- exchanges ------------------------------------------------------------------------------

    def _targets(self, channels: tuple[int, ...] | None) -> tuple[int, ...]:
        if self._closed:
            raise HardwareError("the AOD driver is closed")
        targets = self._channels if channels is None else channels
        unknown = [c for c in targets if c not in self._channels]
        if unknown:
            raise ValueError(f"AOD channel(s) {unknown} not configured; have {self._channels}")
        return targets

    def _query_line(self, command: str) -> str:
        reply = self.io.query(command)
        if reply in ("", "?"):
            raise DeviceReplyError(f"AOD refused {command!r}: {reply!r}")
        return reply

    def _apply(self, settings: list[str]) -> dict[int, ChannelStatus]:
        """Send ``settings`` and ``S`` in one transaction; the status of every channel."""
        commands = [*settings, "S"]
        status: dict[int, ChannelStatus] = {}

        def read() -> str:
            for command in commands[1:]:  # the transaction has written the first
                self.io.write(command)
            status.clear()
            while not set(self._channels) <= status.keys():
                line = self.io.read_line(" ".join(commands))
                if line == "?":
                    self.io.mark_suspect()
                    raise DeviceReplyError(f"AOD refused one of {commands} (answered '?')")
                match = _STATUS.match(line)
                if match:
                    channel = int(match.group(1))
                    status[channel] = ChannelStatus(channel, float(match.group(2)),
                                                    float(match.group(3)),
                                                    match.group(4).upper() == "ON")
                elif line and line not in settings:  # neither an echo nor an empty line
                    self.io.mark_suspect()
                    raise DeviceReplyError(f"AOD: unexpected reply {line!r} to {commands}")
            return "ok"

        self.io.transaction(commands[0], read)
        return dict(status)
