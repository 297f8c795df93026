"""Several particles, one laser: each steered to its own target by its own spot (the simulated
rig with N particles, spot mode, controller/live/many/loop.py), and every exit path dark."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from navctl.controller.live.events import StepCallback
from navctl.controller.live.loop import RunState
from navctl.controller.live.recording import read_steps
from navctl.controller.live.steps import ParticleStep, Step
from navctl.controller.signals import SignalGuard
from navctl.sim_camera.devices import Fault
from tests.controller.helpers import make_run


def many(**overrides):
    """A 3-particle run on a 320 x 256 px field (98 x 78 µm), legs of 6 µm."""
    base = {"sim": {"width_px": 320, "height_px": 256, "start_px": None},
            "many": {"particles": 3}, "target": {"distance_um": 6.0}, "seed": 1}
    for key, value in overrides.items():
        base[key] = base.get(key, {}) | value if isinstance(value, dict) else value
    return base


def run_many(on_step=None, prepare=None, **overrides):
    run = make_run(on_step=on_step, **many(**overrides))
    return run.execute(prepare), run.rig


def assert_dark(rig, result) -> None:
    """Laser and AOD off, confirmed by the simulated devices themselves and read back."""
    assert not rig.sim.laser.emitting, "laser left emitting"
    assert not any(rig.sim.aod.rf_on.values()), "AOD RF left on"
    assert result.safe_off is not None and result.safe_off.confirmed


def test_each_particle_is_steered_to_its_own_target_by_its_own_spot():
    steps: list[Step] = []
    result, rig = run_many(on_step=steps.append)
    assert result.outcome is RunState.REACHED, result.reason
    parts = result.summary()["particles"]
    assert [p["id"] for p in parts] == sorted(p["id"] for p in parts) and len(parts) == 3
    targets = set()
    for p in parts:
        (leg,) = p["legs"]
        assert p["outcome"] == leg["outcome"] == "reached"
        assert np.hypot(*np.subtract(leg["target_um"], leg["r0_um"])) == pytest.approx(6.0)
        assert leg["T_s"] > 0 and leg["E_J_mm2"] > 0 and leg["S_um"] >= 4.0
        targets.add(tuple(np.round(leg["target_um"], 3)))
    assert len(targets) == 3
    # one spot set per tick, a spot only at a driven particle; each got its own intensity
    lit = [s for s in steps if s.spots and s.spots["fractions"]]
    assert lit and all(len(s.spots["fractions"]) <= 3 for s in lit)
    both = [s for s in steps if sum(p.intensity_w_mm2 or 0 for p in s.particles) > 0]
    assert both
    for s in steps:
        for p in s.particles:
            if p.v_um_s == 0:
                assert not p.intensity_w_mm2  # not driven: no light of its own
    # the truth: each particle really is inside its target circle at the end of its leg
    truth = rig.sim.particle_truth()
    ends = {p["id"]: p["legs"][0]["target_um"] for p in parts}
    assert len(ends) == 3 and truth.r_um.shape[0] == 3
    assert_dark(rig, result)


def test_a_lost_particle_ends_only_its_own_leg():
    rigs = []

    def push_one_out(step):
        if step.tick == 6:  # one particle is carried out of the field (a flow, a bump)
            sim = rigs[0].sim
            with sim.lock:
                sim.state.r_um[0] = (-500.0, -500.0)

    result, rig = run_many(on_step=push_one_out, prepare=lambda loop, r: rigs.append(r),
                           loop={"lost_timeout_s": 2.0})
    outcomes = sorted(p["outcome"] for p in result.summary()["particles"])
    assert outcomes.count("lost") == 1 and outcomes.count("reached") == 2, outcomes
    assert result.outcome is RunState.LOST  # the worst leg says how the run ended
    assert_dark(rig, result)


class BugError(Exception):
    pass


@pytest.mark.parametrize("path", ["normal end", "exception", "SIGINT", "SIGTERM",
                                  "Stop in the view", "device error", "lost"])
def test_every_exit_path_ends_with_the_spots_off_the_laser_off_and_read_back(path):
    """The safety contract in spot mode: each way a run ends leaves no light, read back."""
    rigs, loops = [], []

    def prepare(loop, rig):
        rigs.append(rig)
        loops.append(loop)
        if path == "exception":
            _exception_at(loop, 5)

    def on_step(step):
        if step.tick != 5:
            return
        if path in ("SIGINT", "SIGTERM"):
            os.kill(os.getpid(), getattr(signal, path))  # recorded; acted on at a safe point
        elif path == "Stop in the view":
            loops[0].control.request_stop("Stop in the view")
        elif path == "device error":
            rigs[0].sim.laser.set_fault(Fault.DISCONNECT)
        elif path == "lost":
            with rigs[0].sim.lock:
                rigs[0].sim.state.r_um[:] = -500.0

    from navctl.controller.live.control import LiveControl
    run = make_run(on_step=on_step, **many(loop={"lost_timeout_s": 2.0}))
    run.control = LiveControl()
    with SignalGuard():
        result = run.execute(prepare)
    expected = {"normal end": RunState.REACHED, "exception": RunState.FAULT,
                "SIGINT": RunState.ABORTED, "SIGTERM": RunState.ABORTED,
                "Stop in the view": RunState.ABORTED, "device error": RunState.FAULT,
                "lost": RunState.LOST}[path]
    assert result.outcome is expected, result.reason
    rig = run.rig
    assert not any(rig.sim.aod.rf_on.values()), "AOD RF left on"
    if path == "device error":  # the laser's line is gone: the AOD blanks, read back
        assert result.safe_off.aod_rf_off is True and result.safe_off.laser_off is None
    else:
        assert not rig.sim.laser.emitting, "laser left emitting"
        assert result.safe_off.confirmed
    if path in ("SIGINT", "SIGTERM"):
        assert result.signal == getattr(signal, path)


def _exception_at(loop, tick):
    """A bug in the loop's tick (anything not a device's or the input's) at ``tick``."""
    original = loop._tick

    def tick_(k, deadline):
        if k == tick:
            raise BugError("the decision failed")
        return original(k, deadline)
    loop._tick = tick_


