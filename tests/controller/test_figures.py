"""Figures in every format navctl writes (PNG, PDF, SVG) at the resolution asked for, from every
kind of input ``navctl plot`` reads; bad --format/--dpi values; the labels of the ± and of
the distance l in the figures and in the simulate table."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import pytest

from navctl.controller.commands.cli import main
from navctl.controller.output import run_parsed
from navctl.controller.studies import policy_report, reproduction

DATA = Path(__file__).resolve().parents[1] / "data"


def stat(mean: float, std: float) -> dict[str, float]:
    return {"mean": mean, "std": std}


def sweep_row(alpha0: float, distance: float) -> dict:
    """A row as navctl simulate --json prints it (made up: the figures need no ensemble)."""
    scale = distance / 30.0
    return {"strategy": "onoff", "alpha0_deg": alpha0, "distance_um": distance, "runs": 40,
            "arrived_fraction": 1.0 if distance < 100 else 0.9,
            "T_s": stat(700.0 * scale + 5 * alpha0, 300.0), "D_um": stat(3.0 + alpha0 / 30, 1.2),
            "E_J_mm2": stat(150.0 * scale, 40.0), "S_um": stat(300.0 * scale, 120.0)}


def make_inputs(tmp_path: Path) -> dict[str, Path]:
    """One input of each kind navctl plot reads."""
    run = tmp_path / "run_onoff"
    shutil.copytree(DATA / "run_onoff", run)
    csv = tmp_path / "replay" / "trajectory.csv"
    csv.parent.mkdir()
    csv.write_text("t_s,x_um,y_um\n" + "".join(f"{0.5 * k},{10 + 0.3 * k},{20 + 0.1 * k}\n"
                                                for k in range(30)))
    calibration = tmp_path / "propulsion.json"
    levels = [{"intensity_w_mm2": i, "speed_um_s": 0.5 * max(i - 0.28, 0.0),
               "speed_se_um_s": 0.005, "usable": True, "steps": 100, "cut_short": False}
              for i in (0.1, 0.3, 0.5, 0.7)]
    calibration.write_text(json.dumps({
        "format": "navctl-calibration/1", "kind": "propulsion", "levels": levels,
        "threshold_w_mm2": 0.28, "threshold_se_w_mm2": 0.01, "slope_um_s_per_w_mm2": 0.5,
        "slope_se_um_s_per_w_mm2": 0.02, "rig": "simulated", "created_utc": "2026-01-01",
        "dwell_s": 60.0}))
    sweep = tmp_path / "sweep.jsonl"
    sweep.write_text("".join(json.dumps(sweep_row(a, d)) + "\n"
                             for a in (32, 63) for d in (30, 100)))
    return {"run": run, "trajectory": csv, "calibration": calibration, "sweep": sweep}


def plot(capsys, *argv: str) -> list[Path]:
    assert main(["plot", *argv]) == 0
    return [Path(p) for p in capsys.readouterr().out.split()]


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data.startswith(b"\x89PNG")
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def is_svg(path: Path) -> bool:
    head = path.read_text(encoding="utf-8")[:200].lstrip()
    return head.startswith(("<?xml", "<svg"))


@pytest.mark.parametrize("kind", ["run", "trajectory", "calibration", "sweep"])
def test_every_kind_of_plot_is_written_as_svg_and_pdf(capsys, tmp_path, kind):
    path = make_inputs(tmp_path)[kind]
    for fmt in ("svg", "pdf"):
        written = plot(capsys, str(path), "--out", str(tmp_path / fmt), "--format", fmt)
        assert written and all(p.suffix == f".{fmt}" and p.parent == tmp_path / fmt
                               for p in written)
        for figure in written:
            assert is_svg(figure) if fmt == "svg" else figure.read_bytes().startswith(b"%PDF")


def test_the_dpi_sets_a_pngs_pixel_size_and_the_default_is_150(capsys, tmp_path):
    path = make_inputs(tmp_path)["calibration"]
    (default,) = plot(capsys, str(path), "--out", str(tmp_path / "default"))
    (low,) = plot(capsys, str(path), "--out", str(tmp_path / "low"), "--dpi", "50")
    (high,) = plot(capsys, str(path), "--out", str(tmp_path / "high"), "--dpi", "100",
                   "--format", "png")
    assert default.suffix == ".png"
    (w50, h50), (w100, h100), (w150, _) = png_size(low), png_size(high), png_size(default)
    assert abs(w100 - 2 * w50) <= 2 and abs(h100 - 2 * h50) <= 2
    assert abs(w150 - 3 * w50) <= 3


DPI_RULE = "must be a whole number of dots per inch from 20 to 1200"


@pytest.mark.parametrize("flag, value, allowed", [
    ("--format", "tiff", "must be one of png, pdf, svg"),
    ("--format", "", "must be one of png, pdf, svg"),
    ("--dpi", "0", DPI_RULE),
    ("--dpi", "72.5", DPI_RULE),
    ("--dpi", "many", DPI_RULE),
    ("--dpi", "100000", DPI_RULE),
])
def test_a_bad_format_or_dpi_is_one_line_and_exit_2(capsys, tmp_path, flag, value, allowed):
    path = make_inputs(tmp_path)["calibration"]
    assert main(["plot", str(path), flag, value]) == 2
    out, err = capsys.readouterr()
    assert not out and len(err.strip().splitlines()) == 1, err
    assert f"{flag} {value!r}: {allowed}" in err and "Traceback" not in err
    for report in (reproduction, policy_report):  # as python -m runs them
        argv = ["--out", str(tmp_path / "report"), flag, value]
        assert run_parsed(lambda r=report, a=argv: r.main(a)) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1, err
        assert f"{flag} {value!r}: {allowed}" in err
        assert not (tmp_path / "report").exists()


def test_the_figures_say_distance_l_and_what_their_spread_is(capsys, tmp_path):
    written = plot(capsys, str(make_inputs(tmp_path)["sweep"]), "--format", "svg")
    text = {p.stem: p.read_text(encoding="utf-8") for p in written}
    assert set(text) == {"merit_vs_alpha0", "merit_vs_distance", "fingerprint"}
    assert "distance l (µm)" in text["merit_vs_distance"]  # an axis, as text in the SVG
    assert ">l (µm)<" not in text["merit_vs_distance"]
    for name in ("merit_vs_alpha0", "merit_vs_distance"):
        assert "mean ± SE" in text[name] and "± binomial SE" in text[name]


def test_the_simulate_table_says_what_its_spread_is(capsys):
    assert main(["simulate", "--strategy", "onoff", "--runs", "6", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    assert "mean ± SD (standard deviation" in out.splitlines()[0]
    header = out.splitlines()[1]
    assert "distance l (µm)" in header and "l µm" not in header.replace("l (µm)", "")
    assert "±" in out.splitlines()[3]
