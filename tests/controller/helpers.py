"""A small simulated rig for loop tests (256 x 192 px: cheap frames, room for l = 30 µm)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from navctl.controller.config import RigConfig, load_config
from navctl.controller.live.events import StepCallback
from navctl.controller.live.loop import ControlLoop, RunResult
from navctl.controller.live.rig import Rig
from navctl.controller.live.session import LiveRun


def small(**overrides: Any) -> dict[str, Any]:
    """Config overrides for a small simulated field, merged with ``overrides`` (one level
    deep). Its targets keep 8.4 µm from the edges: the default 20 µm is for the paper's
    390 x 312 µm field and would leave little room in this one."""
    base: dict[str, Any] = {"sim": {"width_px": 256, "height_px": 192, "start_px": [60.0, 96.0]},
                            "many": {"margin_um": 8.4}}
    for key, value in overrides.items():
        if isinstance(value, dict):
            base[key] = base.get(key, {}) | value
        else:
            base[key] = value
    return base


def small_config(**overrides: Any) -> RigConfig:
    return load_config(None, small(**overrides))


def make_run(record: Path | None = None, on_step: Callable[..., Any] | None = None,
             **overrides: Any) -> LiveRun:
    """A run on the small simulated rig; ``on_step`` is a subscriber (it gets each Step)."""
    subscribers = [StepCallback(on_step, "the test's on_step")] if on_step else []
    return LiveRun(small_config(**overrides), record_root=record, subscribers=subscribers)


def run_small(record: Path | None = None, on_step: Callable[..., Any] | None = None,
              prepare: Callable[[ControlLoop, Rig], None] | None = None,
              **overrides: Any) -> tuple[RunResult, Rig]:
    """Run it to the end (the rig torn down); ``prepare`` sees the loop and the open rig
    before the loop starts (to wrap the camera, replace the strategy, ...)."""
    run = make_run(record, on_step, **overrides)
    return run.execute(prepare), run.rig


def check_policy_runs_simulates_and_replays(path: Path, distance_um: float, record: Path,
                                            capsys: Any) -> None:
    """A policy file reaches the target on the simulated rig, its recording replays every
    decision the same, and ``simulate`` takes it (every run arrives)."""
    import json

    from navctl.controller.commands.cli import main

    result, _ = run_small(record=record, strategy={"name": f"policy:{path}"},
                          target={"distance_um": distance_um}, seed=2)
    assert result.outcome.value == "reached"
    assert main(["replay", str(result.record_dir), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["decisions"]["compared"] == result.step_count > 0
    assert summary["decisions"]["mismatched"] == 0
    assert main(["simulate", "--strategy", f"policy:{path}", "--distance", f"{distance_um:g}",
                 "--runs", "64", "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["arrived_fraction"] == 1.0