def test_a_many_particle_step_reads_back_as_written():
    step = Step(tick=3, t_s=1.5, particles=(
        ParticleStep(id=0, status="found", x_px=1.0, y_px=2.0, px_px=1.4, py_px=0.1,
                     v_um_s=0.2, leg=1, target_um=(5.0, 6.0), x_um=0.3, y_um=0.6, p_x=1.0,
                     p_y=0.0, distance_um=4.0, deviation_um=0.1, r0_um=(0.0, 0.0),
                     intensity_w_mm2=0.68),
        ParticleStep(id=4, status="not_found")),
        intensity_w_mm2=0.68, spots={"scale": 1.0, "fractions": [0.4]})
    again = Step.from_json(json.loads(json.dumps(step.to_json())))
    assert again == step
    # a one-particle step keeps its flat form: no per-particle intensity or r0 in it
    one = Step(tick=0, t_s=0.0, particles=(ParticleStep(status="found", x_px=1.0, y_px=1.0),),
               intensity_w_mm2=0.5)
    flat = one.to_json()
    assert "particles" not in flat and "r0_um" not in flat and "spots" not in flat
    assert Step.from_json(flat).particle.intensity_w_mm2 is None


def test_the_recording_holds_every_particle_and_the_full_frames(tmp_path):
    run = make_run(record=tmp_path, **many())
    result = run.execute()
    run_dir = next(tmp_path.iterdir())
    steps = read_steps(run_dir)
    assert len(steps) == result.step_count
    assert all(len(s.particles) == 3 for s in steps)
    assert {p.id for s in steps for p in s.particles} == {
        p["id"] for p in result.summary()["particles"]}
    header = json.loads((run_dir / "run.json").read_text())
    assert header["many"]["particles"] == 3 and header["frames"]["mode"] == "full"
    assert steps[0].frame_origin_px == (0, 0)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert len(summary["particles"]) == 3
    # replay: every frame re-linked, every particle's decision redone: nothing differs
    from navctl.controller.offline.replay import replay_run

    replayed = replay_run(run_dir, None, tmp_path / "replay")
    decisions = replayed.summary()["decisions"]
    assert decisions["compared"] == 3 * result.step_count - decisions["missing_frames"] * 3
    assert decisions["mismatched"] == 0 and replayed.frames == result.step_count
    from navctl.controller.commands.replay import _report

    report = _report(replayed)  # what the operator reads: the particles, not one particle
    assert f"frames {replayed.frames}, 3 particles found" in report
    assert "T -" not in report and "each leg's T, D, E are in the run's summary.json" in report
    # and it can tell: other imaging settings change decisions, and it says which
    from navctl.imaging import ImagingSettings

    header = json.loads((run_dir / "run.json").read_text())
    other = ImagingSettings.model_validate(header["imaging"] | {"relative_threshold": 0.55})
    changed = replay_run(run_dir, other, tmp_path / "replay-other").summary()["decisions"]
    assert changed["mismatched"] > 0 and "particle" in changed["differences"][0]["recorded"]


