"""Hostile and careless input, case by case: every case ends as the contract says.

Bad input: exit 2, one line on stderr naming the value, no traceback, nothing on stdout, no
device touched. A device fault at connect: exit 1 and the summary JSON, every device that was
opened switched off. Damaged recordings: what is good is kept, the damage is said.
(Signals at random moments are in test_signals.py; generated configs in test_config_fuzz.py.)
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from navctl.controller.commands.cli import main
from navctl.sim_camera.devices import PtyServer, SimCobolt, SimMPDS
from tests.controller.helpers import run_small

DATA = Path(__file__).resolve().parents[1] / "data"
SMALL = "[sim]\nwidth_px = 256\nheight_px = 192\nstart_px = [60.0, 96.0]\n"


def one_line(capsys, code: int, argv: list[str]) -> str:
    """Run navctl in-process; assert exit ``code``, one line on stderr and no traceback."""
    assert main(argv) == code
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and (code != 2 or not out.strip().startswith("{"))
    return lines[0]


# -- config values -------------------------------------------------------------------------

CONFIG_CASES = [
    ("[camera]\npixel_size_um = inf", "camera.pixel_size_um"),
    ("[camera]\npixel_size_um = 1e-9", "camera.pixel_size_um"),
    ("[sim]\nbit_depth = 12", "sim.bit_depth"),
    ("[sim]\nwidth_px = 100000\nheight_px = 100000", "sim.width_px"),
    ("[sim]\nwidth_px = 8000\nheight_px = 8000", "too large"),
    ("[sim]\nstart_px = [nan, nan]", "sim.start_px"),
    ("[sim]\nstart_px = [5000.0, 10.0]", "outside the"),
    ("[sim]\nd_r_1_s = inf", "sim.d_r_1_s"),
    ("[sim]\nd_t_um2_s = inf", "sim.d_t_um2_s"),
    ("[sim]\nthreshold_w_mm2 = inf", "sim.threshold_w_mm2"),
    ("[sim]\nmax_step_s = 1e-9", "sim.max_step_s"),
    ("[target]\ndirection_deg = inf", "target.direction_deg"),
    ("[target]\ndirection_deg = nan", "target.direction_deg"),
    ("[target]\nposition_um = [5000.0, nan]", "target.position_um"),
    ("[imaging]\ncoarse_step_px = 100000", "imaging.coarse_step_px"),
    ("[loop]\nperiod_s = inf", "loop.period_s"),
    ("[loop]\nperiod_s = 1e-9", "loop.period_s"),
    ("[loop]\nmax_duration_s = 1e308", "loop.max_duration_s"),
    ("[aod]\nchannels = [-1, 0]", "aod.channels"),
    ("[aod]\nchannels = [99]", "aod.channels"),
    ("[aod]\nchannels = [1, 1]", "distinct"),
    ("[laser]\ntimeout_s = 1e9", "laser.timeout_s"),
    ("[strategy]\nalpha0_deg = nan", "strategy.alpha0_deg"),
    ('[camera]\nsource = ""', "camera.source"),
    ("seed = -3", "seed"),
    ('[loop]\nperiod_s = "fast"', "loop.period_s"),
]


@pytest.mark.parametrize("text, key", CONFIG_CASES, ids=[c[0] for c in CONFIG_CASES])
def test_a_bad_config_value_is_one_line_naming_the_key(capsys, tmp_path, text, key):
    path = tmp_path / "c.toml"
    path.write_text(text + "\n")
    assert key in one_line(capsys, 2, ["--strategy", "onoff", "--config", str(path)])


@pytest.mark.parametrize("argv, named", [
    (["--period", "1e-9"], "--period"), (["--period", "1e308"], "--period"),
    (["--period", "inf"], "--period"), (["--max-duration", "1e308"], "--max-duration"),
    (["--distance", "1e9"], "--distance"), (["--seed", "-1"], "--seed"),
])
def test_a_flag_has_the_rule_of_its_config_key(capsys, argv, named):
    assert named in one_line(capsys, 2, ["--strategy", "onoff", *argv])


# -- cameras, files, outputs ---------------------------------------------------------------

@pytest.fixture
def files(tmp_path) -> dict[str, Path]:
    (tmp_path / "empty").mkdir()
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.full((1, 1), 200, np.uint8))
    header_only = tmp_path / "header.tif"
    tifffile.imwrite(tmp_path / "full.tif", np.full((5, 64, 64), 200, np.uint8),
                     photometric="minisblack")
    header_only.write_bytes((tmp_path / "full.tif").read_bytes()[:8])
    return {"empty": tmp_path / "empty", "text": text, "tiny": tiny, "header": header_only,
            "full": tmp_path / "full.tif"}


@pytest.mark.parametrize("which", ["/dev/null", "empty", "text", "", "tiny", "header"])
def test_a_camera_that_is_no_recording_is_one_line(capsys, files, which):
    source = files.get(which, which)
    line = one_line(capsys, 2, ["--strategy", "onoff", "--camera", str(source)])
    assert str(source) in line or "camera" in line


def test_analyze_refuses_a_1x1_image_and_a_1_px_particle_in_one_line(capsys, files):
    assert "too small" in one_line(capsys, 2, ["analyze", str(files["tiny"])])
    assert "--diameter-px" in one_line(capsys, 2, ["analyze", str(files["full"]),
                                                   "--diameter-px", "1"])


def test_a_tiff_cut_to_its_header_is_one_line_without_opencvs_own(capfd, files):
    assert main(["analyze", str(files["header"])]) == 2
    err = capfd.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "WARN" not in err and "ERROR" not in err


def test_a_multipage_tiff_cut_in_half_keeps_its_pages_and_says_so(capsys, tmp_path):
    stack = tmp_path / "stack.tif"
    for k in range(5):
        tifffile.imwrite(stack, np.full((64, 64), 100 + k, np.uint8), append=True,
                         photometric="minisblack")
    cut = tmp_path / "cut.tif"
    cut.write_bytes(stack.read_bytes()[:stack.stat().st_size // 2])
    assert main(["analyze", str(cut), "--json"]) == 2
    out, err = capsys.readouterr()
    rows = [json.loads(x) for x in out.splitlines()]
    assert 1 <= len(rows) < 5 and "truncated or damaged" in err


@pytest.mark.parametrize("command", ["replay", "plot"])
@pytest.mark.parametrize("target", ["file", "proc"])
def test_an_out_that_cannot_be_a_folder_is_one_line(capsys, tmp_path, command, target):
    run = tmp_path / "run"
    shutil.copytree(DATA / "run_onoff", run)
    out = tmp_path / "taken.txt" if target == "file" else Path("/proc/navctl-out")
    if target == "file":
        out.write_text("mine")
    assert "--out" in one_line(capsys, 2, [command, str(run), "--out", str(out)])
    assert target != "file" or out.read_text() == "mine"


@pytest.mark.parametrize("where", ["/dev/null", "/proc/x", "file"])
def test_a_record_path_that_cannot_hold_runs_is_refused_before_any_device(capsys, tmp_path,
                                                                          where):
    laser = SimCobolt()
    server = PtyServer(laser)
    path = tmp_path / "a-file" if where == "file" else Path(where)
    if where == "file":
        path.write_text("x")
    try:
        assert "--record" in one_line(capsys, 2, ["--strategy", "onoff", "--laser-port",
                                                  server.path, "--record", str(path)])
    finally:
        server.stop()
    assert laser.commands == []  # never opened


def test_aod_channels_out_of_range_are_refused_before_a_real_aod_is_opened(capsys, tmp_path):
    aod = SimMPDS()
    aod.rf_on = {1: True, 2: True}
    server = PtyServer(aod)
    path = tmp_path / "c.toml"
    path.write_text("[aod]\nchannels = [-1, 0]\n")
    try:
        one_line(capsys, 2, ["--strategy", "onoff", "--aod-port", server.path, "--config",
                             str(path)])
    finally:
        server.stop()
    assert aod.commands == [] and aod.rf_on == {1: True, 2: True}  # untouched, as it was


# -- simulate ------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, named", [
    (["--max-duration", "1e308"], "--max-duration"), (["--runs", "10000000000"], "runs"),
    (["--dt", "1e-9"], "dt"), (["--runs", "9000000", "--alpha0", *map(str, range(10, 110, 10))],
                               "memory"),
])
def test_simulate_refuses_what_cannot_run_or_fit(capsys, argv, named):
    assert named in one_line(capsys, 2, ["simulate", "--strategy", "onoff", *argv])


# -- outcomes ------------------------------------------------------------------------------

@pytest.mark.parametrize("extra, text", [
    (["--distance", "1e5"], ""), ([], "[target]\nposition_um = [5000.0, 5000.0]\n"),
    ([], "[target]\ndirection_deg = 90.0\ndistance_um = 200.0\n"),
])
def test_a_target_outside_the_field_is_bad_input_not_a_run(capsys, tmp_path, extra, text):
    path = tmp_path / "c.toml"
    path.write_text(SMALL + text)
    line = one_line(capsys, 2, ["--strategy", "onoff", "--config", str(path), "--json", *extra])
    assert "outside the camera's field" in line


def run_json(capsys, argv: list[str]) -> tuple[int, dict, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, json.loads(out.strip().splitlines()[-1]), err


def test_a_device_fault_at_connect_prints_the_summary_and_exits_1(capsys, tmp_path):
    code, summary, _ = run_json(capsys, ["--strategy", "onoff", "--laser-port", "loop://",
                                         "--json"])
    assert code == 1 and summary["outcome"] == "fault" and "connect" in summary["reason"]
    assert summary["safe_off"]["aod_rf_off"] is True  # the simulated AOD was opened: off
    assert summary["safe_off"]["laser_off"] is None  # a loopback answers nothing: unknown
    path = tmp_path / "c.toml"
    path.write_text("[aod]\nchannels = [3]\n")  # the simulated driver has 2
    code, summary, _ = run_json(capsys, ["--strategy", "onoff", "--config", str(path),
                                         "--json"])
    assert code == 1 and summary["outcome"] == "fault"
    assert set(summary["latency_ms"]) == {"p50", "p99", "max"}


def test_swapped_ports_are_said_and_both_devices_switched_off(capsys):
    laser, aod = SimCobolt(), SimMPDS()
    laser.emitting, laser.power_w, aod.rf_on = True, 0.1, {1: True, 2: True}
    servers = [PtyServer(laser), PtyServer(aod)]
    try:
        code, summary, _ = run_json(capsys, ["--strategy", "onoff", "--laser-port",
                                               servers[1].path, "--aod-port", servers[0].path,
                                               "--json"])
    finally:
        for server in servers:
            server.stop()
    assert code == 1 and "swapped" in summary["reason"]
    assert summary["safe_off"]["confirmed"]
    assert not laser.emitting and not any(aod.rf_on.values())
    sent = [c for _, c in laser.commands]  # the AOD driver's 'q' first, then the laser's own
    assert "l0" in sent and "l1" not in sent and "@cob1" not in sent


def test_analyze_into_a_closed_pipe_exits_quietly(tmp_path):
    frames = tmp_path / "many.tif"
    tifffile.imwrite(frames, np.full((400, 32, 32), 200, np.uint8), photometric="minisblack")
    navctl = Path(sys.executable).with_name("navctl")
    proc = subprocess.run(f"'{navctl}' analyze '{frames}' --json | head -n 1", shell=True,
                          capture_output=True, text=True, timeout=60)
    assert proc.stdout.count("\n") == 1 and proc.stderr == ""


# -- damaged recordings ----------------------------------------------------------------------

@pytest.fixture
def run_dir(tmp_path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(DATA / "run_onoff", run)
    return run


@pytest.mark.parametrize("damage", ["garbage", "array", "binary"])
@pytest.mark.parametrize("command", ["replay", "plot", "calibrate orientation"])
def test_a_damaged_run_json_is_one_line(capsys, run_dir, damage, command):
    content = {"garbage": b"{not json", "array": b"[1, 2, 3]", "binary": b"\xff\xfe\x00"}
    (run_dir / "run.json").write_bytes(content[damage])
    assert "run.json" in one_line(capsys, 2, [*command.split(), str(run_dir)])


def replay_of(capsys, run: Path) -> dict:
    assert main(["replay", str(run), "--json"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_one_garbage_line_in_the_steps_loses_only_that_line(capsys, run_dir):
    lines = (run_dir / "steps.jsonl").read_bytes().splitlines(keepends=True)
    lines[10] = b"\x8f#garbage\xfe\n"
    (run_dir / "steps.jsonl").write_bytes(b"".join(lines))
    summary = replay_of(capsys, run_dir)
    assert summary["bad_step_lines"] == 1 and summary["frames"] == 80


def test_steps_that_are_all_garbage_are_one_and_the_same_line_for_replay_and_plot(capsys,
                                                                                  run_dir):
    (run_dir / "steps.jsonl").write_bytes(b"garbage\n\xff\xfe\n[1]\n")
    assert "no readable steps (3 damaged" in one_line(capsys, 2, ["replay", str(run_dir)])
    assert "no readable steps (3 damaged" in one_line(capsys, 2, ["plot", str(run_dir)])


@pytest.mark.parametrize("how", ["junk", "truncated"])
def test_a_junk_or_truncated_frame_of_an_old_run_counts_as_damaged(capsys, tmp_path, how):
    run = tmp_path / "run"
    shutil.copytree(DATA / "run_onoff_v1", run)  # one TIFF a tick, as earlier navctl wrote
    frame = run / "frames" / "000020.tif"
    frame.write_bytes(b"junk" if how == "junk" else frame.read_bytes()[:200])
    summary = replay_of(capsys, run)
    assert summary["decisions"]["damaged_frames"] == 1 and summary["frames"] == 80


def test_a_cut_frame_file_keeps_its_good_planes_and_counts_the_rest(capsys, run_dir):
    (file,) = run_dir.glob("frames-*.ome.tif")
    data = file.read_bytes()
    file.write_bytes(data[:len(data) - 30 * 56 * 56])  # the last 30 or so planes cut off
    summary = replay_of(capsys, run_dir)
    decisions = summary["decisions"]
    lost = decisions["damaged_frames"] + decisions["missing_frames"]
    assert 25 <= lost <= 35 and summary["frames"] == 81 - lost == summary["found"]
    assert decisions["mismatched"] == 0  # every plane before the cut decides as recorded


def test_after_a_gap_of_deleted_frames_replay_finds_the_particle_again(capsys, tmp_path):
    result, _ = run_small(record=tmp_path / "rec", loop={"max_duration_s": 35.0},
                          strategy={"name": "always-on"}, seed=3)
    run = Path(result.record_dir)
    lines = [json.loads(line) for line in (run / "steps.jsonl").read_text().splitlines()]
    for line in lines[10:50]:  # 20 s of frames lost: it moved ~20 px meanwhile
        line["frame_plane"] += 10_000  # a plane the file does not have
    (run / "steps.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    summary = replay_of(capsys, run)
    assert summary["decisions"]["missing_frames"] == 40
    assert summary["found"] == summary["frames"] == result.step_count - 40


@pytest.mark.parametrize("what", ["png", "binary", "summary"])
def test_plot_of_a_file_it_cannot_plot_is_one_line_saying_what_it_reads(capsys, tmp_path,
                                                                      run_dir, what):
    path = {"png": tmp_path / "image.png", "binary": tmp_path / "blob.bin",
            "summary": run_dir / "summary.json"}[what]
    if what == "png":
        cv2.imwrite(str(path), np.full((32, 32), 200, np.uint8))
    elif what == "binary":
        path.write_bytes(bytes(range(256)))
    line = one_line(capsys, 2, ["plot", str(path), "--out", str(tmp_path / "plots")])
    assert "navctl plot reads" in line


def test_calibrate_orientation_reads_a_recording_of_a_free_particle(capsys, tmp_path):
    from navctl.sim_camera.render import CameraModel, ParticleView, Renderer

    renderer = Renderer(CameraModel(96, 96), rng=np.random.default_rng(2))
    frames = [renderer.render([ParticleView(48 + 0.2 * k, 48.0, 0.05 * k, 0.02 * k)])
              for k in range(60)]
    path = tmp_path / "free.tif"
    tifffile.imwrite(path, np.stack(frames), photometric="minisblack")
    out = tmp_path / "orientation.json"
    assert main(["calibrate", "orientation", str(path), "--pixel-size-um", "0.305",
                 "--period", "0.5", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert 0.5 < summary["in_plane_p_px"] < 3.0 and out.is_file()
    tifffile.imwrite(tmp_path / "short.tif", np.stack(frames[:3]), photometric="minisblack")
    assert "needs at least 50" in one_line(capsys, 2, ["calibrate", "orientation",
                                                        str(tmp_path / "short.tif")])
