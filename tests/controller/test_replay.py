"""Replay of every kind of recording, and plots."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from navctl.controller.commands.cli import main
from navctl.controller.live.recording import read_steps
from navctl.sim_camera.render import CameraModel, ParticleView, Renderer
from tests.controller.helpers import run_small
from tests.data import make_recordings

DATA = Path(__file__).resolve().parents[1] / "data"


def replay(capsys, *argv: str) -> tuple[int, dict]:
    code = main(["replay", *argv, "--json"])
    out = capsys.readouterr().out
    return code, json.loads(out.strip().splitlines()[-1])


@pytest.fixture(params=["run_onoff", "run_onoff_v1"])
def committed_run(tmp_path, request) -> Path:
    """The committed run as navctl records today, and one recorded by an earlier navctl
    (run_onoff_v1, frozen: untyped steps, no devices in run.json) that must still replay."""
    run = tmp_path / request.param
    shutil.copytree(DATA / request.param, run)
    return run


def test_the_committed_run_replays_with_every_decision_and_position(capsys, committed_run):
    code, summary = replay(capsys, str(committed_run))
    steps = read_steps(committed_run)
    assert code == 0
    assert summary["frames"] == summary["found"] == len(steps) == 81
    assert summary["decisions"] == {"compared": 81, "mismatched": 0, "approximate": 0,
                                    "missing_frames": 0, "damaged_frames": 0,
                                    "differences": []}
    assert summary["bad_step_lines"] == 0 and "damage" not in summary
    rows = Path(summary["trajectory"]).read_text().splitlines()
    header = rows[0].split(",")
    for step, row in zip(steps, rows[1:], strict=True):
        values = dict(zip(header, row.split(","), strict=True))
        # the committed frames were analysed on another machine: equal up to rounding
        assert float(values["x_px"]) == pytest.approx(step.particle.x_px, abs=1e-9)
        assert float(values["y_px"]) == pytest.approx(step.particle.y_px, abs=1e-9)
    recorded = json.loads((committed_run / "summary.json").read_text())
    assert summary["S_um"] == pytest.approx(recorded["S_um"], rel=1e-9)
    assert summary["D_um"] == pytest.approx(recorded["D_um"], rel=1e-9)
    assert summary["E_J_mm2"] == pytest.approx(recorded["E_J_mm2"], rel=1e-9)


def test_an_altered_threshold_changes_decisions_and_says_which(capsys, committed_run):
    code, summary = replay(capsys, str(committed_run), "--threshold", "0.45")
    assert code == 0 and summary["decisions"]["mismatched"] > 0
    first = summary["decisions"]["differences"][0]
    assert {"tick", "recorded_v_um_s", "replayed_v_um_s", "recorded", "replayed"} <= set(first)
    assert first["recorded_v_um_s"] != first["replayed_v_um_s"] and "phi" in first["replayed"]
    main(["replay", str(committed_run), "--threshold", "0.45"])
    text = capsys.readouterr().out
    assert f"{summary['decisions']['mismatched']} differ" in text and "tick" in text


@pytest.mark.parametrize("frames", ["roi", "full"])
def test_a_fresh_recording_replays_with_zero_mismatches(capsys, tmp_path, frames):
    result, _ = run_small(record=tmp_path, loop={"max_duration_s": 30.0},
                        recording={"frames": frames}, strategy={"name": "mindev"}, seed=8)
    code, summary = replay(capsys, result.record_dir)
    assert code == 0 and summary["decisions"]["compared"] == result.step_count
    assert summary["decisions"]["mismatched"] == 0


def test_a_foreign_tiff_with_a_known_path_gives_the_right_s(capsys, tmp_path):
    code, summary = replay(capsys, str(DATA / "drift.tif"), "--pixel-size-um", "0.305",
                           "--period", "0.5", "--out", str(tmp_path / "out"))
    step = math.hypot(*make_recordings.DRIFT_STEP_PX) * 0.305
    assert code == 0 and summary["frames"] == summary["found"] == 31
    assert summary["S_um"] == pytest.approx(make_recordings.DRIFT_FRAMES * step, rel=0.03)
    assert summary["D_um"] < 0.05  # a straight line
    assert summary["T_s"] is None and "decisions" not in summary
    assert (tmp_path / "out" / "trajectory.csv").is_file()


def test_a_foreign_avi_with_a_known_path_gives_the_right_s(capsys, tmp_path):
    renderer = Renderer(CameraModel(160, 120, pixel_size_um=0.5), rng=np.random.default_rng(1))
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 2.0, (160, 120), False)
    for k in range(20):  # 2 px per frame along a diagonal
        writer.write(renderer.render([ParticleView(40 + 1.2 * k, 40 + 1.6 * k, 0.9, 0.0)]))
    writer.release()
    code, summary = replay(capsys, str(path), "--pixel-size-um", "0.5")
    assert code == 0 and summary["found"] == 20
    assert summary["S_um"] == pytest.approx(19 * 2.0 * 0.5, rel=0.1)  # MJPG adds a little


def test_plots_of_a_run_a_replay_and_a_sweep(capsys, tmp_path, committed_run):
    assert main(["plot", str(committed_run)]) == 0
    written = [Path(p) for p in capsys.readouterr().out.split()]
    assert {p.name for p in written} == {"trajectory.png", "decisions.png"}
    main(["replay", str(committed_run)])
    capsys.readouterr()
    assert main(["plot", str(committed_run / "replay" / "trajectory.csv")]) == 0
    written += [Path(p) for p in capsys.readouterr().out.split()]
    sweep = tmp_path / "sweep.jsonl"
    assert main(["simulate", "--strategy", "onoff", "--alpha0", "32", "63", "90",
                 "--runs", "8", "--json"]) == 0
    sweep.write_text(capsys.readouterr().out)
    assert main(["plot", str(sweep)]) == 0
    sweep_plots = [Path(p) for p in capsys.readouterr().out.split()]
    assert {p.name for p in sweep_plots} == {"merit_vs_alpha0.png", "fingerprint.png"}
    for png in written + sweep_plots:
        data = png.read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 10_000, png


@pytest.mark.parametrize("command", ["replay", "plot"])
def test_bad_paths_exit_2(capsys, tmp_path, command):
    assert main([command, str(tmp_path / "nothing")]) == 2
    junk = tmp_path / "junk.txt"
    junk.write_text("hello")
    assert main([command, str(junk)]) == 2
    err = capsys.readouterr().err
    assert err.count("navctl: error") == 2 and "Traceback" not in err
