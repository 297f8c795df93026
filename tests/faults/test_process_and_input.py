"""Process faults (SIGKILL) and the bad-input table of the fault matrix.

SIGINT and SIGTERM (exit 130 and 143, safe-off confirmed and logged) are in
tests/controller/test_cli_run.py::test_signals_end_the_run_safely.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import tifffile

try:
    import bioio
except ImportError:  # the dev extra has it; without it the tifffile checks stand alone
    bioio = None

from navctl.controller.commands.cli import main
from navctl.controller.live.loop import RunState
from navctl.controller.live.recording import FRAME_QUEUE, read_steps
from navctl.sim_camera.devices import PtyServer, SimCobolt
from navctl.sim_camera.render import ParticleView
from tests.controller.helpers import run_small

SMALL_RIG = "[sim]\nwidth_px = 256\nheight_px = 192\nstart_px = [60.0, 96.0]\n"


def test_sigkill_leaves_a_recording_readable_up_to_the_last_full_tick(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text(SMALL_RIG)
    cmd = [sys.executable, "-m", "navctl.controller.commands", "--strategy", "onoff", "--realtime",
           "--period", "0.05", "--config", str(rig), "--record", str(tmp_path / "rec")]
    with subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          env=os.environ | {"PYTHONUNBUFFERED": "1"}) as proc:
        deadline = time.monotonic() + 60
        steps_file = None
        while time.monotonic() < deadline:
            found = list((tmp_path / "rec").glob("*/steps.jsonl"))
            if found and len(found[0].read_text().splitlines()) >= 40:
                steps_file = found[0]
                break
            time.sleep(0.02)
        assert steps_file is not None, "the run did not start"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    run_dir = steps_file.parent
    header = json.loads((run_dir / "run.json").read_text())  # complete: written atomically
    assert header["config"]["strategy"]["name"] == "onoff"
    steps = read_steps(run_dir)  # a torn last line, if any, is skipped
    assert len(steps) >= 40 and steps[0].tick == 0
    for a, b in itertools.pairwise(steps):  # every tick once, in order; a deadline skipped (a
        assert b.tick > a.tick  # tick that overran on a loaded machine) is counted as such
        assert b.tick == a.tick + 1 or b.overruns > a.overruns, (a.tick, b.tick)
    planes = {}
    for file in run_dir.glob("frames-*.ome.tif"):  # every file an OME-TIFF, killed or not
        with tifffile.TiffFile(file) as tif:
            assert tif.is_ome
            planes[file.name] = len(tif.pages)
            assert len(tif.series[0].pages) == len(tif.pages)  # the XML counts what is there
        if bioio is not None:  # and napari's reader opens it with every plane on disk
            assert planes[file.name] == bioio.BioImage(file).dims.T
    missing = [s.tick for s in steps
               if s.frame_ref is None or s.frame_ref[1] >= planes.get(s.frame_ref[0], 0)]
    # at most the frames still queued for the writer (FRAME_QUEUE) and the one in flight,
    # all at the end: every frame before them is on disk, whole
    assert missing == [s.tick for s in steps[len(steps) - len(missing):]]
    assert len(missing) <= FRAME_QUEUE + 1
    assert not (run_dir / "summary.json").exists()
    # The crashed run still replays, decision for decision, and counts the lost frames.
    assert main(["replay", str(run_dir), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["decisions"]["missing_frames"] == len(missing)
    assert summary["decisions"]["mismatched"] == 0


def test_a_laser_that_starts_refusing_mid_run_gives_one_line_per_problem(capsys, tmp_path):
    """Through the command line and a real serial port: the laser answers ``Syntax error`` from
    about a second into the run. Exit 1, the AOD confirmed off, the laser reported unknown, and
    on stderr one line per problem besides the summary: no traceback."""
    laser = SimCobolt()
    server = PtyServer(laser)
    rig = tmp_path / "rig.toml"
    rig.write_text(SMALL_RIG)
    timer = threading.Timer(1.0, laser.set_fault, args=("syntax",))
    try:
        timer.start()
        code = main(["--strategy", "always-on", "--laser-port", server.path, "--period", "0.1",
                     "--max-duration", "20", "--config", str(rig), "--json",
                     "--record", str(tmp_path / "rec")])
    finally:
        timer.cancel()
        server.stop()
    out, err = capsys.readouterr()
    summary = json.loads(out.strip().splitlines()[-1])
    assert code == 1 and summary["outcome"] == "fault" and "Syntax error" in summary["reason"]
    assert summary["safe_off"]["aod_rf_off"] is True and not summary["safe_off"]["confirmed"]
    assert "Traceback" not in err
    problems = [line for line in err.splitlines() if line.startswith("navctl: ")]
    assert 1 <= len(problems) <= 2, err
    assert "NOT CONFIRMED OFF" in err  # the summary table says what the light did
    log = next((tmp_path / "rec").glob("*/navctl.log")).read_text()
    assert "Traceback" in log and "safe-off: laser emission off failed" in log


def test_two_touching_particles_are_blanked_not_steered_as_one():
    count = {"n": 0}

    def touch(loop, rig):
        original = rig.camera.grab

        def with_a_neighbour_touching(timeout_s=None):
            frame = original(timeout_s)
            count["n"] += 1
            if count["n"] <= 12:
                return frame
            x, y = rig.sim.position_px  # a second particle right beside it: one blob of two
            views = [rig.sim.view(), ParticleView(x + 13.0, y, 1.0)]
            return type(frame)(rig.sim.renderer.render(views), frame.index, frame.timestamp_s)

        loop.camera.grab = with_a_neighbour_touching

    steps: list = []
    result, rig = run_small(on_step=steps.append, prepare=touch,
                            strategy={"name": "always-on"}, loop={"lost_timeout_s": 3.0})
    assert result.outcome is RunState.LOST
    touching = steps[11:]
    assert touching and all(s.intensity_w_mm2 == 0.0 for s in touching)
    assert not rig.sim.laser.emitting and not any(rig.sim.aod.rf_on.values())


@pytest.fixture
def junk(tmp_path) -> Path:
    path = tmp_path / "junk.tif"
    path.write_text("not an image")
    return path


BAD_INPUT = [
    (["--strategy", "fast"], "unknown strategy 'fast'; choose one of: onoff"),
    (["--strategy", "onoff", "--alpha0", "0"], "--alpha0 '0': must be greater than 0"),
    (["--strategy", "onoff", "--alpha0", "180.5"], "--alpha0 '180.5': must be less than or equal"),
    (["--strategy", "onoff", "--distance", "-30"], "--distance '-30': must be greater than 0"),
    (["--strategy", "onoff", "--period", "0"], "--period '0': must be greater than or equal"),
    (["--strategy", "onoff", "--period", "-0.5"], "--period '-0.5': must be greater than or"),
    (["simulate", "--strategy", "onoff", "--runs", "0"], "must be a whole number in [1,"),
    (["--strategy", "onoff", "--config", "{tmp}/missing.toml"], "does not exist"),
    (["--strategy", "onoff", "--config", "{tmp}"], "is a folder; give a file"),
    (["--strategy", "onoff", "--config", "{typo}"], "unknown key 'loop.perod_s'"),
    (["--strategy", "onoff", "--laser-port", "/dev/ttyNOPE0"], "'/dev/ttyNOPE0'"),
    (["--strategy", "onoff", "--aod-port", "/dev/ttyNOPE1"], "'/dev/ttyNOPE1'"),
    (["analyze", "{junk}"], "not a TIFF image"),
    (["replay", "{junk}"], "not a TIFF image"),
]


@pytest.mark.parametrize("argv, message", BAD_INPUT, ids=[" ".join(a) for a, _ in BAD_INPUT])
def test_bad_input_exits_2_with_one_line_naming_the_value(capsys, tmp_path, junk, argv,
                                                         message):
    typo = tmp_path / "typo.toml"
    typo.write_text("[loop]\nperod_s = 0.5\n")
    argv = [a.format(tmp=tmp_path, typo=typo, junk=junk) for a in argv]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], err
    assert "Traceback" not in err and not out.startswith("{")


def test_a_busy_port_exits_2_and_names_it(capsys):
    from navctl.hardware.serial_port import SerialSettings, open_port

    server = PtyServer(SimCobolt())
    holder = open_port(SerialSettings(url=server.path))
    try:
        assert main(["--strategy", "onoff", "--laser-port", server.path]) == 2
        err = capsys.readouterr().err
        assert server.path in err and "cannot open serial port" in err
    finally:
        holder.close()
        server.stop()


def test_when_one_port_is_bad_the_device_already_opened_is_left_off_and_released(capsys):
    """The laser opens (and is switched off at connect, though it woke up emitting); the AOD
    port does not exist: exit 2, the laser is off and its port free again."""
    from navctl.hardware.serial_port import SerialSettings, open_port

    laser = SimCobolt(sim_fault="emitting")
    server = PtyServer(laser)
    try:
        assert laser.emitting
        code = main(["--strategy", "onoff", "--laser-port", server.path,
                     "--aod-port", "/dev/ttyNOPE1"])
        assert code == 2 and "/dev/ttyNOPE1" in capsys.readouterr().err
        assert not laser.emitting
        assert [c for _, c in laser.commands][:3] == ["@cobas 0", "l0", "p 0"]
        open_port(SerialSettings(url=server.path)).close()  # released: opens again
    finally:
        server.stop()


@pytest.mark.parametrize("debug", [False, True])
def test_a_bug_outside_the_loop_is_one_line_naming_it_and_its_traceback(
        capsys, tmp_path, monkeypatch, debug):
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))

    def broken(args):
        raise RuntimeError("boom")

    monkeypatch.setattr("navctl.controller.commands.analyze.main", broken)
    assert main(["analyze", "x.tif"] + (["--debug"] if debug else [])) == 1
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert "internal error (a bug): RuntimeError: boom" in last
    if debug:  # the whole traceback on stderr
        assert "Traceback" in err
    else:
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1
        trace = Path(last.rsplit("the traceback is in ", 1)[1].rstrip(")"))
        assert trace.parent == tmp_path and "RuntimeError: boom" in trace.read_text()
