"""The closed loop on the simulated rig: outcomes, the deadline schedule, every exit path safe."""

from __future__ import annotations

import json
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import tifffile

from navctl.controller.live.loop import RunState
from navctl.controller.live.recording import read_steps
from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate
from navctl.hardware.errors import CameraTimeoutError
from navctl.hardware.protocols import Frame
from navctl.sim_camera.devices import Fault
from tests.controller.helpers import make_run, run_small


def assert_safe(rig, result) -> None:
    """Laser and AOD off, confirmed by the simulated devices themselves."""
    assert rig.sim is not None
    assert not rig.sim.laser.emitting, "laser left emitting"
    assert not any(rig.sim.aod.rf_on.values()), "AOD RF left on"
    assert result.safe_off is not None


@pytest.mark.parametrize("name", ["onoff", "linscl", "mindev"])
def test_every_controlled_strategy_reaches_the_target(name):
    result, rig = run_small(strategy={"name": name}, target={"distance_um": 20.0}, seed=2)
    assert result.outcome is RunState.REACHED, result.reason
    assert result.time_to_target_s is not None and result.time_to_target_s > 20 / 0.3
    assert result.safe_off.confirmed
    assert_safe(rig, result)
    x, y = rig.sim.position_px
    start = np.array(result.start_um)
    target = np.array(result.target_um)
    assert np.hypot(*(target - start)) == pytest.approx(20.0)
    assert math.hypot(x * 0.305 - target[0], y * 0.305 - target[1]) <= 2.1 + 0.3


def _closed_loop_times(seeds: list[int]) -> list[float | None]:
    out = []
    for seed in seeds:
        result, _ = run_small(strategy={"name": "onoff"}, target={"distance_um": 20.0},
                              seed=seed)
        out.append(result.time_to_target_s if result.outcome is RunState.REACHED else None)
    return out


def test_closed_loop_mean_time_agrees_with_the_ensemble():
    """50 closed-loop OnOff 63 runs (rendered images, real imaging, simulated devices) against
    600 ensemble runs of the same physics, at l = 20 µm (shorter than the paper's 30 µm to
    keep the suite fast; the comparison is the same). The runs go to two fresh (spawned)
    processes, one per core; each run is seeded, so the result does not depend on how they
    are shared."""
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        times = [t for batch in pool.map(_closed_loop_times, [list(range(0, 50, 2)),
                                                              list(range(1, 50, 2))])
                 for t in batch]
    assert all(t is not None for t in times)
    ensemble = simulate([Condition("onoff", 63, 20)], EnsembleSettings(runs=600), seed=1)[0]
    ours, theirs = np.array(times), ensemble.merit.time_s
    se = math.hypot(ours.std(ddof=1) / math.sqrt(len(ours)),
                    theirs.std(ddof=1) / math.sqrt(len(theirs)))
    assert abs(ours.mean() - theirs.mean()) < 3 * se, (ours.mean(), theirs.mean(), se)


class SlowCamera:
    """Wraps a camera; grabbing at tick k takes ``work[k]`` seconds of the clock."""

    def __init__(self, inner, clock, work):
        self.inner, self.clock, self.work = inner, clock, work
        self.grabs: list[float] = []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def grab(self, timeout_s=None):
        self.grabs.append(self.clock())
        self.clock.sleep(self.work.get(len(self.grabs) - 2, 0.0))  # grab 0 is the acquisition
        return self.inner.grab(timeout_s)


