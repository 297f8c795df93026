"""The reproduction report: every section is written, with its figures, from a small ensemble."""

from __future__ import annotations

import json

from navctl.controller.studies import reproduction


def row(alpha0: float, t_mean: float, t_std: float = 10.0, runs: int = 100) -> dict:
    return {"alpha0_deg": alpha0, "runs": runs, "arrived_fraction": 1.0,
            "T_s": {"mean": t_mean, "std": t_std}}


def test_optimum_finds_the_vertex_and_the_tied_range():
    rows = [row(a, 1000 + (a - 60) ** 2) for a in range(20, 101, 10)]
    best, vertex, (lo, hi) = reproduction.optimum(rows, "T_s")
    assert best == 60 and abs(vertex - 60) < 1e-6
    assert (lo, hi) == (60, 60)  # neighbours are 100 s worse, 2 SE = 2.8 s
    noisy = [row(a, 1000 + (a - 60) ** 2, t_std=2000) for a in range(20, 101, 10)]
    _, _, (lo, hi) = reproduction.optimum(noisy, "T_s")
    assert lo < 60 < hi


def test_report_is_written_with_every_section_and_figure(tmp_path, monkeypatch):
    monkeypatch.setattr(reproduction, "ALPHA0_SWEEP", [13, 20, 32, 35, 45, 63, 76, 90])
    monkeypatch.setattr(reproduction, "ARRIVAL_DISTANCES", [10, 30, 100])
    monkeypatch.setattr(reproduction, "DT_SWEEP", [0.1, 0.5, 3.0, 40.0])
    monkeypatch.setattr(reproduction, "D_VS_L_DISTANCES", [10, 50, 100])
    monkeypatch.setattr(reproduction, "EPSILONS", [1, 150, 500])
    assert reproduction.main(["--out", str(tmp_path), "--runs", "12", "--seed", "3"]) == 0
    text = (tmp_path / "reproduction.md").read_text()
    for title, _ in reproduction.SECTIONS:
        assert f"## {title}" in text
    assert text.count("| yes |") + text.count("| **no** |") == 26
    figures = sorted(p.name for p in (tmp_path / "figures").iterdir())
    assert figures == sorted(["alpha0_T.png", "alpha0_D.png", "fingerprint_30um.png",
                              "fingerprint_100um.png", "arrival_vs_l.png", "T_vs_dt.png",
                              "D_vs_l.png", "T_vs_epsilon.png"])
    for name in figures:
        data = (tmp_path / "figures" / name).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 5000
        assert f"(figures/{name})" in text
    studies = json.loads((tmp_path / "reproduction.json").read_text())["studies"]
    assert len(studies["alpha0_30"]) == 8 and studies["alpha0_30"][0]["runs"] == 12