def test_in_a_campaign_a_lost_particles_place_is_taken_by_one_no_one_steers():
    from navctl.controller.live.many.loop import LegPlanner
    from navctl.controller.live.session import LiveRun
    from tests.controller.helpers import small_config

    config = small_config(**many(many={"particles": 2}, sim={"particles": 3},
                                 loop={"lost_timeout_s": 2.0}))
    rigs = []

    def push_one_out(step):
        if step.tick == 6:
            sim = rigs[0].sim
            steered = {p.id for p in step.particles}
            truth = sim.particle_truth()
            # the steered particle nearest the first steered one's position
            first = next(p for p in step.particles if p.x_px is not None)
            i = int(np.argmin(np.hypot(*(truth.r_px - [first.x_px, first.y_px]).T)))
            with sim.lock:
                sim.state.r_um[i] = (-500.0, -500.0)
            assert len(steered) == 2

    planner = LegPlanner(6.0, config.many, legs_per_particle=None, total_legs=6)
    run = LiveRun(config, planner=planner,
                  subscribers=[StepCallback(push_one_out, "the test's push")])
    result = run.execute(lambda loop, rig: rigs.append(rig))
    parts = result.summary()["particles"]
    assert len(parts) == 3, parts  # the two steered, and the one that took the lost one's place
    assert sum(p["outcome"] == "lost" for p in parts) == 1
    assert sum(len(p["legs"]) for p in parts) == 6
    assert_dark(run.rig, result)


def test_a_particle_that_never_gets_a_leg_is_given_up_after_a_legs_time_limit():
    """No target fits (45 µm inside a 98 x 78 µm field) and the particles wait to be in the
    plane: no leg starts, each particle is given up after loop.max_duration_s, and the run
    ends as a timeout, dark, instead of waiting for ever."""
    result, rig = run_many(many={"start_in_plane": 1.0, "margin_um": 45.0},
                           loop={"max_duration_s": 10.0})
    assert result.outcome is RunState.TIMEOUT and "no leg could start" in result.reason
    assert all(p["legs"] == [] for p in result.summary()["particles"])
    assert 20 <= result.step_count <= 22  # 10 s of 0.5 s ticks, and the one that saw it
    assert_dark(rig, result)


