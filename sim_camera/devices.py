"""Byte-level simulated instruments: a Cobolt-compatible laser and an MPDS-compatible AOD driver.

They parse the real command bytes and answer like the instruments (``OK``, values,
``Syntax error: ...`` for the laser; nothing/empty/echo and ``?`` for the AOD, by firmware
flavour), so navctl's real drivers run against them. Two ways to reach one:

* in-process: :class:`SimSerial` is a port (the ``navctl.hardware.serial_port.Port`` API) whose
  timeouts run on an injected clock, so a silent device costs no wall-clock time in virtual
  time. The simulated rig uses this.
* a pseudo-terminal: ``python -m navctl.sim_camera.devices laser|aod [--fault F]`` prints the pty's
  path and serves it in real time, for testing the drivers through a real serial port.

Fault injection (``sim_fault`` at construction, :meth:`LineDevice.set_fault` at any time):
``silence``, ``garbage`` (a framed reply of junk), ``stale`` (every reply is the previous
command's: out of step), ``slow`` (replies ``sim_delay_s`` late), ``syntax`` (refuse every
command), ``disconnect`` (the port fails), ``write_timeout`` (writes time out),
``fault_code`` and ``interlock`` (the laser stops emitting and will not start) and
``emitting`` (the laser wakes up already emitting). Every command received is logged in
``commands``, with the device clock's time.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import os
import re
import select
import signal
import sys
import threading
import time
import tty
from collections.abc import Callable
from enum import StrEnum

import serial


class Fault(StrEnum):
    NONE = "none"
    SILENCE = "silence"
    GARBAGE = "garbage"
    STALE = "stale"
    SLOW = "slow"
    SYNTAX = "syntax"
    DISCONNECT = "disconnect"
    WRITE_TIMEOUT = "write_timeout"
    FAULT_CODE = "fault_code"
    INTERLOCK = "interlock"
    EMITTING = "emitting"


Reply = tuple[float, bytes]  # (time it becomes available, bytes)


class LineDevice:
    """Frames command lines, answers them, and applies the reply faults."""

    eol_in = b"\r"
    eol_out = b"\r\n"

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 sim_fault: Fault | str = Fault.NONE, sim_delay_s: float = 2.0) -> None:
        self.clock = clock
        self.commands: list[tuple[float, str]] = []
        self.on_change: Callable[[], None] | None = None
        self._buffer = b""
        self._stale: bytes | None = None
        self.fault = Fault.NONE
        self.delay_s = sim_delay_s
        self.set_fault(sim_fault)

    def set_fault(self, fault: Fault | str, delay_s: float | None = None) -> None:
        """Inject (or, with ``none``, clear) a fault from now on."""
        self.fault = Fault(fault)
        if delay_s is not None:
            self.delay_s = delay_s
        self._stale = None

    @property
    def disconnected(self) -> bool:
        return self.fault is Fault.DISCONNECT

    def feed(self, data: bytes) -> list[Reply]:
        """Take bytes from the host; return the replies they cause."""
        self._buffer += data
        replies: list[Reply] = []
        while self.eol_in in self._buffer:
            raw, self._buffer = self._buffer.split(self.eol_in, 1)
            command = raw.decode("ascii", "replace").strip("\n ")
            now = self.clock()
            self.commands.append((now, command))
            reply = self._answer(command)
            if reply is not None:
                replies.append((now + (self.delay_s if self.fault is Fault.SLOW else 0.0),
                                reply))
        return replies

    def _answer(self, command: str) -> bytes | None:
        if self.fault is Fault.SILENCE:
            return None
        if self.fault is Fault.GARBAGE:
            return b"\x8f#\xfe!" + self.eol_out
        if self.fault is Fault.SYNTAX:
            text: str | None = self.refusal()
        else:
            text = self.handle(command)
        reply = None if text is None else self.frame(text)
        if self.fault is Fault.STALE:
            reply, self._stale = (self._stale if self._stale is not None
                                  else self.frame(self.refusal_free_ok())), reply
        return reply

    def frame(self, text: str) -> bytes:
        return "".join(line + self.eol_out.decode() for line in text.split("\n")).encode()

    def changing(self) -> None:
        if self.on_change is not None:
            self.on_change()

    # -- device specific -------------------------------------------------------------------------

    def handle(self, command: str) -> str | None:
        raise NotImplementedError

    def refusal(self) -> str:
        raise NotImplementedError

    def refusal_free_ok(self) -> str:
        """What a stale reply from before the first command looks like."""
        return "OK"


class SimCobolt(LineDevice):
    """A Cobolt-compatible laser: emission, power set point, faults and interlock."""

    eol_in = b"\r"
    eol_out = b"\r\n"

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 sim_fault: Fault | str = Fault.NONE, sim_delay_s: float = 2.0,
                 sim_max_power_w: float = 0.3, sim_serial: str = "SIM-COBOLT-0001") -> None:
        self.max_power_w = sim_max_power_w
        self.serial = sim_serial
        self.emitting = False
        self.power_w = 0.0
        self.fault_code = 0
        self.interlock_open = False
        self.autostart = True
        super().__init__(clock, sim_fault, sim_delay_s)

    def set_fault(self, fault: Fault | str, delay_s: float | None = None) -> None:
        super().set_fault(fault, delay_s)
        if self.fault is Fault.EMITTING:
            self.emitting, self.power_w = True, 0.05
            self.fault = Fault.NONE
        elif self.fault is Fault.FAULT_CODE:
            self.changing()
            self.fault_code, self.emitting = 1, False
            self.fault = Fault.NONE
        elif self.fault is Fault.INTERLOCK:
            self.changing()
            self.interlock_open, self.emitting = True, False
            self.fault = Fault.NONE

    @property
    def output_w(self) -> float:
        """The light the laser emits (W)."""
        return self.power_w if self.emitting else 0.0

    def refusal(self) -> str:
        return "Syntax error: illegal command"

    def handle(self, command: str) -> str | None:
        c = command.strip()
        if c == "l1":
            self.changing()
            if not self.interlock_open and self.fault_code == 0:
                self.emitting = True
            return "OK"
        if c == "l0":
            self.changing()
            self.emitting = False
            return "OK"
        if c == "@cob1":  # starts emitting past the key switch: navctl must never send it
            self.changing()
            self.emitting = True
            return "OK"
        if c in ("@cobas 0", "@cobas 1"):
            self.autostart = c.endswith("1")
            return "OK"
        if c == "cf":
            self.fault_code = 0
            return "OK"
        match = re.fullmatch(r"p\s+([-+0-9.eE]+)", c)
        if match:
            try:
                value = float(match.group(1))
            except ValueError:
                return "Syntax error: illegal value"
            if not (0.0 <= value <= self.max_power_w):
                return "Syntax error: value out of range"
            self.changing()
            self.power_w = value
            return "OK"
        queries: dict[str, Callable[[], str]] = {
            "l?": lambda: "1" if self.emitting else "0",
            "p?": lambda: f"{self.power_w:.4f}",
            "pa?": lambda: f"{self.output_w:.4f}",
            "gmlp?": lambda: f"{self.max_power_w:.4f}",
            "f?": lambda: str(self.fault_code),
            "ilk?": lambda: "1" if self.interlock_open else "0",
            "sn?": lambda: self.serial,
        }
        if c in queries:
            return queries[c]()
        return self.refusal()


class SimMPDS(LineDevice):
    """An MPDS-compatible multi-channel RF driver; ``sim_reply`` is the firmware flavour's
    answer to a setting: ``none``, ``empty`` (an empty line) or ``echo``. ``L{ch}F{MHz}``
    sets a channel's frequency (channel 1 deflects the beam in x, 2 in y: spot mode's hops;
    where that puts the beam is :mod:`navctl.sim_camera.spots`'s)."""

    eol_in = b"\r"
    eol_out = b"\n\r"

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 sim_fault: Fault | str = Fault.NONE, sim_delay_s: float = 2.0,
                 sim_channels: int = 2, sim_reply: str = "none") -> None:
        if sim_reply not in ("none", "empty", "echo"):
            raise ValueError(f"sim_reply must be none, empty or echo, got {sim_reply!r}")
        self.reply_mode = sim_reply
        self.frequency_mhz = {c: 95.0 for c in range(1, sim_channels + 1)}
        self.power_dbm = {c: 18.0 for c in range(1, sim_channels + 1)}
        self.rf_on = {c: False for c in range(1, sim_channels + 1)}
        super().__init__(clock, sim_fault, sim_delay_s)

    def refusal(self) -> str:
        return "?"

    def refusal_free_ok(self) -> str:
        return ""

    @property
    def all_on(self) -> bool:
        """The beam reaches the sample only while both deflectors are driven."""
        return all(self.rf_on.values())

    def _ack(self, command: str) -> str | None:
        return {"none": None, "empty": "", "echo": command}[self.reply_mode]

    def handle(self, command: str) -> str | None:
        c = command.strip()
        if c == "S":
            return "\n".join(
                f"l{ch} F={self.frequency_mhz[ch]:.3f} P={self.power_dbm[ch]:.2f} "
                f"{'ON' if self.rf_on[ch] else 'OFF'}" for ch in sorted(self.rf_on))
        if c == "q":
            return f"MPDS{len(self.rf_on)}C-SIM"
        match = re.fullmatch(r"L(\d+)([ODF])([-+0-9.]+)", c)
        if not match or int(match.group(1)) not in self.rf_on:
            return self.refusal()
        channel, what, text = int(match.group(1)), match.group(2), match.group(3)
        try:
            value = float(text)
        except ValueError:
            return self.refusal()
        if what == "O" and text in ("0", "1"):
            self.changing()
            self.rf_on[channel] = text == "1"
        elif what == "D" and 0.0 <= value <= 22.0:
            self.changing()
            self.power_dbm[channel] = value
        elif what == "F" and 0.0 < value <= 1000.0:  # where the beam goes: spot mode's hops
            self.changing()
            self.frequency_mhz[channel] = value
        else:
            return self.refusal()
        return self._ack(c)


