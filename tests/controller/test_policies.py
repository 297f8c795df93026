"""Policy tables everywhere a strategy works: simulate, run, replay, config; and the shipped
ones."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from navctl.controller.commands.cli import main
from navctl.controller.policy_files import read_policy, shipped_names
from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate
from navctl.strategies.policy import PolicyTable
from tests.controller.helpers import run_small


def onoff_table(path: Path, alpha0: float = 63.0) -> Path:
    path.write_text(json.dumps({
        "format": "navctl-policy/1", "name": "onoff-as-table", "description": "OnOff",
        "axes": [{"feature": "alpha_deg", "edges": [0, alpha0, 180]}],
        "speed_fraction": [1.0, 0.0], "trained": {}}))
    return path


def lines(capsys, *argv: str) -> tuple[int, list[dict], str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, [json.loads(line) for line in out.splitlines() if line.startswith("{")], err


def test_a_table_that_encodes_onoff_63_gives_onoffs_ensemble_numbers(capsys, tmp_path):
    path = onoff_table(tmp_path / "onoff.json")
    argv = ["--runs", "200", "--seed", "4", "--distance", "20", "--json"]
    _, (table,), _ = lines(capsys, "simulate", "--strategy", f"policy:{path}", *argv)
    _, (onoff,), _ = lines(capsys, "simulate", "--strategy", "onoff", *argv)
    for key in ("arrived_fraction", "T_s", "D_um", "E_J_mm2", "S_um"):
        assert table[key] == onoff[key], key
    assert table["strategy"] == f"policy:{path}"


def test_every_condition_at_one_distance_sees_the_same_noise():
    # common random numbers: OnOff 180 and always-on differ only in the v = 0 case at r = r_T,
    # which never happens, so their runs are identical
    s = EnsembleSettings(runs=64)
    a, b = simulate([Condition("onoff", 180.0, 20.0), Condition("always-on", 63.0, 20.0)], s, 2)
    np.testing.assert_array_equal(a.merit.steps, b.merit.steps)
    c, = simulate([Condition("always-on", 63.0, 20.0)], s, 3)
    assert not np.array_equal(c.merit.steps, b.merit.steps)


def test_bad_policies_exit_2_in_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "navctl-policy/1",
                               "axes": [{"feature": "alpha_deg", "edges": [0, 90, 180]}],
                               "speed_fraction": [1.0, 0.0, 1.0]}))
    cases = {
        ("simulate", "--strategy", f"policy:{bad}", "--runs", "4"): "shape",
        ("--strategy", f"policy:{bad}", "--max-duration", "5"): "shape",
        ("--strategy", "policy:no-such-policy", "--max-duration", "5"): "unknown shipped",
        ("simulate", "--strategy", f"policy:{tmp_path}/missing.json", "--runs", "4"):
            "does not exist",
        ("simulate", "--strategy", "policy:", "--runs", "4"): "policy:NAME",
    }
    (tmp_path / "junk.json").write_text("{not json")
    cases[("simulate", "--strategy", f"policy:{tmp_path}/junk.json", "--runs", "4")] = "JSON"
    for argv, named in cases.items():
        code = main(list(argv))
        err = capsys.readouterr().err
        assert code == 2, argv
        assert named in err and "Traceback" not in err, (argv, err)
        assert len(err.strip().splitlines()) == 1, err


def test_the_config_key_takes_a_policy_too(capsys, tmp_path):
    path = onoff_table(tmp_path / "onoff.json")
    config = tmp_path / "rig.toml"
    config.write_text(f'[strategy]\nname = "policy:{path}"\n')
    code, (row,), _ = lines(capsys, "--config", str(config), "--max-duration", "60", "--json")
    assert code == 0 and row["steps"] > 0


def test_a_run_with_a_policy_records_its_table_and_replays_every_decision(capsys, tmp_path):
    path = onoff_table(tmp_path / "onoff.json", alpha0=50.0)
    result, _ = run_small(record=tmp_path, strategy={"name": f"policy:{path}"},
                        target={"distance_um": 8.0}, seed=3)
    assert result.outcome.value == "reached"
    header = json.loads((Path(result.record_dir) / "run.json").read_text())
    assert header["policy"]["axes"][0]["edges"] == [0, 50.0, 180]
    path.unlink()  # the replay decides with the recorded table, not the file
    main(["replay", str(result.record_dir), "--json"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["decisions"]["compared"] == result.step_count
    assert summary["decisions"]["mismatched"] == 0


def test_the_shipped_policies_load_and_name_their_provenance():
    names = shipped_names()
    assert names, "no shipped policies"
    for name in names:
        table = read_policy(name)
        assert isinstance(table, PolicyTable) and table.name == name
        assert {"physics", "distances_um", "weights", "runs", "seed", "navctl"} <= set(
            table.trained), name


@pytest.mark.parametrize("name", ["optimal-30um", "front-100um-w600"])
def test_the_live_loop_with_a_shipped_policy_reaches_the_target_and_replays(capsys, tmp_path,
                                                                          name):
    result, _ = run_small(record=tmp_path, strategy={"name": f"policy:{name}"},
                        target={"distance_um": 6.0}, seed=5)
    assert result.outcome.value == "reached"
    main(["replay", str(result.record_dir), "--json"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["decisions"]["compared"] == result.step_count > 0
    assert summary["decisions"]["mismatched"] == 0