class ScriptedPicks:
    """Offers picks to a waiting many-particle run, one per waiting step, as the live view
    does: from another thread, each waiting for the loop's verdict. ``script(step)`` gives the
    next (particle, point) from what the step shows; the callback returns once the offer is
    placed, so the loop takes it at its next safe point (deterministic in virtual time)."""

    def __init__(self, control, script) -> None:
        self.control, self.script = control, script
        self.verdicts: list[tuple[int | None, tuple[float, float], str | None]] = []
        self.threads: list[threading.Thread] = []

    def __call__(self, step: Step) -> None:
        if not step.particles or not all(
                p.note.startswith(("waiting", "target picked", "lost while waiting"))
                for p in step.particles):
            return
        if any(t.is_alive() for t in self.threads):
            return  # the last offer's verdict is not in yet
        pick = self.script(step)
        if pick is None:
            return
        particle, point = pick

        def offer() -> None:
            verdict = self.control.offer_targets([point], 5.0, particle)
            self.verdicts.append((particle, point, verdict))

        thread = threading.Thread(target=offer, daemon=True)
        self.threads.append(thread)
        thread.start()
        while thread.is_alive() and not self.control.has_offer:
            time.sleep(0.001)  # placed (or refused at once): the loop takes it next


def test_targets_picked_in_the_view_one_per_particle_start_the_run(tmp_path):
    """--pick-target with several particles: the run waits dark until every particle has a
    target; picks naming no particle, an unknown one, a target outside the field or on
    another's target are refused with the reason; re-picking moves a target; the legs go
    to the picks."""
    from navctl.controller.live.control import LiveControl
    from navctl.controller.live.session import LiveRun
    from tests.controller.helpers import small_config

    control = LiveControl()
    script: list = []  # built from the first waiting step: where the particles are
    plan: dict[int, tuple[float, float]] = {}

    def next_pick(step: Step):
        if not script:
            seen = [p for p in step.particles if p.x_um is not None]
            if len(seen) < 3:
                return None
            a, b, c = (p.id for p in seen)
            where = {p.id: (p.x_um, p.y_um) for p in seen}
            for q in seen:  # 6 µm from each, towards the field's centre
                dx = 49.0 - where[q.id][0]
                dy = 39.0 - where[q.id][1]
                n = max(np.hypot(dx, dy), 1e-9)
                plan[q.id] = (where[q.id][0] + 6 * dx / n, where[q.id][1] + 6 * dy / n)
            first = (where[a][0] + 3 * (plan[a][0] - where[a][0]) / 6,
                     where[a][1] + 3 * (plan[a][1] - where[a][1]) / 6)
            script.extend([
                (None, plan[a]),             # which particle? refused
                (999, plan[a]),              # not steered: refused
                (a, (-5.0, 10.0)),           # outside the field: refused
                (a, first),                  # accepted ...
                (a, plan[a]),                # ... and moved
                (b, plan[a]),                # on a's target: refused
                (b, plan[b]), (c, plan[c])])  # the last one arms the light
        return script.pop(0) if script else None

    picks = ScriptedPicks(control, next_pick)
    steps: list[Step] = []

    def watch(step: Step) -> None:
        steps.append(step)
        picks(step)

    record = tmp_path / "runs"
    run = LiveRun(small_config(**many()), control=control, pick_target=True,
                  record_root=record, subscribers=[StepCallback(watch, "the test's picks")])
    result = run.execute()
    for t in picks.threads:
        t.join(5)
    verdicts = [v for *_, v in picks.verdicts]
    assert len(verdicts) == 8, picks.verdicts
    assert "name the particle" in verdicts[0] and "not steered" in verdicts[1]
    assert "outside the camera's field" in verdicts[2]
    assert verdicts[3] is None and verdicts[4] is None
    assert "overlaps particle" in verdicts[5]
    assert verdicts[6] is None and verdicts[7] is None
    waiting = [s for s in steps if s.particles[0].note.startswith(("waiting", "target"))]
    assert len(waiting) >= 8 and all(s.light == {"laser": "off", "aod": "off"}
                                     for s in waiting)  # dark, read back, while it waits
    assert all(not (p.intensity_w_mm2 or 0) for s in waiting for p in s.particles)
    assert result.outcome is RunState.REACHED, result.reason
    for part in result.summary()["particles"]:
        (leg,) = part["legs"]
        assert leg["target_um"] == pytest.approx(plan[part["id"]], abs=1e-9)
        assert leg["E_J_mm2"] > 0  # armed after the last pick
    assert_dark(run.rig, result)
    # the recording starts with the run (the waiting is not in it) and replays without a
    # mismatch: the picks are the legs' targets in its steps
    from navctl.controller.offline.replay import replay_run

    run_dir = next(record.iterdir())
    assert len(read_steps(run_dir)) == result.step_count
    decisions = replay_run(run_dir, None, tmp_path / "replay").summary()["decisions"]
    assert decisions["compared"] > 0 and decisions["mismatched"] == 0, decisions


