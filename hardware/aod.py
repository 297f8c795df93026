"""The acousto-optic deflector's RF driver, AA Opto-Electronic MPDS-compatible.

Protocol (docs/protocols.md): commands end with CR, replies with LF CR. ``L{ch}O1`` /
``L{ch}O0`` switch a channel's RF on/off (the fast blanking of the beam), ``L{ch}D{dBm}`` sets
its power (0 to 22 dBm), ``S`` reports one line per channel (``l1 F=95.000 P=18.00 ON``),
``q`` the product id.
Firmware versions answer a setting with nothing, an empty line or an echo, and ``?`` to a
command they did not accept. So the driver clears the input, sends the setting(s) and then
``S`` at once, and reads until it has every channel's status line: a ``?`` before them is a
refusal, echoes and empty lines are skipped, and the setting is confirmed from the status.

Spot mode (:class:`MPDSScanner`): the beam visits a list of spots, channel 1's frequency
(``L1F{MHz}``) deflecting it in x and channel 2's (``L2F{MHz}``) in y. Each hop sends the two
frequencies in one write and reads nothing (no status per hop: at 57600 baud a status read
costs three hops); the cycle repeats in a background thread until the next spot set, and it
is confirmed once a tick by one ``q`` + ``S`` read, made while the beam is in the cycle's first
slot. Echoes of hops (and empty lines) that arrive late are skipped by every status read.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Self

from navctl.hardware.errors import (
    DeviceFaultError,
    DeviceReplyError,
    DeviceTimeoutError,
    HardwareError,
    WrongDeviceError,
)
from navctl.hardware.protocols import ChannelStatus, Slot
from navctl.hardware.serial_port import Port, SerialSettings, SerialTransport, open_port

log = logging.getLogger(__name__)

MAX_RF_DBM = 22.0
#: The frequencies the deflectors are driven at (MHz) unless configured otherwise: a band
#: around the MPDS's 95 MHz that the default simulated rig maps onto its field and beyond.
FREQUENCY_RANGE_MHZ = (70.0, 120.0)
#: The AOD's access time (s): the acoustic wave crossing the beam (about 1.5 mm at TeO2's
#: 650 m/s shear velocity: a few µs; 10 µs covers the deflectors navctl was built for).
ACCESS_TIME_S = 10e-6
#: What a status read may take beyond its bytes' time on the wire (the driver's own latency).
STATUS_LATENCY_S = 5e-3
_STATUS = re.compile(r"^l(\d+)\s+F=\s*([-\d.]+)\s+P=\s*([-\d.]+)\s+(ON|OFF)$", re.IGNORECASE)
#: An echo of a frequency setting: a hop's answer, which nobody reads at once (spot mode)
_HOP_ECHO = re.compile(r"^L\d+F[-+0-9.]+$")


def wire_time_s(n_bytes: int, baudrate: int) -> float:
    """The time ``n_bytes`` take on a serial line at ``baudrate`` (8N1: 10 bits a byte)."""
    return n_bytes * 10.0 / baudrate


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

    def set_frequencies_mhz(self, frequencies_mhz: dict[int, float],
                            limits_mhz: tuple[float, float] = FREQUENCY_RANGE_MHZ) -> None:
        """Centre frequencies (MHz) of channels, in one transaction confirmed from the status
        (3 decimals, as sent); outside ``limits_mhz``: refused before sending."""
        self._targets(tuple(frequencies_mhz))
        lo, hi = limits_mhz
        for channel, f in frequencies_mhz.items():
            if not (math.isfinite(f) and lo <= f <= hi):
                raise ValueError(f"AOD channel {channel} frequency must be in [{lo}, {hi}] MHz, "
                                 f"got {f!r}")
        status = self._apply([f"L{c}F{f:.3f}" for c, f in frequencies_mhz.items()])
        wrong = [c for c, f in frequencies_mhz.items()
                 if abs(status[c].frequency_mhz - round(f, 3)) > 5e-4]
        if wrong:
            raise DeviceReplyError(f"AOD: frequency of channel(s) {wrong} reads "
                                   f"{[status[c].frequency_mhz for c in wrong]} MHz, set "
                                   f"{[frequencies_mhz[c] for c in wrong]}")

    def status(self) -> dict[int, ChannelStatus]:
        """Every channel's frequency, power and RF state, from ``S``."""
        return self._apply([])

    def identified_status(self) -> dict[int, ChannelStatus]:
        """:meth:`ping` and :meth:`status` in one transaction (``q`` then ``S``): the product
        id must be the one given at connect (else the replies are out of step)."""
        return self._apply([], identify=True)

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

    def _apply(self, settings: list[str], identify: bool = False) -> dict[int, ChannelStatus]:
        """Send ``settings`` (with ``identify``: ``q``) and ``S`` in one transaction; the
        status of every channel. Echoes of the settings and of hops, and empty lines, are
        skipped; with ``identify`` the first other line must be the product id."""
        commands = [*settings, *(["q"] if identify else []), "S"]
        status: dict[int, ChannelStatus] = {}

        def read() -> str:
            for command in commands[1:]:  # the transaction has written the first
                self.io.write(command)
            status.clear()
            identified = not identify
            while not set(self._channels) <= status.keys():
                line = self.io.read_line(" ".join(commands))
                if line == "?":
                    self.io.mark_suspect()
                    raise DeviceReplyError(f"AOD refused one of {commands} (answered '?')")
                if not line or line in settings or _HOP_ECHO.match(line):
                    continue  # an empty line, an echo of a setting or of a hop
                if not identified:
                    if line != self.product:
                        self.io.mark_suspect()
                        raise DeviceReplyError(f"AOD: q answered {line!r}, expected "
                                               f"{self.product!r} (replies out of step?)")
                    identified = True
                    continue
                match = _STATUS.match(line)
                if match:
                    channel = int(match.group(1))
                    status[channel] = ChannelStatus(channel, float(match.group(2)),
                                                    float(match.group(3)),
                                                    match.group(4).upper() == "ON")
                else:
                    self.io.mark_suspect()
                    raise DeviceReplyError(f"AOD: unexpected reply {line!r} to {commands}")
            return "ok"

        self.io.transaction(commands[0], read)
        return dict(status)


