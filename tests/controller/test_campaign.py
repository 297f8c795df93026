"""Campaigns on the simulated rig: legs until R are complete, every leg kept the moment it ends,
a stop or a kill resumed without a leg counted twice, and the result beside the prediction."""

from __future__ import annotations

import json
import os
import signal
from dataclasses import replace

import pytest

from navctl.controller.campaign.record import LegLog, read_legs, sessions
from navctl.controller.campaign.runner import run_campaign, start
from navctl.controller.commands.cli import main
from navctl.controller.live.events import StepCallback
from navctl.controller.signals import SignalGuard
from tests.controller.helpers import small_config


def config(**extra):
    return small_config(sim={"width_px": 320, "height_px": 256, "start_px": None},
                        many={"particles": 2}, target={"distance_um": 6.0}, seed=3,
                        **extra)


#: a small field, its targets 8.4 µm inside it (the default 20 µm is the paper's field's)
SMALL_RIG = '[sim]\nwidth_px = 320\nheight_px = 256\n[many]\nmargin_um = 8.4\n'


def campaign_process(tmp_path, runs: int):
    """``navctl campaign`` of ``runs`` legs of 6 µm, 2 particles, on the small rig, as its own
    process; and its campaign directory."""
    import subprocess
    import sys
    from pathlib import Path

    rig = tmp_path / "rig.toml"
    rig.write_text(SMALL_RIG)
    directory = tmp_path / "c"
    navctl = str(Path(sys.executable).with_name("navctl"))
    proc = subprocess.Popen([navctl, "campaign", "--config", str(rig), "--strategy", "onoff",
                             "--distance", "6", "--runs", str(runs), "--particles", "2",
                             "--seed", "5", "--record", str(directory)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return proc, directory


def wait_for_legs(proc, directory, legs: int, timeout_s: float = 120.0) -> None:
    """Until legs.jsonl holds ``legs`` lines (or the process has ended)."""
    import time

    deadline = time.monotonic() + timeout_s
    legs_file = directory / "legs.jsonl"
    while time.monotonic() < deadline and proc.poll() is None:
        if legs_file.is_file() and legs_file.read_bytes().count(b"\n") >= legs:
            return
        time.sleep(0.02)


def test_a_campaign_collects_its_legs_and_sets_them_beside_the_prediction(tmp_path):
    directory = tmp_path / "c"
    cfg = config()
    start(directory, cfg, 5)
    outcome = run_campaign(directory, cfg, 5)
    assert outcome.complete
    result = outcome.result
    legs = read_legs(directory)
    assert result["runs"] == len(legs) == 5  # exactly R: no leg begun beyond them
    assert {leg.outcome for leg in legs} <= {"reached", "timeout", "lost"}
    assert result["particles"] == 2 and result["rig_hours"] > 0
    assert result["legs_per_rig_hour"] == pytest.approx(5 / result["rig_hours"])
    assert set(result["predicted"]) >= {"T_s", "D_um", "z"}
    for leg in legs:  # each leg l = 6 µm from where it began
        dx, dy = leg.target_um[0] - leg.r0_um[0], leg.target_um[1] - leg.r0_um[1]
        assert (dx * dx + dy * dy) ** 0.5 == pytest.approx(6.0)
    assert json.loads((directory / "result.json").read_text())["runs"] == 5
    # resumed when complete: nothing runs again
    again = run_campaign(directory, cfg, 5)
    assert again.last_run is None and again.result["runs"] == 5
    assert len(sessions(directory)) == 1


def test_a_campaign_stopped_by_a_signal_resumes_and_counts_each_leg_once(tmp_path):
    directory = tmp_path / "c"
    cfg = config()
    start(directory, cfg, 6)
    legs_seen = []

    def stop_after_two_legs(step):
        legs_seen[:] = read_legs(directory)
        if len(legs_seen) >= 2:
            os.kill(os.getpid(), signal.SIGINT)

    with SignalGuard():
        first = run_campaign(directory, cfg, 6, subscribers=[
            StepCallback(stop_after_two_legs, "the test's stop")])
    assert not first.complete and first.last_run.signal == signal.SIGINT
    assert first.last_run.safe_off.confirmed
    done = len(read_legs(directory))
    assert 2 <= done < 6
    # a torn last line, as a SIGKILL mid-write leaves it
    with open(directory / "legs.jsonl", "ab") as fh:
        fh.write(b'{"session": 0, "leg": 99, "partic')
    second = run_campaign(directory, cfg, 6)
    assert second.complete
    legs = read_legs(directory)
    assert len(legs) == 6 and len({leg.key for leg in legs}) == 6
    assert [p.name for p in sessions(directory)] == ["session-000", "session-001"]
    assert {leg.session for leg in legs} == {0, 1}


def test_the_campaign_command_resumes_and_refuses_changed_settings(tmp_path, capsys):
    directory = tmp_path / "c"
    base = ["campaign", "--strategy", "onoff", "--distance", "6", "--runs", "2",
            "--particles", "2", "--seed", "1", "--record", str(directory), "--json"]
    rig = tmp_path / "rig.toml"
    rig.write_text(SMALL_RIG)
    assert main([*base, "--config", str(rig)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["runs"] == 2 and out["distance_um"] == 6.0
    assert main(["campaign", "--resume", str(directory), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["runs"] == 2
    assert main(["campaign", "--resume", str(directory), "--distance", "9"]) == 2
    err = capsys.readouterr().err
    assert "--distance" in err and "Traceback" not in err
    assert main([*base, "--config", str(rig)]) == 2  # a campaign is there: resume it
    assert "--resume" in capsys.readouterr().err
    assert main(["campaign", "--resume", str(tmp_path / "nothing")]) == 2


def test_a_campaign_killed_by_sigkill_resumes_to_r_legs_with_none_lost(tmp_path):
    """SIGKILL mid-session (no teardown, no summary): every leg already written survives, the
    resume runs new sessions until R legs, and none is counted twice."""
    proc, directory = campaign_process(tmp_path, runs=12)
    wait_for_legs(proc, directory, 2)
    proc.kill()
    proc.wait(timeout=30)
    before = read_legs(directory)
    assert 2 <= len(before) < 12, "killed after two legs and before the last"
    assert not (directory / "result.json").exists()
    assert main(["campaign", "--resume", str(directory), "--json"]) == 0
    after = read_legs(directory)
    assert len(after) == 12 and len({leg.key for leg in after}) == 12
    assert {leg.key for leg in before} <= {leg.key for leg in after}  # none lost
    assert len(sessions(directory)) >= 2


def test_the_campaigns_text_says_when_its_z_rests_on_too_few_legs():
    from navctl.controller.commands.run import FEW_LEGS, campaign_text

    def text(legs: int) -> str:
        return campaign_text({"runs": legs, "arrived_fraction": 1.0,
                              "T_s": {"mean": 26.0, "std": 9.0},
                              "predicted": {"T_s": {"mean": 64.0, "std": 178.0},
                                            "z": {"T_s": -3.8, "D_um": -0.4}}}, True, legs)

    assert "z from 4 legs is rough" in text(4)
    assert "rough" not in text(FEW_LEGS)


def test_a_second_process_cannot_resume_a_campaign_that_is_running(tmp_path, capsys):
    """Two navctl in one campaign directory would both append legs under the same session
    numbers: the second is refused (exit 2) and appends nothing; the first's SIGKILL leaves
    no lock behind."""
    from navctl.controller.campaign.record import CampaignLock

    proc, directory = campaign_process(tmp_path, runs=100000)
    try:
        wait_for_legs(proc, directory, 1)
        assert proc.poll() is None, "the first campaign ended early"
        assert main(["campaign", "--resume", str(directory)]) == 2
        err = capsys.readouterr().err
        assert "being run by navctl pid" in err and "Traceback" not in err
    finally:
        proc.kill()
        proc.wait(timeout=30)
    lines = (directory / "legs.jsonl").read_bytes().count(b"\n")
    with CampaignLock(directory):  # free again: a resume may run
        pass
    assert (directory / "legs.jsonl").read_bytes().count(b"\n") == lines

def test_a_distance_the_field_cannot_hold_is_refused_before_anything_is_written(
        tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text(SMALL_RIG)
    for distance in ("500", "110"):  # 110: under the field's diagonal, over the margin's
        directory = tmp_path / f"c{distance}"
        assert main(["campaign", "--config", str(rig), "--strategy", "onoff", "--distance",
                     distance, "--runs", "2", "--particles", "2", "--record",
                     str(directory)]) == 2
        err = capsys.readouterr().err
        assert f"--distance {distance}: legs of {distance} µm do not fit" in err
        assert "Traceback" not in err and not (directory / "campaign.json").exists()


def test_legs_beyond_r_are_not_counted(tmp_path):
    directory = tmp_path / "c"
    cfg = config()
    start(directory, cfg, 3)
    outcome = run_campaign(directory, cfg, 3)
    assert outcome.complete and outcome.result["runs"] == 3
    log = LegLog(directory)  # legs.jsonl joined with another's: 3 more legs
    for leg in read_legs(directory):
        log.append(replace(leg, session=leg.session + 7))
    log.close()
    again = run_campaign(directory, cfg, 3)
    assert again.result["runs"] == 3 and len(read_legs(directory)) == 6