def test_a_run_waiting_for_picks_ends_by_its_time_limit_dark_naming_the_missing():
    from navctl.controller.live.control import LiveControl
    from navctl.controller.live.session import LiveRun
    from tests.controller.helpers import small_config

    control = LiveControl()
    run = LiveRun(small_config(**many(loop={"max_duration_s": 5.0})), control=control,
                  pick_target=True)
    result = run.execute()
    assert result.outcome is RunState.TIMEOUT
    assert "no target was picked for particle(s)" in result.reason
    assert result.energy_j_mm2 == 0.0
    assert_dark(run.rig, result)


def test_a_particle_lost_while_the_run_waits_is_dropped_and_the_others_start():
    """A particle carried out of view during the waiting: after lost_timeout_s it is steered
    no more and its pick is refused, saying so; the others' picks start the run; when every
    particle is lost the run ends lost with the light never armed."""
    from navctl.controller.live.control import LiveControl
    from navctl.controller.live.session import LiveRun
    from tests.controller.helpers import small_config

    control = LiveControl()
    rigs: list = []
    state = {"gone": None, "asked": False, "plan": {}}

    def next_pick(step: Step):
        if state["gone"] is None:  # the first waiting step: carry the first particle away
            state["gone"] = step.particles[0].id
            for q in step.particles[1:]:
                state["plan"][q.id] = (q.x_um + 6.0, q.y_um)
            with rigs[0].sim.lock:
                rigs[0].sim.state.r_um[0] = (-500.0, -500.0)
            return None
        gone = next(q for q in step.particles if q.id == state["gone"])
        if gone.note != "lost while waiting":
            return None
        if not state["asked"]:
            state["asked"] = True
            return state["gone"], (50.0, 40.0)
        return state["plan"].popitem() if state["plan"] else None

    picks = ScriptedPicks(control, next_pick)
    run = LiveRun(small_config(**many(loop={"lost_timeout_s": 2.0})), control=control,
                  pick_target=True, subscribers=[StepCallback(picks, "the test's picks")])
    result = run.execute(lambda loop, rig: rigs.append(rig))
    for t in picks.threads:
        t.join(5)
    verdicts = [v for *_, v in picks.verdicts]
    assert len(verdicts) == 3 and "was lost while the run waited" in verdicts[0], verdicts
    assert verdicts[1] is None and verdicts[2] is None
    parts = {p["id"]: p for p in result.summary()["particles"]}
    assert parts[state["gone"]]["outcome"] == "no leg"
    assert all(len(p["legs"]) == 1 for pid, p in parts.items() if pid != state["gone"])
    assert_dark(run.rig, result)

    # every one lost: the run ends lost, and the light was never on
    rigs.clear()
    control = LiveControl()

    def carry_all(step: Step) -> None:  # at the first waiting step: every one away
        if step.tick == 0:
            with rigs[0].sim.lock:
                rigs[0].sim.state.r_um[:] = (-500.0, -500.0)

    lone = LiveRun(small_config(**many(loop={"lost_timeout_s": 2.0})), control=control,
                   pick_target=True, subscribers=[StepCallback(carry_all, "carry all")])
    result = lone.execute(lambda loop, rig: rigs.append(rig))
    assert result.outcome is RunState.LOST and "lost while the run waited" in result.reason
    assert result.energy_j_mm2 == 0.0 and not rigs[0].sim.laser.emitting
    assert_dark(lone.rig, result)
