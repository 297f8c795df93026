"""The fault matrix: every fault a rig produces, injected mid-run on the simulated rig.

For each case: the run's outcome and exit code, the devices' final state (read from the
simulated instruments themselves), what was recorded, and the time from the fault to SAFE on
the run's clock. The bound: the fault is noticed within one tick (the laser and the AOD are read
back every tick), a failing exchange costs at most (retries + 1) x timeout = 1 s, and safe-off
then makes at most four exchanges with a failing device: detection + teardown <= 6 s. Camera
faults end as LOST after ``lost_timeout_s`` (3 s here) plus one tick.

Spot mode: the device faults and a camera fault again, with the light in spot mode (one spot on
the particle each tick, ``tests/faults/spot_mode.py``): the same outcomes, states and bounds,
the AOD confirmed once a tick by its cycle's status read instead of the field's.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from navctl.controller.commands.run import exit_code
from navctl.controller.live.loop import RunState
from navctl.controller.live.recording import read_steps
from navctl.controller.logs import Console
from navctl.sim_camera.devices import Fault
from navctl.sim_camera.rig import CameraFault
from tests.controller.helpers import make_run, run_small
from tests.faults.spot_mode import hops, moved_after_the_light_went_off, prepare_for

INJECT_AT_TICK = 10
SERIAL_BOUND_S = 6.0
CAMERA_BOUND_S = 3.0 + 0.5 + SERIAL_BOUND_S


@dataclass(frozen=True)
class Case:
    device: str  # laser | aod | camera
    fault: str
    outcome: RunState
    laser_off: bool | None  # expected final device state; None: cannot be known
    aod_off: bool | None
    bound_s: float = SERIAL_BOUND_S

    @property
    def id(self) -> str:
        return f"{self.device}-{self.fault}"


F, L = RunState.FAULT, RunState.LOST
CASES = [
    # A laser that no longer takes commands stays as it was; the beam is blanked by the AOD.
    Case("laser", Fault.SILENCE, F, None, True),
    Case("laser", Fault.GARBAGE, F, None, True),
    Case("laser", Fault.SYNTAX, F, None, True),
    Case("laser", Fault.DISCONNECT, F, None, True),
    Case("laser", Fault.WRITE_TIMEOUT, F, None, True),
    # Out-of-step or late replies: the laser still acts on its commands, so both end off.
    Case("laser", Fault.STALE, F, True, True),
    Case("laser", Fault.SLOW, F, True, True),
    # The laser stops by itself: noticed on the next tick's read-back.
    Case("laser", Fault.FAULT_CODE, F, True, True),
    Case("laser", Fault.INTERLOCK, F, True, True),
    # An AOD that no longer takes commands: the laser is switched off.
    Case("aod", Fault.SILENCE, F, True, None),
    Case("aod", Fault.GARBAGE, F, True, None),
    Case("aod", Fault.SYNTAX, F, True, None),
    Case("aod", Fault.DISCONNECT, F, True, None),
    Case("aod", Fault.WRITE_TIMEOUT, F, True, None),
    Case("aod", Fault.STALE, F, True, True),
    Case("aod", Fault.SLOW, F, True, True),
    # Camera faults: the beam is blanked on the first tick without a usable frame.
    Case("camera", CameraFault.TIMEOUT, L, True, True, CAMERA_BOUND_S),
    Case("camera", CameraFault.BLANK, L, True, True, CAMERA_BOUND_S),
    Case("camera", CameraFault.SATURATED, L, True, True, CAMERA_BOUND_S),
    Case("camera", CameraFault.LATE, L, True, True, CAMERA_BOUND_S),
    Case("camera", CameraFault.LEAVE, L, True, True, CAMERA_BOUND_S),
]


#: spot mode: every device fault, and a camera that stops (the beam blanked from the cycle)
SPOT_CASES = [c for c in CASES if c.device != "camera" or c.fault is CameraFault.TIMEOUT]
MATRIX = [("homogeneous", c) for c in CASES] + [("spot", c) for c in SPOT_CASES]


def run_with_fault(case: Case, tmp_path,
                   mode: str = "homogeneous") -> tuple[Any, Any, list[Any], float]:
    injected: dict[str, float] = {}

    def inject(step) -> None:
        if step.tick == INJECT_AT_TICK:
            injected["t"] = rig.clock()
            if case.device == "laser":
                rig.sim.laser.set_fault(case.fault)
            elif case.device == "aod":
                rig.sim.aod.set_fault(case.fault)
            else:
                rig.camera.set_fault(case.fault)

    run = make_run(record=tmp_path, on_step=inject, strategy={"name": "always-on"},
                   loop={"lost_timeout_s": 3.0})
    rig = run.rig
    stderr = io.StringIO()
    console = Console(debug=False, stream=stderr)  # what the operator's terminal would show
    try:
        result = run.execute(prepare_for(mode))
    finally:
        console.close()
    operator_sees = stderr.getvalue().splitlines()
    assert "Traceback" not in stderr.getvalue()
    assert len(operator_sees) <= 2 and all(line.startswith("navctl: ") for line in operator_sees)
    return result, rig, read_steps(next(tmp_path.iterdir())), rig.clock() - injected["t"]


@pytest.mark.parametrize("mode, case", MATRIX,
                         ids=[f"{m}-{c.id}" if m == "spot" else c.id for m, c in MATRIX])
def test_fault_matrix(mode: str, case: Case, tmp_path):
    result, rig, steps, to_safe_s = run_with_fault(case, tmp_path, mode)
    assert result.outcome is case.outcome, result.reason
    assert exit_code(result) == 1
    laser_emitting = rig.sim.laser.emitting
    aod_on = any(rig.sim.aod.rf_on.values())
    if case.laser_off is not None:
        assert laser_emitting is not case.laser_off
    if case.aod_off is not None:
        assert aod_on is not case.aod_off
    assert not (laser_emitting and aod_on), "light still reaches the sample"
    # What the run read back matches what the instruments say, where it could read them.
    report = result.safe_off
    if report.laser_off is not None:
        assert report.laser_off is not laser_emitting
    if report.aod_rf_off is not None:
        assert report.aod_rf_off is not aod_on
    assert to_safe_s <= case.bound_s, f"{to_safe_s:.2f} s from the fault to SAFE"
    # Everything up to the fault was recorded, and the summary says how it ended.
    assert [s.tick for s in steps[:INJECT_AT_TICK + 1]] == list(range(INJECT_AT_TICK + 1))
    assert all(s.intensity_w_mm2 > 0 for s in steps[1:INJECT_AT_TICK])
    if case.device == "camera":  # blanked at once, the first tick without a usable frame
        after = [s for s in steps if s.tick > INJECT_AT_TICK]
        assert after and after[0].intensity_w_mm2 == 0.0
    if mode == "spot":  # the light was in spot mode: a cycle every tick up to the fault
        assert len(hops(rig.sim.aod)) >= 2 * INJECT_AT_TICK
        assert rig.illumination.spots is not None and rig.illumination.spots.scanner.slots == ()
        if case.aod_off:  # the driver took its commands: none moved the beam after RF off
            assert not moved_after_the_light_went_off(rig.sim.aod)


def test_out_of_order_frames_are_skipped_and_the_run_goes_on(tmp_path):
    def inject(step):
        if step.tick == INJECT_AT_TICK:
            rig.camera.set_fault(CameraFault.OUT_OF_ORDER)

    run = make_run(on_step=inject, loop={"max_duration_s": 40.0})
    rig = run.rig
    result = run.execute()
    assert result.outcome is RunState.TIMEOUT and exit_code(result) == 0
    assert result.stale_frames >= 30  # every other frame, from tick 10 on
    assert not rig.sim.laser.emitting and not any(rig.sim.aod.rf_on.values())


def test_a_second_particle_drifting_in_is_not_followed(tmp_path):
    truth: list[tuple[float, float]] = []
    seen: list[tuple[float, float]] = []

    def inject(step):
        if step.tick == INJECT_AT_TICK:
            rig.camera.set_fault(CameraFault.SECOND_PARTICLE)
        if step.particle.found:
            truth.append(rig.sim.position_px)
            seen.append((step.particle.x_px, step.particle.y_px))

    run = make_run(on_step=inject, loop={"max_duration_s": 60.0})
    rig = run.rig
    result = run.execute()
    assert result.outcome is RunState.TIMEOUT and len(seen) == result.step_count
    error = [math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(seen, truth, strict=True)]
    assert max(error) < 1.0  # always the original particle, never the intruder


@pytest.mark.parametrize("where", ["strategy", "imaging"])
def test_an_exception_inside_the_strategy_or_imaging_ends_as_fault(where, tmp_path,
                                                                    monkeypatch):
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))  # where an unrecorded bug's trace goes
    name = "update" if where == "imaging" else "speed_one"
    calls = {"n": 0}

    def break_it(loop, rig):
        target = loop.tracker if where == "imaging" else loop.strategy
        original = getattr(target, name)

        def failing(*args, **kwargs):
            calls["n"] += 1
            if calls["n"] == INJECT_AT_TICK + 2:
                raise ZeroDivisionError(f"bug in {where}")
            return original(*args, **kwargs)

        object.__setattr__(target, name, failing)

    stderr = io.StringIO()
    console = Console(debug=False, stream=stderr)
    try:
        result, rig = run_small(prepare=break_it, strategy={"name": "always-on"})
    finally:
        console.close()
    assert result.outcome is RunState.FAULT and f"bug in {where}" in result.reason
    # one line for the bug, naming it and where its traceback went; the safe-off was clean
    (line,) = stderr.getvalue().splitlines()
    assert f"ZeroDivisionError: bug in {where}" in line and "the traceback is in" in line
    trace = Path(line.rsplit("the traceback is in ", 1)[1].rstrip(")"))
    assert trace.parent == tmp_path and "Traceback" in trace.read_text()
    assert exit_code(result) == 1
    assert not rig.sim.laser.emitting and not any(rig.sim.aod.rf_on.values())
    assert result.safe_off.confirmed


def test_overruns_are_counted_and_the_run_goes_on():
    def slow(loop, rig):
        original = rig.camera.grab

        def slow_grab(timeout_s=None):
            rig.clock.sleep(0.7)  # every tick takes longer than the period
            return original(timeout_s)

        loop.camera.grab = slow_grab

    result, rig = run_small(prepare=slow, loop={"max_duration_s": 30.0})
    assert result.outcome is RunState.TIMEOUT and result.overruns >= 20
    assert result.step_count < 61  # ticks were skipped, not queued up
    assert not rig.sim.laser.emitting and not any(rig.sim.aod.rf_on.values())
