"""``navctl simulate``: the contract's flags, JSON lines and exit codes."""

from __future__ import annotations

import json

import pytest

from navctl.controller.commands.cli import main


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_a_sweep_prints_one_json_line_per_condition(capsys):
    code, out, _ = run(capsys, "simulate", "--strategy", "onoff", "--alpha0", "63", "32",
                       "--distance", "20", "30", "--runs", "8", "--seed", "1", "--json")
    assert code == 0
    rows = [json.loads(line) for line in out.splitlines()]
    assert sorted((r["alpha0_deg"], r["distance_um"]) for r in rows) == [
        (32, 20), (32, 30), (63, 20), (63, 30)]
    for row in rows:
        assert row["strategy"] == "onoff" and row["runs"] == 8
        assert 0.0 <= row["arrived_fraction"] <= 1.0
        for key in ("T_s", "D_um", "E_J_mm2", "S_um"):
            assert set(row[key]) >= {"mean", "std"}


def test_every_strategy_runs(capsys):
    for name in ("onoff", "linscl", "mindev", "always-on", "off"):
        code, out, _ = run(capsys, "simulate", "--strategy", name, "--runs", "4",
                           "--max-duration", "600", "--json")
        assert code == 0 and json.loads(out)["strategy"] == name


def test_flags_reach_the_ensemble(capsys):
    _, out, _ = run(capsys, "simulate", "--strategy", "always-on", "--runs", "3", "--dt", "1.0",
                    "--epsilon", "5", "--max-duration", "100", "--distance", "50", "--json")
    row = json.loads(out)
    assert (row["dt_s"], row["epsilon"], row["max_duration_s"]) == (1.0, 5.0, 100.0)
    assert row["arrived_fraction"] == 0.0  # 50 µm cannot be covered in 100 s at 0.28 µm/s
    assert row["T_s"] == {"mean": None, "std": None}


def test_without_json_a_table_is_printed(capsys):
    code, out, _ = run(capsys, "simulate", "--strategy", "onoff", "--runs", "4")
    assert code == 0 and "strategy" in out and "onoff" in out


@pytest.mark.parametrize("argv, named", [
    (["--strategy", "nope"], "onoff"),
    (["--strategy", "onoff", "--alpha0", "0"], "(0, 180]"),
    (["--strategy", "onoff", "--alpha0", "181"], "(0, 180]"),
    (["--strategy", "onoff", "--distance", "-3"], "distance"),
    (["--strategy", "onoff", "--distance", "1"], "target radius"),
    (["--strategy", "onoff", "--runs", "0"], "--runs '0': must be a whole number in [1,"),
    (["--strategy", "onoff", "--dt", "0"], "--dt '0': must be greater than or equal to 0.01"),
    (["--strategy", "onoff", "--d-r", "-1"], "sim.d_r_1_s"),
    (["--strategy", "onoff", "--max-duration", "1e9"], "--max-duration"),
    (["--strategy", "onoff", "--dt", "nan"], "finite"),
    (["--strategy", "onoff", "--seed", "x"], "seed"),
    (["--alpha0", "63"], "--strategy"),
    (["--strategy", "onoff", "--particles", "0"], "--particles '0': must be greater than"),
    (["--strategy", "onoff", "--particles", "2.5"], "--particles"),
    (["--strategy", "onoff", "--particles", "501"], "--particles '501'"),
    (["--strategy", "onoff", "--particles", "2", "--distance", "600"], "a shorter distance"),
])
def test_bad_values_exit_2_with_one_line(capsys, argv, named):
    code, out, err = run(capsys, "simulate", *argv)
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1 and named in err
    assert "Traceback" not in err


def test_particles_reach_the_ensemble(capsys):
    code, out, _ = run(capsys, "simulate", "--strategy", "onoff", "--runs", "3", "--particles",
                       "4", "--distance", "10", "--json")
    row = json.loads(out)
    assert code == 0 and (row["runs"], row["particles"], row["legs"]) == (3, 4, 12)
    code, out, _ = run(capsys, "simulate", "--strategy", "onoff", "--runs", "3", "--particles",
                       "4", "--distance", "10")
    assert code == 0 and "3 x 4" in out and "legs" in out.splitlines()[0]


def test_too_many_particles_for_the_field_exit_2_with_one_line(capsys, tmp_path):
    small = tmp_path / "small.toml"
    small.write_text("[sim]\nwidth_px = 64\nheight_px = 64\n")  # 19.5 µm: room for 2
    code, out, err = run(capsys, "simulate", "--strategy", "onoff", "--runs", "2",
                         "--particles", "3", "--config", str(small))
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "do not fit" in err and "at most 2" in err
