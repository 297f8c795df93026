"""SIGINT and SIGTERM at any moment of a command, once and twice, as whole processes, while
other processes keep both cores busy (CI's machine is shared).

From the moment navctl's signal guard is in place (the first thing its console script does;
before it, the interpreter is still starting and no Python code can handle a signal, see
controller/commands/__main__.py) to the teardown of the run: every case ends with exit 130
(SIGINT) or 143 (SIGTERM, or whichever came first) within 5 s of the signal, at most one line
of ``navctl: ...`` on stderr and no traceback, a run that had begun ends as
``aborted`` (never ``reached``: the signal is recorded, never raised, so it cannot be lost in a
``__del__``), and each device is either confirmed off by the run or never opened. The moments
are drawn from a seeded generator; the processes run in real time (with the laser and the AOD
on ptys, both switched on before each case) and in virtual time.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from navctl.sim_camera.devices import PtyServer, SimCobolt, SimMPDS

NAVCTL = str(Path(sys.executable).with_name("navctl"))
SMALL = "[sim]\nwidth_px = 256\nheight_px = 192\nstart_px = [60.0, 96.0]\n"
DRAWS = np.random.default_rng(20261214)
#: (first signal, seconds after start, second signal or None, gap between them)
MOMENTS = [(DRAWS.choice([signal.SIGINT, signal.SIGTERM]), float(t),
            DRAWS.choice([None, signal.SIGINT, signal.SIGTERM]), float(DRAWS.uniform(0.005, 0.3)))
           for t in [0.15, 0.25, 0.4, 0.6, 0.8, 1.0, 1.3, 1.6, 2.0, 2.5,
                     *DRAWS.uniform(0.15, 3.0, 8)]]
#: the longest from the signal to the process's exit, whatever was running
TO_EXIT_S = 5.0


@pytest.fixture(autouse=True, scope="module")
def both_cores_busy():
    """Two processes that spin for the whole module: every signal test runs on a loaded
    machine, as CI's may be."""
    spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                for _ in range(2)]
    try:
        yield
    finally:
        for spinner in spinners:
            spinner.kill()
            spinner.wait()


def guard_installed(pid: int, timeout_s: float = 30.0) -> None:
    """Wait until the process catches SIGTERM (Linux: its SigCgt mask in /proc): navctl's
    guard is then in place. Before it, no Python code runs to handle a signal (the
    interpreter is starting), and on a loaded machine that lasts longer than a fixed delay."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            return  # gone already: the test's assertions say what happened
        caught = next((int(line.split()[1], 16) for line in status.splitlines()
                       if line.startswith("SigCgt:")), 0)
        if caught & (1 << (signal.SIGTERM - 1)):
            return
        time.sleep(0.005)
    raise AssertionError("navctl never installed its signal guard")


def signalled(cmd: list[str], first: int, at_s: float, second: int | None, gap_s: float,
              cwd: Path) -> tuple[int, str, str, float]:
    """Run ``cmd``, send the signal(s) ``at_s`` after navctl's guard is in place, return
    (exit code, stdout, stderr, teardown s)."""
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          cwd=cwd) as proc:
        guard_installed(proc.pid)
        time.sleep(max(at_s - 0.15, 0.0))
        proc.send_signal(first)
        sent = time.monotonic()
        if second is not None:
            time.sleep(gap_s)
            proc.send_signal(second)
        out, err = proc.communicate(timeout=60)
    return proc.returncode, out, err, time.monotonic() - sent


def check_outcome(code: int, out: str, err: str, first: int) -> dict | None:
    assert code == (143 if first == signal.SIGTERM else 130), (code, err[-800:])
    assert "Traceback" not in err, err
    problems = [line for line in err.splitlines() if line.startswith("navctl: ")]
    assert len(problems) <= 1, err
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    if rows:  # the run had begun: it says how it ended
        assert rows[-1]["outcome"] == "aborted"
        return rows[-1]
    return None


@pytest.mark.parametrize("first, at_s, second, gap_s", MOMENTS,
                         ids=[f"{signal.Signals(f).name}@{t:.2f}s"
                              f"{'+' + signal.Signals(s).name if s else ''}"
                              for f, t, s, _ in MOMENTS])
def test_a_signal_at_any_moment_with_real_ports(tmp_path, first, at_s, second, gap_s):
    laser, aod = SimCobolt(), SimMPDS()
    laser.emitting, laser.power_w, aod.rf_on = True, 0.1, {1: True, 2: True}
    servers = [PtyServer(laser), PtyServer(aod)]
    (tmp_path / "rig.toml").write_text(SMALL)
    cmd = [NAVCTL, "--strategy", "always-on", "--laser-port", servers[0].path, "--aod-port",
           servers[1].path, "--period", "0.1", "--max-duration", "60", "--config", "rig.toml",
           "--record", "rec", "--json"]
    try:
        code, out, err, teardown_s = signalled(cmd, first, at_s, second, gap_s, tmp_path)
    finally:
        for server in servers:
            server.stop()
    summary = check_outcome(code, out, err, first)
    assert teardown_s < TO_EXIT_S  # a second signal does not hold it up
    laser_opened = bool(laser.commands)
    aod_opened = bool(aod.commands)
    if laser_opened:
        assert not laser.emitting
    if aod_opened:
        assert not any(aod.rf_on.values())
    if summary is not None:
        assert summary["safe_off"]["confirmed"] is (laser_opened and aod_opened), summary
    for done in tmp_path.glob("rec/*/summary.json"):  # a recording that began is whole
        assert json.loads(done.read_text())["outcome"] == "aborted"


@pytest.mark.parametrize("first, at_s, second, gap_s", MOMENTS[::2],
                         ids=[f"{signal.Signals(f).name}@{t:.2f}s" for f, t, _, _ in MOMENTS[::2]])
def test_a_signal_at_any_moment_in_virtual_time(tmp_path, first, at_s, second, gap_s):
    cmd = [NAVCTL, "--strategy", "mindev", "--distance", "60", "--json"]
    code, out, err, to_exit_s = signalled(cmd, first, at_s, second, gap_s, tmp_path)
    summary = check_outcome(code, out, err, first)
    assert to_exit_s < TO_EXIT_S
    if summary is not None:  # each simulated device read back off, or never opened
        report = summary["safe_off"]
        for kind, off in (("laser", report["laser_off"]), ("AOD", report["aod_rf_off"])):
            assert off is True or f"{kind}: never opened" in " ".join(report["errors"]), report


def test_a_signal_in_the_middle_of_a_long_simulation(tmp_path):
    cmd = [NAVCTL, "simulate", "--strategy", "off", "--runs", "3000", "--max-duration", "604800"]
    code, out, err, teardown_s = signalled(cmd, signal.SIGINT, 1.5, signal.SIGINT, 0.01,
                                           tmp_path)
    check_outcome(code, out, err, signal.SIGINT)
    # the simulation alone would take hours; the bound is the other signal tests' (2.0 s here
    # took 2.8 s once in CI, the machine's cores busy with the rest of the suite)
    assert teardown_s < TO_EXIT_S and out == ""
