"""``navctl optimize``: deterministic for a seed, never worse than its start, a valid file with
its provenance; the physics flags; bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from navctl.controller.commands.cli import main
from navctl.controller.studies.ensemble import EnsembleSettings
from navctl.controller.studies.family import ConeFamily
from navctl.controller.studies.optimize import Objective, search
from navctl.strategies.policy import PolicyTable

TINY = ["optimize", "--distance", "10", "--runs", "16", "--budget-s", "2", "--seed", "1",
        "--json"]


def optimize(capsys, *argv: str) -> tuple[int, dict, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, json.loads(out) if out.strip() else {}, err


def test_a_tiny_optimisation_is_deterministic_and_writes_a_valid_table(capsys, tmp_path):
    (tmp_path / "x").mkdir()
    a, b = tmp_path / "a.json", tmp_path / "x" / "a.json"
    code, first, err = optimize(capsys, *TINY, "--out", str(a))
    assert code == 0 and "generation" in err
    _, second, _ = optimize(capsys, *TINY, "--out", str(b))
    assert a.read_text() == b.read_text()
    for key in ("objective", "T_s", "D_um", "E_J_mm2", "S_um", "arrived_fraction",
                "evaluations", "generations"):
        assert first[key] == second[key], key
    table = PolicyTable.from_mapping(json.loads(a.read_text()))
    assert table.name == "a" and first["policy"] == str(a)
    trained = table.trained
    assert trained["seed"] == 1 and trained["distances_um"] == [10.0]
    assert trained["runs"] == 16 and trained["physics"]["d_r_1_s"] == pytest.approx(1 / 120)
    assert first["objective_validation"] <= first["objective_start_validation"]
    assert first["evaluations"] > 1


def test_the_search_is_never_worse_than_its_start():
    family = ConeFamily()
    objective = Objective((12.0,), weight_d=50.0)
    for seed in range(3):
        result = search(family, family.uniform(63.0), objective, EnsembleSettings(runs=32),
                        seed, budget_s=1.0, name="t")
        assert result.validation_objective <= result.start_objective
        assert result.history == sorted(result.history, reverse=True)  # the best only improves


def test_a_table_of_the_family_decides_its_cones():
    family = ConeFamily()
    cones = np.arange(family.size) * 7.0 + 10.0
    table = family.table(cones, "t")
    back, params = ConeFamily.of_table(PolicyTable.from_mapping(table.to_mapping()))
    assert back == family and np.array_equal(params, family.clip(cones))
    uniform = family.table(family.uniform(63.0), "onoff")
    assert np.array_equal(uniform.speed_fraction[..., :63], np.ones((2, 6, 2, 63)))
    assert not uniform.speed_fraction[..., 63:].any()


def test_a_search_continues_from_a_table_of_the_family(capsys, tmp_path):
    start = tmp_path / "start.json"
    assert optimize(capsys, *TINY, "--out", str(start))[0] == 0
    code, row, _ = optimize(capsys, *TINY, "--out", str(tmp_path / "next.json"), "--start",
                            f"policy:{start}")
    assert code == 0 and row["evaluations"] >= 1
    foreign = tmp_path / "onoff.json"
    foreign.write_text(json.dumps({"format": "navctl-policy/1", "axes": [
        {"feature": "alpha_deg", "edges": [0, 63, 180]}], "speed_fraction": [1, 0]}))
    code, _, err = optimize(capsys, *TINY, "--out", str(tmp_path / "x.json"), "--start",
                            f"policy:{foreign}")
    assert code == 2 and "cone family" in err


def test_the_physics_flags_and_the_config_reach_the_search(capsys, tmp_path):
    config = tmp_path / "rig.toml"
    config.write_text("[sim]\nd_r_1_s = 0.02\nepsilon = 2.0\n")
    out = tmp_path / "p.json"
    code, _, _ = optimize(capsys, *TINY, "--out", str(out), "--config", str(config), "--d-t",
                          "0.05", "--v-max", "0.15", "--target-diameter", "3", "--dt", "1",
                          "--max-duration", "7200")
    assert code == 0
    physics = json.loads(out.read_text())["trained"]["physics"]
    assert physics | {"threshold_w_mm2": 0} == {
        "dt_s": 1.0, "max_duration_s": 7200.0, "v_max_um_s": 0.15, "target_diameter_um": 3.0,
        "d_t_um2_s": 0.05, "d_r_1_s": 0.02, "epsilon": 2.0, "threshold_w_mm2": 0,
        "slope_um_s_per_w_mm2": 0.5, "max_intensity_w_mm2": physics["max_intensity_w_mm2"]}


@pytest.mark.parametrize("argv, named", [
    (["--weight-d", "-1"], "--weight-d"),
    (["--weight-e", "nan"], "weight"),
    (["--budget-s", "0"], "--budget-s"),
    (["--d-t", "-1"], "--d-t"),
    (["--dt", "0"], "--dt"),
    (["--epsilon", "1e9"], "--epsilon"),
    (["--v-max", "50"], "v_max"),
    (["--distance", "1"], "target radius"),
    (["--scheduler", "nowhere"], "tcp://HOST:PORT"),
    (["--start", "onoff"], "--start"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, tmp_path, argv, named):
    out = tmp_path / "p.json"
    code = main([*TINY, "--out", str(out), *argv])
    err = capsys.readouterr().err
    assert code == 2 and named in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_out_must_be_a_file_in_a_folder(capsys, tmp_path):
    for out in (tmp_path, tmp_path / "missing" / "p.json"):
        assert main([*TINY, "--out", str(out)]) == 2
        assert "--out" in capsys.readouterr().err