def test_ticks_follow_the_deadline_schedule_and_overruns_skip_deadlines():
    cameras = []

    def slow(loop, rig):
        cameras.append(SlowCamera(rig.camera, rig.clock, {3: 0.2, 6: 0.8}))  # tick 6 overruns
        loop.camera = cameras[0]

    result, rig = run_small(prepare=slow, loop={"max_duration_s": 10.0})
    camera = cameras[0]
    assert result.overruns == 1
    starts = [t - camera.grabs[1] for t in camera.grabs[1:]]
    # tick 6 starts at 3.0 s and works until 3.8 s: deadline 7 (3.5 s) is skipped, tick 8
    # starts on its own deadline, 4.0 s; the 0.2 s of work in tick 3 delays nothing
    expected = [0.5 * k for k in range(7)] + [0.5 * k for k in range(8, 21)]
    assert starts == pytest.approx(expected)
    assert result.outcome is RunState.TIMEOUT and result.step_count == 20
    assert_safe(rig, result)


def test_a_timeout_is_a_normal_end_and_safe():
    result, rig = run_small(loop={"max_duration_s": 30.0})
    assert result.outcome is RunState.TIMEOUT and result.step_count == 61
    assert result.elapsed_s == pytest.approx(30.0) and result.time_to_target_s is None
    assert_safe(rig, result)


class Boom:
    name = "boom"
    uses_alpha0 = True

    def __init__(self, at: int, result=None):
        self.calls, self.at = 0, at
        self.result = RuntimeError("strategy failed") if result is None else result

    def speed_one(self, *args):
        self.calls += 1
        if self.calls == self.at:
            if isinstance(self.result, BaseException):
                raise self.result
            return float(self.result)
        return 0.2


@pytest.mark.parametrize("failure", [RuntimeError("strategy failed"), math.nan, -0.1])
def test_an_exception_or_a_nan_speed_in_the_strategy_ends_as_fault_and_safe(failure):
    result, rig = run_small(prepare=lambda loop, rig: setattr(
        loop, "strategy", Boom(at=10, result=failure)))
    assert result.outcome is RunState.FAULT
    assert ("strategy failed" in result.reason) or ("finite number >= 0" in result.reason)
    assert result.step_count == 9
    assert result.safe_off.confirmed
    assert_safe(rig, result)


def test_a_device_error_mid_run_ends_as_fault_and_the_aod_is_blanked():
    def fail_at_tick_20(step):
        if step.tick == 20:
            rig.sim.laser.set_fault(Fault.DISCONNECT)

    run = make_run(on_step=fail_at_tick_20, strategy={"name": "always-on"})
    rig = run.rig
    result = run.execute()
    assert result.outcome is RunState.FAULT and "device error" in result.reason
    assert not any(rig.sim.aod.rf_on.values())  # blanked although the laser is gone
    assert result.safe_off.aod_rf_off is True and result.safe_off.laser_off is None


class VanishingCamera:
    """The particle disappears from tick ``at`` on (blank frames)."""

    def __init__(self, inner, at):
        self.inner, self.at, self.count = inner, at, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def grab(self, timeout_s=None):
        frame = self.inner.grab(timeout_s)
        self.count += 1
        if self.count > self.at:
            return Frame(np.full_like(frame.image, 200), frame.index, frame.timestamp_s)
        return frame


def test_a_lost_particle_is_blanked_at_once_and_the_run_ends_lost():
    steps = []
    result, rig = run_small(
        on_step=steps.append, strategy={"name": "always-on"}, loop={"lost_timeout_s": 3.0},
        prepare=lambda loop, rig: setattr(loop, "camera", VanishingCamera(rig.camera, at=11)))
    assert result.outcome is RunState.LOST and "not seen" in result.reason
    gone = [s for s in steps if s.particle.status == "not_found"]
    assert gone and all(s.intensity_w_mm2 == 0.0 for s in gone)  # blanked at once
    assert steps[gone[0].tick - 1].intensity_w_mm2 > 0
    assert len(gone) == 6  # last seen at tick 9; unseen 10..15, and tick 15 is 3 s later
    assert_safe(rig, result)


def test_no_particle_at_the_start_ends_lost_without_switching_on():
    result, rig = run_small(
        loop={"lost_timeout_s": 2.0},
        prepare=lambda loop, rig: setattr(loop, "camera", VanishingCamera(rig.camera, at=0)))
    assert result.outcome is RunState.LOST and "at the start" in result.reason
    assert not any(c == "l1" for _, c in rig.sim.laser.commands)


