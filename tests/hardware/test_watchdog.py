"""The watchdog's heartbeat, read on a pty that timestamps every line it receives.

From before the light is first armed until the teardown has read the devices back, a line at
least every timeout_s / 3 (navctl writes one every timeout_s / 4); then ``stop``. After a
SIGKILL nothing more comes: the watchdog blanks, which is what it is there for.
"""

from __future__ import annotations

import array
import contextlib
import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest

from navctl.controller.commands.cli import main
from navctl.sim_camera.devices import PtyServer, SimCobolt, SimMPDS

NAVCTL = str(Path(sys.executable).with_name("navctl"))
SMALL = "[sim]\nwidth_px = 256\nheight_px = 192\nstart_px = [60.0, 96.0]\n"
TIMEOUT_S = 2.0
#: a thread's wake-up may come late on a loaded machine: this much on top of timeout_s / 4
SLACK_S = TIMEOUT_S / 3 - TIMEOUT_S / 4


class PtyWatchdog:
    """The far end of a watchdog's serial line: every line, with the monotonic time it came."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.lines: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        import select

        buffer = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.05)
            if not ready:
                continue
            try:
                buffer += os.read(self.master, 1024)
            except OSError:
                return
            now = time.monotonic()
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                self.lines.append((now, line.decode().strip()))

    def drained(self, timeout_s: float = 10.0) -> None:
        """Return once no byte waits on the line: every line written so far has been read
        (when the writer is dead, none can come any more)."""
        import fcntl
        import termios

        deadline = time.monotonic() + timeout_s
        pending = array.array("i", [1])
        while True:
            fcntl.ioctl(self.master, termios.FIONREAD, pending)
            if pending[0] == 0:
                return
            assert time.monotonic() < deadline, "the line was never drained"
            time.sleep(0.005)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


@pytest.fixture
def rig(tmp_path):
    laser, aod = SimCobolt(), SimMPDS()
    servers = [PtyServer(laser), PtyServer(aod)]
    watchdog = PtyWatchdog()
    (tmp_path / "rig.toml").write_text(SMALL + f'\n[watchdog]\nport = "{watchdog.path}"\n'
                                       f"timeout_s = {TIMEOUT_S}\n")
    yield laser, aod, servers, watchdog
    for server in servers:
        server.stop()
    watchdog.close()


def argv(servers, *extra: str) -> list[str]:
    return ["--strategy", "always-on", "--config", "rig.toml", "--laser-port", servers[0].path,
            "--aod-port", servers[1].path, "--period", "0.1", *extra]


def test_heartbeats_cover_the_whole_run_and_end_with_stop(capsys, rig):
    laser, _aod, servers, watchdog = rig
    assert main([*argv(servers, "--max-duration", "3", "--json")]) == 0
    deadline = time.monotonic() + 5
    while not (watchdog.lines and watchdog.lines[-1][1] == "stop") and \
            time.monotonic() < deadline:
        time.sleep(0.02)  # the reader thread's last read
    lines = watchdog.lines
    beats = [t for t, line in lines if line == "HB"]
    assert lines[-1][1] == "stop" and sum(line == "stop" for _, line in lines) == 1
    assert {line for _, line in lines} == {"HB", "stop"}
    gaps = [b - a for a, b in itertools.pairwise(beats)]
    assert max(gaps) <= TIMEOUT_S / 4 + SLACK_S, max(gaps)
    armed = next(t for t, command in laser.commands if command == "l1")
    last_read_back = laser.commands[-1][0]
    assert beats[0] < armed  # fed before the light is first armed
    assert lines[-1][0] >= last_read_back  # ... and until the devices were read back
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    (dog,) = [d for d in summary["devices"] if d["role"] == "watchdog"]
    assert dog["real"] and dog["url"] == watchdog.path and dog["identity"]["command"] == "HB"


def test_after_a_sigkill_no_heartbeat_comes(tmp_path, rig):
    laser, _aod, servers, watchdog = rig
    with subprocess.Popen([NAVCTL, *argv(servers, "--max-duration", "60")], cwd=tmp_path,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) as proc:
        deadline = time.monotonic() + 60
        armed = None
        while armed is None or sum(t > armed for t, line in watchdog.lines if line == "HB") < 2:
            assert time.monotonic() < deadline and proc.poll() is None  # two beats, armed
            armed = next((t for t, c in laser.commands if c == "l1"), None)
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        killed = time.monotonic()
    watchdog.drained()  # the writer is reaped: what it wrote is all there will ever be
    after = [line for t, line in watchdog.lines if t > killed + 0.05]
    assert after == [] and watchdog.lines and watchdog.lines[-1][1] == "HB"  # no stop either


def test_a_watchdog_port_that_cannot_be_opened_is_bad_input_with_nothing_armed(capsys,
                                                                               tmp_path):
    (tmp_path / "rig.toml").write_text('[watchdog]\nport = "/dev/ttyNOPE9"\n')
    assert main(["--strategy", "onoff", "--config", "rig.toml"]) == 2
    err = capsys.readouterr().err
    assert "/dev/ttyNOPE9" in err and len(err.strip().splitlines()) == 1