class MPDSScanner:
    """Spot mode on an MPDS driver: a cycle of slots (a frequency pair and a dwell) sent as
    hops of ``L1F{f_x}`` + ``L2F{f_y}`` (channel ``x_channel`` deflects in x, ``y_channel``
    in y), with no status read per hop, repeating until the next :meth:`set_spots`;
    implements :class:`navctl.hardware.protocols.BeamScanner`.

    Timing: ``hop_s`` = the AOD's access time (``access_s``) + the two commands' time on the
    wire at ``baudrate`` (8N1; at the MPDS's 57600 baud, 22 bytes: 3.83 ms). Slot k of a cycle
    starts at t0 + sum over the earlier slots of (hop_s + dwell), on ``clock`` (a deadline
    schedule: a slow write shortens the dwell after it, never the cycle). During a hop the
    light is not where it is counted: while the x command is on the wire the beam is still at
    the last spot, and while the y command is, at (new x, old y); the planner counts the whole
    hop as time lost.

    ``threaded`` (real time): the cycle runs in a daemon thread that takes the transport's
    lock for each hop, so a status read or a safe-off never interleaves with a hop; the
    confirmation read is made in the first slot (where the Illumination parks the beam, with
    room for the read): at once when the cycle is in that slot (as it is right after
    :meth:`set_spots`; should the read outlast the slot, the deadline schedule takes the
    overrun from the next slot's dwell), else by the thread right after its next hop into it.
    Not threaded (the simulated driver, in virtual time, which no thread may advance, and in
    real time alike): ``set_spots`` sends one whole cycle at once and hops back into the
    first slot, and the driver is taken to keep cycling it (the simulated rig computes the
    light from :attr:`slots`).

    A hop that fails (a write timeout, a port that went away) ends the cycle; the transport is
    then suspect (what the driver received is unknown) and the next :meth:`confirm` or
    :meth:`set_spots` raises the error (a confirmation that is waiting for the cycle wakes up
    and raises it at once).

    ``sleep``: how the thread waits out a dwell. None (real time): on the halt event, so a
    halt ends a dwell at once. A virtual clock's ``sleep`` (tests): the thread advances that
    clock itself and looks at the halt after each wait, so the schedule it keeps can be
    checked exactly (the thread must then be the only one that advances the clock).
    """

    def __init__(self, deflector: MPDSDeflector, *, x_channel: int = 1, y_channel: int = 2,
                 baudrate: int = 57600, access_s: float = ACCESS_TIME_S,
                 frequency_range_mhz: tuple[float, float] = FREQUENCY_RANGE_MHZ,
                 threaded: bool = True, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] | None = None) -> None:
        missing = [c for c in (x_channel, y_channel) if c not in deflector.channels]
        if missing or x_channel == y_channel:
            raise ValueError(f"spot mode needs two configured AOD channels for x and y, got "
                             f"x {x_channel}, y {y_channel} of {deflector.channels}")
        lo, hi = frequency_range_mhz
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise ValueError(f"the AOD frequency range must be 0 < low < high MHz, got "
                             f"{list(frequency_range_mhz)}")
        if not (baudrate > 0 and math.isfinite(access_s) and access_s >= 0):
            raise ValueError(f"baudrate must be > 0 and access_s >= 0, got {baudrate!r}, "
                             f"{access_s!r}")
        self.deflector = deflector
        self.x_channel, self.y_channel = x_channel, y_channel
        self.frequency_range_mhz = (float(lo), float(hi))
        self.threaded = threaded
        self.clock = clock
        self._sleep = sleep
        eol = len(deflector.io.eol_out)
        command = len(f"L{max(x_channel, y_channel)}F{hi:.3f}") + eol  # the longest
        self._hop_s = access_s + wire_time_s(2 * command, baudrate)
        status_line = len(f"l{max(deflector.channels)} F={hi:.3f} P={MAX_RF_DBM:.2f} OFF")
        reply = len(deflector.product) + len(deflector.channels) * status_line
        self._confirm_s = (wire_time_s(2 * (1 + eol) + reply + (1 + len(deflector.channels))
                                       * len(deflector.io.eol_in), baudrate)
                           + STATUS_LATENCY_S)
        self._slots: tuple[Slot, ...] = ()
        self._rf_on = False
        self._restore: dict[int, float] | None = None
        self._thread: threading.Thread | None = None
        self._halt = threading.Event()
        self._failure: BaseException | None = None
        self._request = threading.Event()
        self._answered = threading.Event()
        self._answer: dict[int, ChannelStatus] | BaseException | None = None
        self._at = -1  # the slot the thread's cycle is in (-1: none), and when it ends
        self._slot_end = -math.inf
        #: full cycles sent since the last set_spots; the clock's time set_spots was called and
        #: the time the first full cycle had been sent (for the benchmark and the log)
        self.cycles = 0
        self.set_at_s = math.nan
        self.first_cycle_at_s = math.nan
        self._first_cycle = threading.Event()

    # -- what the planner needs ------------------------------------------------------------------

    @property
    def hop_s(self) -> float:
        """One hop: the access time plus the two frequency commands on the wire (s)."""
        return self._hop_s

    @property
    def confirm_s(self) -> float:
        """The confirmation read (``q`` + ``S`` and their replies on the wire, plus
        ``STATUS_LATENCY_S``): the least time the cycle's first slot leaves for it (s)."""
        return self._confirm_s

    @property
    def slots(self) -> tuple[Slot, ...]:
        """The cycle being sent; empty when halted."""
        return self._slots

    @property
    def cycle_s(self) -> float:
        """The period of the cycle being sent (0 when halted)."""
        return sum(self._hop_s + dwell for _, dwell in self._slots)

    # -- public, checked -------------------------------------------------------------------------

    def check_spots(self, spots_mhz: Sequence[tuple[float, float]],
                    dwell_s: Sequence[float]) -> None:
        """ValueError for a set that may not be sent: empty, of unequal lengths, a frequency
        outside the range or not finite, a dwell negative or not finite."""
        self._slots_of(spots_mhz, dwell_s)

    def set_spots(self, spots_mhz: Sequence[tuple[float, float]],
                  dwell_s: Sequence[float]) -> None:
        """Replace the cycle: checked first (nothing is sent for a bad set), then the running
        cycle halted; when RF was off, the beam is first put at the first spot and RF switched
        on, both confirmed from the status; then the new cycle starts."""
        slots = self._slots_of(spots_mhz, dwell_s)
        self._raise_failure()
        self._stop_thread()
        self.set_at_s = self.clock()
        self.cycles = 0
        self.first_cycle_at_s = math.nan
        self._first_cycle.clear()
        if not self._rf_on:
            if self._restore is None:  # what the homogeneous mode had: restored by stop()
                status = self.deflector.status()
                self._restore = {c: status[c].frequency_mhz
                                 for c in (self.x_channel, self.y_channel)}
            (f_x, f_y), _ = slots[0]
            self.deflector.set_frequencies_mhz({self.x_channel: f_x, self.y_channel: f_y},
                                               self.frequency_range_mhz)
            self.deflector.set_rf(True)
            self._rf_on = True
        if self.threaded:
            self._slots = slots
            self._halt.clear()
            self._thread = threading.Thread(target=self._cycle, args=(slots,),
                                            name="AOD spot cycle", daemon=True)
            self._thread.start()
        else:  # one cycle, ending back in the first slot (where the confirmation is read)
            try:
                for (f_x, f_y), _ in slots:
                    self._hop(f_x, f_y)
                self.first_cycle_at_s = self.clock()
                self._hop(*slots[0][0])
            except BaseException:  # what the driver received is unknown
                self.deflector.io.mark_suspect()
                raise
            self._slots = slots
            self._first_cycle.set()
            self.cycles = 1

    def wait_first_cycle(self, timeout_s: float) -> bool:
        """Wait (real time) until the first full cycle since :meth:`set_spots` is sent."""
        return self._first_cycle.wait(timeout_s)

    def confirm(self) -> dict[int, ChannelStatus]:
        """The once-a-tick confirmation: one ``q`` + ``S`` read, made while the beam is in the
        cycle's first slot (at once after :meth:`set_spots`; else at the cycle's next visit
        there, at most a cycle later), and the check that every channel is on at the first
        slot's frequencies. Raises what ended the
        cycle, if anything did; with no cycle, reads the status as it is."""
        self._raise_failure()
        thread = self._thread
        if not self._slots:
            return self.deflector.identified_status()
        if self.threaded and thread is not None and thread.is_alive():
            with self.deflector.io.lock:  # the cycle cannot hop meanwhile
                if self._at == 0:  # in the park: now (an overrun of the slot comes out of
                    status = self.deflector.identified_status()  # the next one's dwell)
                    return self._checked(status)
                self._answered.clear()
                self._answer = None
                self._request.set()  # the thread reads in the next first slot
            port = self.deflector.io.port
            bound = self.cycle_s + 2 * (self.deflector.io.retries + 1) * (
                (port.timeout or 1.0) + (port.write_timeout or 1.0)) + 1.0
            answered = self._answered.wait(bound)  # set by the read, or by a failed hop
            self._raise_failure()
            if not answered:
                self._request.clear()
                self.deflector.io.mark_suspect()
                raise DeviceTimeoutError(f"AOD: the spot cycle made no confirmation read "
                                         f"within {bound:.2f} s")
            answer = self._answer
            if isinstance(answer, BaseException):
                raise answer
            assert answer is not None
            status = answer
        else:
            status = self.deflector.identified_status()
        return self._checked(status)

    def _checked(self, status: dict[int, ChannelStatus]) -> dict[int, ChannelStatus]:
        """``status`` if every channel is on at the first slot's frequencies."""
        (f_x, f_y), _ = self._slots[0]
        off = [c for c in self.deflector.channels if not status[c].on]
        if off:
            raise DeviceFaultError(f"AOD channel(s) {off} are off in spot mode")
        wrong = [(c, status[c].frequency_mhz, f) for c, f in
                 ((self.x_channel, f_x), (self.y_channel, f_y))
                 if abs(status[c].frequency_mhz - round(f, 3)) > 5e-4]
        if wrong:
            raise DeviceFaultError("AOD: in spot mode " + ", ".join(
                f"channel {c} reads {got} MHz, the cycle's first slot is {want:.3f}"
                for c, got, want in wrong))
        return status

    def halt(self) -> None:
        """Stop the cycle now; sends nothing (a hop in flight finishes, within the write
        timeout). Never raises: the safe-off's first step. RF is then taken as off: the next
        :meth:`set_spots` switches it on again, confirmed."""
        self._stop_thread()
        self._rf_on = False

    def _stop_thread(self) -> None:
        self._halt.set()
        self._request.clear()
        self._at, self._slot_end = -1, -math.inf
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            io = self.deflector.io  # a hop, or a confirmation read in flight, finishes
            thread.join((io.retries + 1) * ((io.port.timeout or 1.0)
                                            + (io.port.write_timeout or 1.0)) + 1.0)
            if thread.is_alive():
                log.error("AOD: the spot cycle did not stop within its timeouts")
        self._slots = ()

    def stop(self) -> None:
        """Halt, switch RF off (confirmed), and restore the frequencies the channels had
        before the first cycle (confirmed)."""
        self.halt()
        self.deflector.set_rf(False)
        self._rf_on = False
        self.restore()

    def restore(self) -> None:
        """Put the channels back at the frequencies they had before the first cycle (what
        the homogeneous scan is centred on), confirmed; nothing when there is nothing to put
        back. Only with the cycle halted and RF off (the safe-off's last step, once both are
        read back off)."""
        if self._slots or self._rf_on:
            raise HardwareError("AOD: restore() needs the spot cycle halted and RF off")
        if self._restore is not None:
            self.deflector.set_frequencies_mhz(self._restore, (0.0, math.inf))
            self._restore = None

    # -- the cycle ---------------------------------------------------------------------------

    def _slots_of(self, spots_mhz: Sequence[tuple[float, float]],
                  dwell_s: Sequence[float]) -> tuple[Slot, ...]:
        spots, dwells = list(spots_mhz), list(dwell_s)
        if not spots or len(spots) != len(dwells):
            raise ValueError(f"a spot set needs one dwell per spot and at least one spot, got "
                             f"{len(spots)} spots and {len(dwells)} dwells")
        lo, hi = self.frequency_range_mhz
        slots: list[Slot] = []
        for k, ((f_x, f_y), dwell) in enumerate(zip(spots, dwells, strict=True)):
            for name, f in (("f_x", f_x), ("f_y", f_y)):
                if not (math.isfinite(f) and lo <= f <= hi):
                    raise ValueError(f"spot {k}: {name} must be in [{lo}, {hi}] MHz, got {f!r}")
            if not (math.isfinite(dwell) and dwell >= 0):
                raise ValueError(f"spot {k}: dwell must be a finite number >= 0 s, "
                                 f"got {dwell!r}")
            slots.append(((float(f_x), float(f_y)), float(dwell)))
        return tuple(slots)

    def _hop(self, f_x: float, f_y: float) -> None:
        self.deflector.io.send([f"L{self.x_channel}F{f_x:.3f}", f"L{self.y_channel}F{f_y:.3f}"])

    def _raise_failure(self) -> None:
        failure = self._failure
        if failure is not None:
            self._failure = None
            raise HardwareError(f"AOD: the spot cycle stopped: {failure}") from failure

    def _cycle(self, slots: tuple[Slot, ...]) -> None:
        """The thread: hop, dwell, ... on a deadline schedule, until halted; the requested
        confirmation read right after the hop into the first slot."""
        io = self.deflector.io
        last = len(slots) - 1
        start = self.clock()
        try:
            while True:
                for k, ((f_x, f_y), dwell) in enumerate(slots):
                    end = start + self._hop_s + dwell
                    with io.lock:
                        if self._halt.is_set():
                            return
                        self._hop(f_x, f_y)
                        self._at, self._slot_end = k, end
                        if k == last and self.cycles == 0:
                            self.first_cycle_at_s = self.clock()
                            self._first_cycle.set()
                        if k == 0 and self._request.is_set():
                            self._request.clear()
                            try:
                                self._answer = self.deflector.identified_status()
                            except BaseException as exc:  # handed to confirm()
                                self._answer = exc
                                self._answered.set()
                                return
                            self._answered.set()
                    start = end
                    if self._sleep is None:
                        if self._halt.wait(max(0.0, end - self.clock())):
                            return
                    else:  # a virtual clock, advanced by this thread alone
                        self._sleep(max(0.0, end - self.clock()))
                        if self._halt.is_set():
                            return
                self.cycles += 1
        except BaseException as exc:  # a hop failed: the driver's state is unknown
            io.mark_suspect()
            self._failure = exc
            self._answered.set()  # a confirmation waiting for this cycle: it raises now
            log.error("AOD: the spot cycle stopped: %s", exc)