class TimingOutCamera(VanishingCamera):
    def grab(self, timeout_s=None):
        self.count += 1
        if self.count > self.at:
            self.inner.rig.sleep(timeout_s)
            raise CameraTimeoutError("no new frame within 1 s")
        return self.inner.grab(timeout_s)


def test_camera_timeouts_count_as_unseen():
    result, rig = run_small(
        strategy={"name": "always-on"}, loop={"lost_timeout_s": 3.0},
        prepare=lambda loop, rig: setattr(loop, "camera", TimingOutCamera(rig.camera, at=5)))
    assert result.outcome is RunState.LOST and "no fresh frame" in result.reason
    assert result.overruns > 0  # each 1 s wait overran the 0.5 s period
    assert_safe(rig, result)


def test_a_target_outside_the_field_is_a_usage_error():
    result, rig = run_small(target={"distance_um": 200.0})
    assert result.outcome is RunState.FAULT and "outside the camera's field" in result.usage_error
    assert not any(c == "l1" for _, c in rig.sim.laser.commands)


def test_the_recording_holds_every_step_and_frame(tmp_path):
    result, _ = run_small(record=tmp_path, loop={"max_duration_s": 20.0})
    run_dir = next(tmp_path.iterdir())
    assert result.record_dir == str(run_dir)
    header = json.loads((run_dir / "run.json").read_text())
    assert header["config"]["strategy"]["name"] == "onoff" and "versions" in header
    assert header["start"]["target_um"] == pytest.approx(list(result.target_um))
    steps = read_steps(run_dir)
    assert len(steps) == result.step_count == 41
    first = json.loads((run_dir / "steps.jsonl").read_text().splitlines()[0])
    for key in ("t_grab", "t_analysis", "t_decision", "t_actuation", "v_um_s",
                "intensity_w_mm2", "x_px", "window"):
        assert key in first
    assert all(s.times["t_grab"] <= s.times["t_analysis"] <= s.times["t_decision"]
               <= s.times["t_actuation"] for s in steps)
    (frames,) = run_dir.glob("frames-*.ome.tif")
    with tifffile.TiffFile(frames) as tif:
        assert tif.is_ome and len(tif.pages) == 41
    assert [s.frame_ref for s in steps] == [(frames.name, k) for k in range(41)]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "timeout" and summary["safe_off"]["confirmed"]


def test_a_path_of_waypoints_is_followed_in_order_and_replays(tmp_path, capsys):
    """Three waypoints 8 µm apart from the start on the small rig: each reached in turn; the
    run's figures cover the whole path and the legs have their own; replay redoes every
    decision with each leg's own start and target."""
    from navctl.controller.commands.cli import main

    start = (60.0 * 0.305, 96.0 * 0.305)
    points = [[start[0] + 8, start[1]], [start[0] + 8, start[1] + 8], [start[0], start[1] + 8]]
    result, _ = run_small(record=tmp_path, strategy={"name": "onoff"}, seed=2,
                          target={"waypoints_um": points})
    assert result.outcome is RunState.REACHED and result.legs is not None
    assert [leg["target_um"] for leg in result.legs] == points
    assert all(leg["T_s"] is not None and leg["T_s"] > 0 for leg in result.legs)
    assert sum(leg["T_s"] for leg in result.legs) == pytest.approx(result.time_to_target_s)
    assert sum(leg["S_um"] for leg in result.legs) == pytest.approx(result.path_um)
    assert sum(leg["E_J_mm2"] for leg in result.legs) == pytest.approx(result.energy_j_mm2)
    summary = json.loads((Path(result.record_dir) / "summary.json").read_text())
    assert len(summary["legs"]) == 3
    assert main(["replay", result.record_dir, "--json", "--out", str(tmp_path / "r")]) == 0
    replayed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert replayed["decisions"]["mismatched"] == 0