class SimSerial:
    """An in-process serial port to a :class:`LineDevice`, on an injected clock.

    Replies become readable at their time; a read waits (with ``sleep``) up to ``timeout``,
    so in virtual time a silent or slow device costs no wall-clock time.
    """

    def __init__(self, device: LineDevice, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, timeout: float | None = 0.5,
                 write_timeout: float | None = 0.5) -> None:
        self.device = device
        self.clock = clock
        self.sleep = sleep
        self.timeout = timeout
        self.write_timeout = write_timeout
        self._pending: list[Reply] = []
        self._open = True

    @property
    def is_open(self) -> bool:
        return self._open

    def _check(self) -> None:
        if not self._open:
            raise serial.PortNotOpenError()
        if self.device.disconnected:
            raise serial.SerialException("device disconnected (simulated)")

    def write(self, data: bytes) -> int:
        self._check()
        if self.device.fault is Fault.WRITE_TIMEOUT:
            self.sleep(self.write_timeout or 0.0)
            raise serial.SerialTimeoutException("Write timeout (simulated)")
        self._pending.extend(self.device.feed(data))
        self._pending.sort(key=lambda r: r[0])
        return len(data)

    def _ready(self) -> bytes:
        now = self.clock()
        ready = [r for r in self._pending if r[0] <= now]
        self._pending = [r for r in self._pending if r[0] > now]
        return b"".join(data for _, data in ready)

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        self._check()
        deadline = self.clock() + (self.timeout if self.timeout is not None else 1e9)
        got = b""
        while True:
            got += self._ready()
            if expected in got:
                line, rest = got.split(expected, 1)
                if rest:
                    self._pending.insert(0, (self.clock(), rest))
                return line + expected
            upcoming = [t for t, _ in self._pending if t <= deadline]
            if not upcoming:
                self.sleep(max(0.0, deadline - self.clock()))
                self._check()
                return got
            self.sleep(max(0.0, min(upcoming) - self.clock()))

    def reset_input_buffer(self) -> None:
        self._ready()  # what has arrived is dropped; late replies still come

    def close(self) -> None:
        self._open = False


