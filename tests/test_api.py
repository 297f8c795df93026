"""The Python API runs what the commands run, and a subscriber's bug never ends a run."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

import navctl
from navctl.controller.live.events import Subscriber
from navctl.controller.live.loop import RunState
from navctl.controller.live.session import LiveRun
from navctl.controller.logs import Console
from navctl.controller.view.server import ViewServer
from navctl.hardware.errors import ConfigError
from tests.controller.helpers import small_config

DATA = Path(__file__).resolve().parent / "data"
SMALL = {"sim": {"width_px": 256, "height_px": 192, "start_px": [60.0, 96.0]}}


def test_run_returns_the_run_json_object_and_the_typed_steps(capsys):
    result = navctl.run("onoff", distance_um=10, seed=1)
    summary = result.summary()
    assert summary["outcome"] == "reached" and result.outcome is RunState.REACHED
    assert summary["steps"] == len(result.steps) > 10
    assert all(isinstance(s, navctl.Step) for s in result.steps)
    assert result.steps[-1].particle.distance_um <= 2.1
    assert summary["safe_off"]["confirmed"]
    # the command's own JSON for the same run: the same numbers
    from navctl.controller.commands.cli import main

    assert main(["--strategy", "onoff", "--distance", "10", "--seed", "1", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["T_s"] == summary["T_s"] and printed["steps"] == summary["steps"]


def test_run_takes_a_config_object_or_a_file_and_the_settings_override_it(tmp_path):
    config = navctl.load_config(distance_um=8.0)
    assert config.target.distance_um == 8.0
    result = navctl.run("onoff", config, seed=2)
    assert result.outcome is RunState.REACHED
    assert abs(result.target_um[0] - result.start_um[0] - 8.0) < 1e-9
    rig = tmp_path / "rig.toml"
    rig.write_text("[target]\ndistance_um = 6.0\n")
    result = navctl.run("onoff", rig, seed=2, distance_um=7.0)
    assert abs(result.target_um[0] - result.start_um[0] - 7.0) < 1e-9


def test_bad_input_raises_the_commands_one_line_and_an_outcome_is_a_result():
    with pytest.raises(ConfigError, match="unknown setting 'distance'"):
        navctl.run("onoff", distance=10)
    with pytest.raises(ConfigError, match=r"--alpha0 '0.0': must be greater than 0"):
        navctl.run("onoff", alpha0_deg=0.0)
    with pytest.raises(ConfigError, match="unknown strategy"):
        navctl.run("fast")
    result = navctl.run("onoff", laser_port="loop://")  # answers nothing: a fault at connect
    assert result.outcome is RunState.FAULT and "connect" in result.reason
    assert result.summary()["safe_off"]["aod_rf_off"] is True


def test_simulate_replay_analyze_return_what_their_commands_print(tmp_path):
    rows = navctl.simulate("onoff", alpha0_deg=[32, 63], distance_um=20, runs=40, seed=3)
    assert [r["alpha0_deg"] for r in rows] == [32.0, 63.0]
    assert {"strategy", "runs", "arrived_fraction", "T_s", "D_um"} <= set(rows[0])
    summary = navctl.replay(DATA / "run_onoff", out=str(tmp_path / "r"))
    assert summary["decisions"]["mismatched"] == 0 and summary["frames"] == 81
    frames = navctl.analyze(DATA / "drift.tif", track=True)
    assert len(frames) == 31 and frames[0]["frame"] == 0 and frames[0]["found"]


class FailsOnTheThirdStep(Subscriber):
    name = "a failing listener"

    def __init__(self) -> None:
        self.calls = 0

    def on_step(self, step, image) -> None:
        self.calls += 1
        if self.calls == 3:
            raise ZeroDivisionError("listener bug")


def test_a_subscriber_that_raises_is_dropped_with_one_line_and_the_run_ends_as_it_would(
        tmp_path, monkeypatch):
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    stderr = io.StringIO()
    console = Console(debug=False, stream=stderr)
    failing = FailsOnTheThirdStep()
    try:
        result = navctl.run("onoff", distance_um=10, seed=1, on_step=failing,
                            record=str(tmp_path / "rec"))
    finally:
        console.close()
    assert result.outcome is RunState.REACHED and failing.calls == 3
    lines = stderr.getvalue().splitlines()
    assert len(lines) == 1 and "a failing listener failed and was dropped" in lines[0], lines
    log = (Path(result.record_dir) / "navctl.log").read_text()
    assert "Traceback" in log and "ZeroDivisionError: listener bug" in log


def test_a_plain_on_step_function_that_raises_is_isolated_too():
    seen = []

    def on_step(step) -> None:
        seen.append(step.tick)
        if step.tick == 2:
            raise RuntimeError("notebook bug")

    result = navctl.run("onoff", distance_um=10, seed=1, on_step=on_step)
    assert result.outcome is RunState.REACHED and seen == [0, 1, 2]


def test_the_view_that_raises_is_dropped_and_the_run_goes_on(monkeypatch):
    server = ViewServer("127.0.0.1", 0, None)
    calls = {"n": 0}
    original = server.on_step

    def broken(step, image) -> None:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyError("a view bug")
        original(step, image)

    monkeypatch.setattr(server, "on_step", broken)
    server.start()
    try:
        run = LiveRun(small_config(target={"distance_um": 8.0}, seed=2), subscribers=[server])
        result = run.execute()
    finally:
        server.stop()
    assert result.outcome is RunState.REACHED and calls["n"] == 3


def test_import_navctl_adds_one_name_and_loads_nothing_heavy():
    code = ("import sys, navctl; heavy = [m for m in ('numpy', 'cv2', 'numba', 'pydantic') "
            "if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
