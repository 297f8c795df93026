"""``navctl run``: the contract's JSON, exit codes, bad input, and signals in a subprocess."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tifffile

from navctl.controller.commands.cli import main


@pytest.fixture
def small_rig(tmp_path) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text("[sim]\nwidth_px = 256\nheight_px = 192\nstart_px = [60.0, 96.0]\n")
    return path


def run(capsys, *argv: str) -> tuple[int, dict | None, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    lines = [line for line in out.splitlines() if line.startswith("{")]
    return code, json.loads(lines[-1]) if lines else None, err


def test_navctl_strategy_is_navctl_run_and_prints_the_contract(capsys, small_rig):
    code, summary, err = run(capsys, "--strategy", "onoff", "--config", str(small_rig),
                             "--max-duration", "20", "--json")
    assert code == 0 and summary["outcome"] == "timeout"
    for key in ("outcome", "T_s", "D_um", "E_J_mm2", "S_um", "steps", "overruns", "latency_ms",
                "record_dir"):
        assert key in summary
    assert set(summary["latency_ms"]) >= {"p50", "p99", "max"}
    assert summary["safe_off"]["confirmed"] is True
    assert "laser and AOD" in err and "off, read back" in err
    code2, summary2, _ = run(capsys, "run", "--strategy", "onoff", "--config", str(small_rig),
                             "--max-duration", "20", "--json")
    assert code2 == 0 and summary2["steps"] == summary["steps"]  # same seed, same run


def test_reaching_the_target_exits_0_with_t(capsys, small_rig):
    code, summary, _ = run(capsys, "--strategy", "onoff", "--config", str(small_rig),
                           "--distance", "10", "--seed", "4", "--json")
    assert code == 0 and summary["outcome"] == "reached" and summary["T_s"] > 0


def test_a_particle_that_is_never_seen_exits_1(capsys, tmp_path):
    blank = tmp_path / "blank.tif"
    tifffile.imwrite(blank, np.full((20, 96, 128), 200, np.uint8), photometric="minisblack")
    code, summary, _ = run(capsys, "--strategy", "onoff", "--camera", str(blank), "--json")
    assert code == 1 and summary["outcome"] == "lost"


@pytest.mark.parametrize("argv, named", [
    (["--strategy", "onoff", "--max-duration", "0"], "--max-duration '0': must be greater than 0"),
    (["--strategy", "onoff", "--camera", "/no/such/video.avi"], "not sim, opencv:N"),
    (["--strategy", "onoff", "--camera", "opencv:x"], "opencv:N"),
])
def test_bad_run_flags_exit_2_with_one_line(capsys, argv, named):
    """The run's own flags; the common bad-input table is tests/faults/test_process_and_input."""
    code, summary, err = run(capsys, *argv)
    assert code == 2 and summary is None
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and named in lines[0] and "Traceback" not in err


def test_a_target_outside_the_field_is_one_line_and_exit_2(capsys, small_rig):
    """Known only once the particle is found (the devices are open then, the light never
    armed): bad input all the same, one line, no summary table and no JSON."""
    code, summary, err = run(capsys, "--strategy", "onoff", "--config", str(small_rig),
                             "--distance", "300", "--json")
    assert code == 2 and summary is None
    (line,) = err.strip().splitlines()
    assert "outside the camera's field" in line


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signals_end_the_run_safely(tmp_path, sig, code):
    rig_toml = tmp_path / "rig.toml"
    rig_toml.write_text("[sim]\nwidth_px = 256\nheight_px = 192\nstart_px = [60.0, 96.0]\n")
    cmd = [sys.executable, "-m", "navctl.controller.commands", "--strategy", "always-on",
           "--realtime", "--period", "0.1", "--config", str(rig_toml), "--record",
           str(tmp_path / "rec"), "--json"]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          env=os.environ | {"PYTHONUNBUFFERED": "1"}) as proc:
        deadline = time.monotonic() + 60
        steps: list[Path] = []
        while time.monotonic() < deadline:
            steps = list((tmp_path / "rec").glob("*/steps.jsonl"))
            if steps and len(steps[0].read_text().splitlines()) >= 3:
                break
            time.sleep(0.05)
        assert steps, "the run did not start"
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == code, err[-500:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["outcome"] == "aborted" and summary["safe_off"]["confirmed"], summary
    run_dir = steps[0].parent
    assert json.loads((run_dir / "summary.json").read_text())["outcome"] == "aborted"
    log = (run_dir / "navctl.log").read_text()
    assert "safe-off: AOD RF off True, laser off True" in log


def test_a_run_with_real_devices_records_in_the_data_folder_unless_told_not_to(
        capsys, small_rig, tmp_path, monkeypatch):
    """A pty laser and AOD (real drivers, real serial ports) and no --record: the run is kept
    under runs/ in the working directory; --no-record keeps nothing and the summary says so;
    --record alone uses [record] root; with every device simulated nothing is kept unasked."""
    from navctl.sim_camera.devices import PtyServer, SimCobolt, SimMPDS

    monkeypatch.chdir(tmp_path)
    laser, aod = PtyServer(SimCobolt()), PtyServer(SimMPDS())
    ports = ["--laser-port", laser.path, "--aod-port", aod.path]
    base = ["--strategy", "off", "--config", str(small_rig), "--period", "0.1",
            "--max-duration", "0.5", "--json"]
    try:
        code, summary, err = run(capsys, *base, *ports)
        assert code == 0 and summary["record_dir"] is not None
        (kept,) = (tmp_path / "runs").iterdir()
        assert Path(summary["record_dir"]).resolve() == kept.resolve()
        assert (kept / "summary.json").is_file() and list(kept.glob("frames-*.ome.tif"))
        code, summary, err = run(capsys, *base, *ports, "--no-record")
        assert code == 0 and summary["record_dir"] is None
        assert "none (--no-record)" in err
        assert len(list((tmp_path / "runs").iterdir())) == 1
    finally:
        laser.stop()
        aod.stop()
    code, summary, err = run(capsys, *base)
    assert summary["record_dir"] is None and "add --record" in err
    small_rig.write_text(small_rig.read_text() + '[record]\nroot = "data"\n')
    code, summary, err = run(capsys, *base, "--record")
    assert Path(summary["record_dir"]).parent.resolve() == (tmp_path / "data").resolve()
    assert len(list((tmp_path / "runs").iterdir())) == 1