# -- the pseudo-terminal server -------------------------------------------------------------------

class PtyServer:
    """Serve a device on a pseudo-terminal in real time, in a background thread."""

    def __init__(self, device: LineDevice) -> None:
        self.device = device
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"pty {self.path}", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        queue: list[Reply] = []
        while not self._stop.is_set():
            if self.device.disconnected:
                os.close(self.master)
                return
            wait = max(0.0, min(0.05, queue[0][0] - time.monotonic())) if queue else 0.05
            readable, _, _ = select.select([self.master], [], [], wait)
            if readable:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    data = b""
                for reply in self.device.feed(data):
                    heapq.heappush(queue, reply)
            while queue and queue[0][0] <= time.monotonic():
                os.write(self.master, heapq.heappop(queue)[1])
        os.close(self.master)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        with contextlib.suppress(OSError):
            os.close(self._slave)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m navctl.sim_camera.devices",
        description="Serve a simulated laser or AOD driver on a pseudo-terminal; prints its path.")
    parser.add_argument("device", choices=["laser", "aod"])
    parser.add_argument("--fault", choices=[f.value for f in Fault], default="none")
    parser.add_argument("--delay", type=float, default=2.0, help="delay of the slow fault (s)")
    parser.add_argument("--reply", choices=["none", "empty", "echo"], default="none",
                        help="AOD firmware flavour: its answer to a setting")
    args = parser.parse_args(argv)
    device: LineDevice = (SimCobolt(sim_fault=args.fault, sim_delay_s=args.delay)
                          if args.device == "laser" else
                          SimMPDS(sim_fault=args.fault, sim_delay_s=args.delay,
                                  sim_reply=args.reply))
    server = PtyServer(device)
    print(server.path, flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
