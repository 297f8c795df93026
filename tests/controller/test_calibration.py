"""Calibration: the speed estimator and the hinge fit, the simulated rig's truth, the files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from navctl.controller.commands.cli import main
from navctl.controller.config import load_config
from navctl.controller.live.calibration import (
    Field,
    Level,
    Track,
    measure_levels,
    msd_fit,
    speed_along_p,
)
from navctl.controller.live.rig import open_rig
from navctl.controller.offline.calibrate import (
    CalibrationError,
    fit_hinge,
    fit_levels,
    orientation_from_run,
)
from navctl.imaging import Tracker
from tests.controller.helpers import run_small


def test_the_hinge_fit_recovers_exact_data():
    intensity = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.68]
    speed = [0.5 * max(i - 0.28, 0) for i in intensity]
    threshold, slope, threshold_se, slope_se = fit_hinge(intensity, speed, [0.005] * 7)
    assert threshold == pytest.approx(0.28, abs=1e-4) and slope == pytest.approx(0.5, rel=1e-3)
    assert 0 < threshold_se < 0.02 and 0 < slope_se < 0.05
    with pytest.raises(ValueError, match="above the threshold"):
        fit_hinge([0.1, 0.2, 0.3], [0.0, 0.0, 0.001], [0.005] * 3)


def test_speed_along_p_is_unbiased_by_diffusion():
    rng = np.random.default_rng(1)
    n, dt, v = 20000, 0.5, 0.15
    phi = np.cumsum(rng.normal(0, 0.1, n))
    tilt = np.abs(np.cos(rng.uniform(0, 1.2, n)))
    p = np.column_stack([np.cos(phi), np.sin(phi)]) * tilt[:, None]
    steps = math.sqrt(2) * v * dt * p[:-1] + rng.normal(0, math.sqrt(2 * 0.027 * dt), (n - 1, 2))
    r = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    estimate, se, used = speed_along_p(Track(r, p, dt))
    assert used == n - 1 and abs(estimate - v) < 4 * se and se < 0.005
    still = np.vstack([[0.0, 0.0], np.cumsum(rng.normal(0, math.sqrt(2 * 0.027 * dt),
                                                        (n - 1, 2)), axis=0)])
    assert abs(speed_along_p(Track(still, p, dt))[0]) < 4 * se
    v_msd, d_t = msd_fit(Track(still, p, dt))
    assert d_t == pytest.approx(0.027, rel=0.1) and v_msd < 0.05  # a cross-check: noisy


def calibrate_sim(seed: int, intensities, dwell_s: float, d_t: float):
    config = load_config(None, {"seed": seed, "sim": {"start_px": [640.0, 512.0],
                                                      "d_t_um2_s": d_t}})
    with open_rig(config) as rig:
        rig.illumination.arm()
        levels = measure_levels(rig.camera, rig.illumination,
                                Tracker(config.imaging_settings()), intensities, dwell_s, 0.5,
                                0.305, 1.45, rig.clock, rig.wait)
    assert rig.safe_off.confirmed
    return fit_levels(levels)


def test_the_simulated_rigs_truth_is_recovered_within_5_percent():
    """Through rendered images and real imaging. The diffusion is a thirtieth of the paper's,
    so that 10 minutes per level measure the method's bias rather than diffusion noise (with
    the paper's D_T, see the next test and the issue note)."""
    fit = calibrate_sim(3, (0.10, 0.20, 0.36, 0.48, 0.60, 0.68), 600.0, 0.027 / 30)
    assert fit.threshold_w_mm2 == pytest.approx(0.28, rel=0.05)
    assert fit.slope_um_s_per_w_mm2 == pytest.approx(0.5, rel=0.05)


def test_with_the_papers_diffusion_the_reported_uncertainty_covers_the_truth():
    fit = calibrate_sim(4, (0.10, 0.30, 0.40, 0.50, 0.60, 0.68), 600.0, 0.027)
    assert abs(fit.threshold_w_mm2 - 0.28) < 3 * fit.threshold_se_w_mm2
    assert abs(fit.slope_um_s_per_w_mm2 - 0.5) < 3 * fit.slope_se_um_s_per_w_mm2
    assert fit.slope_se_um_s_per_w_mm2 < 0.1


def test_the_command_writes_a_versioned_file_that_a_run_uses(capsys, tmp_path):
    out = tmp_path / "propulsion.json"
    assert main(["calibrate", "propulsion", "--intensities", "0.1", "0.4", "0.55", "0.68",
                 "--dwell", "120", "--seed", "1", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"threshold_w_mm2", "slope_um_s_per_w_mm2", "threshold_se_w_mm2",
            "slope_se_um_s_per_w_mm2"} <= set(summary)
    assert summary["safe_off"]["confirmed"]
    data = json.loads(out.read_text())
    assert data["format"] == "navctl-calibration/1" and data["kind"] == "propulsion"
    assert {"created_utc", "rig", "navctl_version", "levels"} <= set(data)
    rig = tmp_path / "rig.toml"
    rig.write_text(f'propulsion_calibration = "{out.name}"\n[strategy]\nv_max_um_s = 0.05\n'
                   "[sim]\nwidth_px = 256\nheight_px = 192\nstart_px = [60.0, 96.0]\n")
    config = load_config(rig)
    assert config.calibration.threshold_w_mm2 == data["threshold_w_mm2"]
    assert main(["--strategy", "onoff", "--config", str(rig), "--max-duration", "10",
                 "--record", str(tmp_path / "rec")]) == 0
    header = json.loads(next((tmp_path / "rec").glob("*/run.json")).read_text())
    assert header["calibration"]["slope_um_s_per_w_mm2"] == data["slope_um_s_per_w_mm2"]
    assert header["calibration_files"]["propulsion"]["created_utc"] == data["created_utc"]


def test_a_calibration_the_laser_cannot_deliver_is_refused(capsys, tmp_path):
    cal = tmp_path / "strong.json"
    cal.write_text(json.dumps({"format": "navctl-calibration/1", "kind": "propulsion",
                               "threshold_w_mm2": 0.28, "slope_um_s_per_w_mm2": 0.5,
                               "max_intensity_w_mm2": 1.5}))
    rig = tmp_path / "rig.toml"
    rig.write_text(f'propulsion_calibration = "{cal.name}"\n')
    assert main(["--strategy", "onoff", "--config", str(rig)]) == 2
    err = capsys.readouterr().err
    assert "maximum intensity 1.5 W/mm² (of the calibration)" in err and "0.25 W" in err


@pytest.mark.parametrize("content, message", [
    ("{}", "not a navctl calibration file"),
    ('{"format": "navctl-calibration/1", "kind": "orientation"}', "expected propulsion"),
])
def test_foreign_calibration_files_are_refused(capsys, tmp_path, content, message):
    cal = tmp_path / "cal.json"
    cal.write_text(content)
    rig = tmp_path / "rig.toml"
    rig.write_text(f'propulsion_calibration = "{cal.name}"\n')
    assert main(["--strategy", "onoff", "--config", str(rig)]) == 2
    assert message in capsys.readouterr().err


def test_orientation_from_a_recorded_run(capsys, tmp_path):
    result, _ = run_small(record=tmp_path / "rec", loop={"max_duration_s": 900.0},
                        target={"distance_um": 40.0}, seed=2)
    orientation = orientation_from_run(tmp_path / "rec" / next(
        (tmp_path / "rec").iterdir()).name)
    assert 1.2 < orientation["in_plane_p_px"] < 1.8
    medians = orientation["angle_median_abs_deg"]
    assert medians["active"] < 35 and 60 < medians["passive"] < 120
    out = tmp_path / "orientation.json"
    assert main(["calibrate", "orientation", result.record_dir, "--out", str(out)]) == 0
    assert "in-plane |p|" in capsys.readouterr().out
    rig = tmp_path / "rig.toml"
    rig.write_text(f'orientation_calibration = "{out}"\n')
    assert load_config(rig).loop.in_plane_p_px == pytest.approx(orientation["in_plane_p_px"])
    assert main(["plot", str(out)]) == 0
    pngs = capsys.readouterr().out.split()
    assert len(pngs) == 2 and all(p.endswith(".png") for p in pngs)


def level(intensity, speed, found=1000, frames=1000, steps=999, cut=False):
    return Level(intensity, speed, 0.005, steps, frames, found, speed, 0.027, frames, cut, 0.0)


def test_a_level_that_lost_the_particle_is_flagged_and_left_out_of_the_fit():
    truth = [level(i, 0.5 * max(i - 0.28, 0)) for i in (0.1, 0.3, 0.4, 0.5, 0.6)]
    lost = level(0.68, 0.01, found=200)  # the particle left: a wrong, low speed
    fit = fit_levels([*truth, lost])
    assert not lost.usable and "particle lost: found in 200 of 1000" in lost.note()
    assert fit.slope_um_s_per_w_mm2 == pytest.approx(0.5, rel=1e-3)
    assert fit.max_intensity_w_mm2 == 0.6  # the fit says nothing beyond the usable levels
    short = level(0.5, 0.11, steps=10)
    assert not short.usable and "only 10 usable steps" in short.note()
    with pytest.raises(CalibrationError, match="only 2 of 4 levels are usable"):
        fit_levels([truth[0], truth[3], lost, short])


def test_the_particle_is_steered_back_to_the_middle_before_a_level(tmp_path):
    config = load_config(None, {"seed": 1, "sim": {"width_px": 320, "height_px": 256,
                                                   "start_px": [40.0, 40.0]}})
    with open_rig(config) as rig:
        rig.illumination.arm()
        levels = measure_levels(rig.camera, rig.illumination,
                                Tracker(config.imaging_settings()), (0.68, 0.1), 20.0, 0.5,
                                0.305, 1.45, rig.clock, rig.wait)
    assert rig.safe_off.confirmed
    field = Field(320, 256)
    assert levels[0].return_s == 0  # the first level starts where the particle is
    assert levels[1].return_s > 0  # near the corner after it: brought back before the next
    assert field.from_centre(*rig.sim.position_px) < field.leave_px  # ... and still there


def test_too_few_usable_levels_exit_1_saying_why(capsys, tmp_path):
    code = main(["calibrate", "propulsion", "--intensities", "0.1", "0.68", "--dwell", "20",
                 "--out", str(tmp_path / "c.json")])
    assert code == 1 and not (tmp_path / "c.json").exists()
    assert "levels are usable, at least 3" in capsys.readouterr().err


def test_a_calibration_is_recorded_as_a_run_is_and_replays(capsys, tmp_path):
    code = main(["calibrate", "propulsion", "--intensities", "0.1", "0.4", "0.6", "0.68",
                 "--dwell", "40", "--record", str(tmp_path / "rec"),
                 "--out", str(tmp_path / "c.json"), "--json"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and summary["rests_on"]["levels"] == 4
    run_dir = Path(summary["record_dir"])
    header = json.loads((run_dir / "run.json").read_text())
    assert header["procedure"] == "calibrate propulsion" and header["start"]["frame_shape"]
    ended = json.loads((run_dir / "summary.json").read_text())
    assert ended["outcome"] == "done" and ended["safe_off"]["confirmed"]
    assert main(["replay", str(run_dir), "--json", "--out", str(tmp_path / "r")]) == 0
    replayed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    steps = (run_dir / "steps.jsonl").read_text().splitlines()
    assert replayed["procedure"] == "calibrate propulsion"
    assert replayed["frames"] == replayed["found"] == len(steps) > 4 * 80
    assert replayed["decisions"]["compared"] == 0  # the procedure set the light, not a law
    notes = {json.loads(line)["note"].split(" (")[0] for line in steps}
    assert {"level 1 of 4: 0.1 W/mm²", "level 4 of 4: 0.68 W/mm²"} <= notes


def test_an_orientation_calibration_says_what_it_rests_on_and_what_it_cannot_say(capsys,
                                                                                tmp_path):
    data = Path(__file__).resolve().parents[1] / "data" / "run_onoff"
    assert main(["calibrate", "orientation", str(data), "--out", str(tmp_path / "o.json"),
                 "--json"]) == 0
    out, err = capsys.readouterr()
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["rests_on"]["found_frames"] == 81
    assert summary["speed_vs_p"]["slope_um_s"] is None  # 2 bins: too few for a line
    assert summary["angle_median_abs_deg"] == {"active": None, "passive": None}
    warnings = [line for line in err.splitlines() if line.startswith("navctl: warning: ")]
    assert any("needs at least 3" in w for w in warnings)
    assert sum("a median needs at least 20" in w for w in warnings) == 2


def test_an_orientation_calibration_from_too_few_frames_is_refused_naming_the_minimum(
        capsys, tmp_path):
    import shutil

    data = Path(__file__).resolve().parents[1] / "data" / "run_onoff"
    run = tmp_path / "short"
    shutil.copytree(data, run)
    lines = (run / "steps.jsonl").read_text().splitlines()
    (run / "steps.jsonl").write_text("\n".join(lines[:30]) + "\n")
    assert main(["calibrate", "orientation", str(run), "--out", str(tmp_path / "o.json")]) == 2
    assert "needs at least 50" in capsys.readouterr().err
