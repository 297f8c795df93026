"""The reproduction report: the paper's simulation claims beside navctl's numbers.

    python -m navctl.controller.studies.reproduction --out DIR [--runs 600] [--seed 1]
        [--format png|pdf|svg] [--dpi N]

Runs six ensemble studies with the paper's parameters, writes ``DIR/reproduction.md`` (claims,
numbers, verdicts, and the command that made it), the figures under ``DIR/figures/`` (PNG at
150 dots per inch unless ``--format``/``--dpi`` say otherwise) and every row under
``DIR/reproduction.json`` (the same rows ``navctl simulate --json`` prints). ``--out docs``
rewrites the shipped report. Verdicts follow the explicit rules printed beside them; nothing is
tuned to the paper. Every ± says what it is: SD (standard deviation over the runs that arrived)
or SE (standard error).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from navctl.controller.offline import plots
from navctl.controller.output import (
    DEFAULT_DPI,
    OneLineParser,
    add_figure_flags,
    run_parsed,
)
from navctl.controller.progress import Progress
from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate
from navctl.sim_camera.physics import DiffusionParams

Row = dict[str, Any]

ALPHA0_SWEEP = [10, 13, 16, 20, 25, 30, 32, 35, 40, 45, 50, 55, 60, 63, 66, 70, 76, 80, 90,
                100, 110, 120]
ARRIVAL_DISTANCES = [10, 20, 30, 50, 75, 100]
DT_SWEEP = [0.1, 0.25, 0.5, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 40.0]
D_VS_L_DISTANCES = [10, 20, 30, 50, 75, 100, 150]
D_OPTIMAL_CANDIDATES = [20, 27, 35, 45]
EPSILONS = [1, 2, 5, 10, 20, 50, 100, 150, 200, 500, 1000]


@dataclass(frozen=True)
class Figures:
    """Where the report's figures go (``out/figures``), in which format and resolution."""

    out: Path
    fmt: str = "png"
    dpi: int = DEFAULT_DPI

    def path(self, name: str) -> Path:
        """The file of the figure ``name`` (no suffix)."""
        return self.out / "figures" / f"{name}.{self.fmt}"

    def link(self, name: str) -> str:
        """The figure's path as the report links it (relative to the report)."""
        return f"figures/{name}.{self.fmt}"


@dataclass(frozen=True)
class Claim:
    """One statement of the paper, navctl's number for it, and whether they agree."""

    paper: str
    navctl: str
    agrees: bool
    rule: str


def _mean(row: Row, key: str) -> float:
    value = row[key]["mean"]
    return math.nan if value is None else float(value)


def _sem(row: Row, key: str) -> float:
    return plots.standard_error(row, key)


def _find(rows: Sequence[Row], **match: Any) -> Row:
    for row in rows:
        if all(row[k] == v for k, v in match.items()):
            return row
    raise KeyError(match)


def optimum(rows: Sequence[Row], key: str) -> tuple[float, float, tuple[float, float]]:
    """(alpha0 of the smallest mean, vertex of a parabola fitted around it, the alpha0 range
    whose means are within 2 standard errors of the smallest)."""
    ordered = sorted(rows, key=lambda r: r["alpha0_deg"])
    alpha = np.array([r["alpha0_deg"] for r in ordered], dtype=float)
    mean = np.array([_mean(r, key) for r in ordered])
    sem = np.array([_sem(r, key) for r in ordered])
    best = int(np.nanargmin(mean))
    near = (np.abs(alpha - alpha[best]) <= 20) & np.isfinite(mean)  # NaN: none arrived
    vertex = float(alpha[best])
    if np.count_nonzero(near) >= 3:
        a, b, _ = np.polyfit(alpha[near], mean[near], 2)
        vertex = float(-b / (2 * a)) if a > 0 else vertex
    tied = alpha[mean - 2 * np.hypot(sem, sem[best]) <= mean[best]]
    return float(alpha[best]), vertex, (float(tied.min()), float(tied.max()))


class Studies:
    """Runs the conditions of every study through one ensemble, condition by condition."""

    def __init__(self, runs: int, seed: int) -> None:
        self.settings = EnsembleSettings(runs=runs)
        self.seed = seed
        self.rows: dict[str, list[Row]] = {}

    def run(self, name: str, conditions: Sequence[Condition],
            settings: EnsembleSettings | None = None) -> list[Row]:
        results = simulate(conditions, settings or self.settings, seed=self.seed,
                           progress=Progress(f"reproduction: {name}: runs"))
        self.rows[name] = [r.summary() for r in results]
        return self.rows[name]

    def run_each(self, name: str, variants: Sequence[tuple[Condition, EnsembleSettings]]
                 ) -> list[Row]:
        rows = []
        for cond, settings in variants:
            rows.append(simulate([cond], settings, seed=self.seed)[0].summary())
        self.rows[name] = rows
        return rows


def run_all(runs: int, seed: int, log: Callable[[str], None]) -> dict[str, list[Row]]:
    s = Studies(runs, seed)
    for l_um in (30, 100):
        log(f"1. OnOff alpha0 sweep at l = {l_um} µm")
        s.run(f"alpha0_{l_um}", [Condition("onoff", a, l_um) for a in ALPHA0_SWEEP])
    log("2. strategy tables (OnOff rows come from the sweeps)")
    s.run("table_extra", [Condition("linscl", 63, 30), Condition("mindev", 63, 30),
                          Condition("mindev", 63, 100)])
    log("3. arrival probability versus l")
    s.run("arrival", [Condition(name, 63, d) for name in ("off", "always-on", "onoff")
                      for d in ARRIVAL_DISTANCES])
    log("4. T versus the sampling period dt")
    s.run_each("dt", [(Condition("onoff", 63, 30), replace(s.settings, dt_s=dt))
                      for dt in DT_SWEEP])
    log("5. D versus l, MinDev and the D-optimal OnOff")
    s.run("d_vs_l", [Condition("mindev", 63, d) for d in D_VS_L_DISTANCES]
          + [Condition("onoff", a, d) for d in D_VS_L_DISTANCES for a in D_OPTIMAL_CANDIDATES])
    log("6. T versus the rotation-control factor epsilon")
    s.run_each("epsilon", [
        (Condition("onoff", 63, 30), replace(s.settings, diffusion=DiffusionParams(epsilon=e)))
        for e in EPSILONS])
    return s.rows


# -- the six sections --------------------------------------------------------------------------

def section_alpha0(rows: dict[str, list[Row]], figures: Figures) -> tuple[list[Claim], str]:
    claims = []
    text = []
    for l_um, paper_t, paper_d in ((30, 63, 32), (100, 76, 35)):
        sweep = rows[f"alpha0_{l_um}"]
        for key, paper in (("T_s", paper_t), ("D_um", paper_d)):
            best, vertex, (lo, hi) = optimum(sweep, key)
            claims.append(Claim(
                f"OnOff at l = {l_um} µm: {key[0]} is smallest at alpha0 = {paper}°",
                f"smallest mean at {best:g}°, parabola vertex {vertex:.0f}°, "
                f"within 2 SE of the minimum: {lo:g}°–{hi:g}°",
                lo <= paper <= hi or abs(vertex - paper) <= 5,
                "paper's angle within the 2-SE range, or the vertex within 5°",
            ))
    sweeps = {f"l = {d} µm": rows[f"alpha0_{d}"] for d in (30, 100)}
    for key, name, paper_optima in (("T_s", "T", [63, 76]), ("D_um", "D", [32, 35])):
        plots.merit_curves(sweeps, "alpha0_deg", [key], figures.path(f"alpha0_{name}"),
                           x_label="alpha0 (°)", dpi=figures.dpi,
                           marks={"paper: optima at 30, 100 µm": paper_optima},
                           title=f"OnOff: {name} versus alpha0 (error bars: ± SE)")
        text.append(f"![OnOff {name} versus alpha0]({figures.link(f'alpha0_{name}')})")
    return claims, "\n".join(text)


def _table(rows: Sequence[Row], labels: Sequence[str]) -> str:
    lines = ["| strategy | T (s), mean ± SD | D (µm), mean ± SD | E (J/mm²), mean ± SD | "
             "S (µm), mean ± SD |", "|---|---|---|---|---|"]
    for label, row in zip(labels, rows, strict=True):
        cells = [f"{_mean(row, k):.{d}f} ± {row[k]['std']:.{d}f}"
                 for k, d in (("T_s", 0), ("D_um", 2), ("E_J_mm2", 0), ("S_um", 0))]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    norm = {k: [_mean(r, k) for r in rows] for k in plots.FIGURES}
    lines += ["", "Normalised fingerprint (each criterion divided by its mean over the strategies;"
              " below 1 is better):", "", "| strategy | T | D | E | S |", "|---|---|---|---|---|"]
    for j, label in enumerate(labels):
        lines.append(f"| {label} | " + " | ".join(
            f"{norm[k][j] / np.mean(norm[k]):.2f}" for k in plots.FIGURES) + " |")
    return "\n".join(lines)


def _normalised(rows: Sequence[Row]) -> dict[str, list[float]]:
    out = {}
    for k in plots.FIGURES:
        values = [_mean(r, k) for r in rows]
        out[k] = [v / float(np.mean(values)) for v in values]
    return out


def section_tables(rows: dict[str, list[Row]], figures: Figures) -> tuple[list[Claim], str]:
    s30, s100, extra = rows["alpha0_30"], rows["alpha0_100"], rows["table_extra"]
    t30 = [_find(s30, alpha0_deg=13), _find(s30, alpha0_deg=32), _find(s30, alpha0_deg=63),
           _find(extra, strategy="linscl", distance_um=30),
           _find(extra, strategy="mindev", distance_um=30)]
    labels30 = ["OnOff 13°", "OnOff 32°", "OnOff 63°", "LinScl 63°", "MinDev"]
    t100 = [_find(s100, alpha0_deg=76), _find(s100, alpha0_deg=35),
            _find(extra, strategy="mindev", distance_um=100)]
    labels100 = ["OnOff 76°", "OnOff 35°", "MinDev"]
    t_s = [_mean(r, "T_s") for r in t30]
    d_um = [_mean(r, "D_um") for r in t30]
    e_j = [_mean(r, "E_J_mm2") for r in t30]
    n30, n100 = _normalised(t30), _normalised(t100)
    claims = [
        Claim("l = 30 µm: T varies by more than a factor of three between the strategies",
              f"max/min T = {max(t_s) / min(t_s):.2f}", max(t_s) / min(t_s) > 3, "ratio > 3"),
        Claim("T is shortest for OnOff 63° and grows as alpha0 decreases",
              f"T = {t_s[2]:.0f} (63°) < {t_s[1]:.0f} (32°) < {t_s[0]:.0f} (13°) s",
              t_s[2] == min(t_s) and t_s[2] < t_s[1] < t_s[0], "ordering of the means"),
        Claim("LinScl 63° and MinDev are slower than OnOff 63° and OnOff 32°",
              f"LinScl {t_s[3]:.0f} s, MinDev {t_s[4]:.0f} s vs "
              f"OnOff {t_s[2]:.0f} / {t_s[1]:.0f} s",
              min(t_s[3], t_s[4]) > max(t_s[1], t_s[2]), "ordering of the means"),
        Claim("D and E vary by less than a factor of two",
              f"max/min D = {max(d_um) / min(d_um):.2f}, max/min E = {max(e_j) / min(e_j):.2f}",
              max(d_um) / min(d_um) < 2 and max(e_j) / min(e_j) < 2, "both ratios < 2"),
        Claim("fingerprint: OnOff 63° is best in T and S, worse (> 1) in D and E",
              f"OnOff 63°: T {n30['T_s'][2]:.2f}, S {n30['S_um'][2]:.2f}, "
              f"D {n30['D_um'][2]:.2f}, E {n30['E_J_mm2'][2]:.2f}",
              n30["T_s"][2] == min(n30["T_s"]) and n30["S_um"][2] == min(n30["S_um"])
              and n30["D_um"][2] > 1 and n30["E_J_mm2"][2] > 1,
              "T, S smallest of the five; D, E above 1"),
        Claim("fingerprint: OnOff 32° performs equally well at all figures",
              "OnOff 32°: " + ", ".join(f"{k[0]} {n30[k][1]:.2f}" for k in plots.FIGURES),
              all(n30[k][1] <= 1 for k in plots.FIGURES)
              and max(n30[k][1] for k in plots.FIGURES) - min(n30[k][1] for k in plots.FIGURES)
              <= 0.2,
              "no weak criterion: none above 1, all within 0.2 of each other"),
        Claim("fingerprint: MinDev optimises D at the expense of all other figures (l = 30)",
              "MinDev: " + ", ".join(f"{k[0]} {n30[k][4]:.2f}" for k in plots.FIGURES),
              n30["D_um"][4] == min(n30["D_um"])
              and all(n30[k][4] > 1 for k in ("T_s", "E_J_mm2", "S_um")),
              "D smallest of the five; T, E, S above 1"),
        Claim("l = 100 µm: D is significantly smaller for MinDev, with a small spread",
              f"D (mean ± SD) = {_mean(t100[2], 'D_um'):.2f} ± {t100[2]['D_um']['std']:.2f} "
              "(MinDev) vs "
              f"{_mean(t100[1], 'D_um'):.2f} ± {t100[1]['D_um']['std']:.2f} (OnOff 35°), "
              f"{_mean(t100[0], 'D_um'):.2f} ± {t100[0]['D_um']['std']:.2f} (OnOff 76°)",
              _mean(t100[2], "D_um") + 4 * _sem(t100[2], "D_um")
              < _mean(t100[1], "D_um") - 4 * _sem(t100[1], "D_um")
              and t100[2]["D_um"]["std"] < min(t100[0]["D_um"]["std"], t100[1]["D_um"]["std"]),
              "MinDev's D 4 SE below OnOff 35°'s, and the smallest SD"),
        Claim("l = 100 µm: OnOff 76° is very good in T and S but bad in D",
              "OnOff 76°: " + ", ".join(f"{k[0]} {n100[k][0]:.2f}" for k in plots.FIGURES),
              n100["T_s"][0] < 1 and n100["S_um"][0] < 1
              and n100["D_um"][0] == max(n100["D_um"]),
              "T, S below 1; D the largest of the three"),
        Claim("l = 100 µm: OnOff 35° is a good trade-off between all figures",
              "OnOff 35°: " + ", ".join(f"{k[0]} {n100[k][1]:.2f}" for k in plots.FIGURES),
              all(n100[k][1] <= 1.2 for k in plots.FIGURES), "all at most 1.2"),
        Claim("l = 100 µm: MinDev optimises D at the expense of all other figures",
              "MinDev: " + ", ".join(f"{k[0]} {n100[k][2]:.2f}" for k in plots.FIGURES),
              n100["D_um"][2] == min(n100["D_um"])
              and all(n100[k][2] > 1 for k in ("T_s", "E_J_mm2", "S_um")),
              "D smallest; T, E, S above 1"),
    ]
    plots.fingerprint(t30, labels30, figures.path("fingerprint_30um"),
                      "Figures of merit / their mean over the strategies", dpi=figures.dpi)
    plots.fingerprint(t100, labels100, figures.path("fingerprint_100um"),
                      "Figures of merit / their mean over the strategies", dpi=figures.dpi)
    runs = t30[0]["runs"]
    text = "\n".join([
        f"**l = 30 µm** (mean ± SD, the standard deviation over the runs that arrived; {runs} "
        "runs per strategy)", "", _table(t30, labels30), "",
        f"![fingerprint, l = 30 µm]({figures.link('fingerprint_30um')})", "",
        "**l = 100 µm** (mean ± SD, as above)", "", _table(t100, labels100), "",
        f"![fingerprint, l = 100 µm]({figures.link('fingerprint_100um')})",
    ])
    return claims, text


def section_arrival(rows: dict[str, list[Row]], figures: Figures) -> tuple[list[Claim], str]:
    arrival = rows["arrival"]

    def frac(name: str, d: float) -> tuple[float, float]:
        row = _find(arrival, strategy=name, distance_um=d)
        f = row["arrived_fraction"]
        return f, math.sqrt(max(f * (1 - f), 1e-12) / row["runs"])

    claims = []
    for name, d, paper, value in (("off", 30, "about 15 %", 0.15),
                                  ("always-on", 30, "about 25 % (text: below 25 %)", 0.25),
                                  ("always-on", 100, "about 10 %", 0.10)):
        f, se = frac(name, d)
        claims.append(Claim(f"{name} at l = {d} µm arrives within 6 h in {paper}",
                            f"{100 * f:.1f} % ± {100 * se:.1f} % (± SE)", abs(f - value) <= 0.05,
                            "within 5 percentage points"))
    f, _ = frac("off", 100)
    runs = _find(arrival, strategy="off", distance_um=100)["runs"]
    claims.append(Claim("off at l = 100 µm arrives in fewer than 1 of 600 runs",
                        f"{round(f * runs)} of {runs} runs", f * runs < 1.5 * runs / 600,
                        "at most 1 in 600 (equal counts as borderline agreement)"))
    onoff = [frac("onoff", d)[0] for d in ARRIVAL_DISTANCES]
    claims.append(Claim("with control (OnOff) all particles arrive",
                        f"lowest arrival fraction over l: {100 * min(onoff):.1f} %",
                        min(onoff) == 1.0, "100 % at every l"))
    series = {name: [_find(arrival, strategy=name, distance_um=d) for d in ARRIVAL_DISTANCES]
              for name in ("off", "always-on", "onoff")}
    plots.arrival(series, figures.path("arrival_vs_l"),
                  title="Arrival within 6 h versus the distance l", dpi=figures.dpi)
    return claims, f"![arrival probability versus l]({figures.link('arrival_vs_l')})"


def section_dt(rows: dict[str, list[Row]], figures: Figures) -> tuple[list[Claim], str]:
    dt_rows = rows["dt"]
    base = _find(dt_rows, dt_s=0.1)
    flat = [r for r in dt_rows if r["dt_s"] <= 3.0]
    worst = max(abs(_mean(r, "T_s") - _mean(base, "T_s"))
                / math.hypot(_sem(r, "T_s"), _sem(base, "T_s")) for r in flat)
    big = _find(dt_rows, dt_s=max(DT_SWEEP))
    claims = [
        Claim("OnOff 63°: T does not depend on dt below about 3 s",
              f"T(0.1 s) = {_mean(base, 'T_s'):.0f} s; for dt <= 3 s the largest difference "
              f"is {worst:.1f} standard errors", worst <= 3.0, "every dt <= 3 s within 3 SE"),
        Claim("T increases strongly for large dt",
              f"T({max(DT_SWEEP):g} s) = {_mean(big, 'T_s'):.0f} s "
              f"({_mean(big, 'T_s') / _mean(base, 'T_s'):.1f} x T(0.1 s))",
              _mean(big, "T_s") > 1.5 * _mean(base, "T_s"), "more than 1.5 x"),
    ]
    plots.merit_curves({"OnOff 63°, l = 30 µm": dt_rows}, "dt_s", ["T_s"],
                       figures.path("T_vs_dt"), x_label="dt (s)", log_x=True, dpi=figures.dpi,
                       marks={"dt = 0.5 s": [0.5], "1/D_R = 120 s": [120.0]},
                       title="OnOff 63°: T versus the sampling period")
    return claims, f"![T versus dt]({figures.link('T_vs_dt')})"


def section_d_vs_l(rows: dict[str, list[Row]], figures: Figures) -> tuple[list[Claim], str]:
    d_rows = rows["d_vs_l"]
    mindev = [_find(d_rows, strategy="mindev", distance_um=d) for d in D_VS_L_DISTANCES]
    best_onoff = [min((_find(d_rows, strategy="onoff", distance_um=d, alpha0_deg=a)
                       for a in D_OPTIMAL_CANDIDATES), key=lambda r: _mean(r, "D_um"))
                  for d in D_VS_L_DISTANCES]
    ratio_small = _mean(best_onoff[0], "D_um") / _mean(mindev[0], "D_um")
    ratio_large = _mean(best_onoff[-1], "D_um") / _mean(mindev[-1], "D_um")
    i50 = D_VS_L_DISTANCES.index(50)
    grow_mindev = _mean(mindev[-1], "D_um") / _mean(mindev[i50], "D_um")
    grow_onoff = _mean(best_onoff[-1], "D_um") / _mean(best_onoff[i50], "D_um")
    claims = [
        Claim("for small l, D is similar for OnOff (D-optimal alpha0) and MinDev",
              f"D(OnOff)/D(MinDev) = {ratio_small:.2f} at l = {D_VS_L_DISTANCES[0]} µm",
              ratio_small < 1.3, "ratio below 1.3"),
        Claim("for increasing l, D almost saturates for MinDev but keeps growing for OnOff",
              f"from 50 to {D_VS_L_DISTANCES[-1]} µm D grows x{grow_mindev:.2f} (MinDev) vs "
              f"x{grow_onoff:.2f} (OnOff); ratio at {D_VS_L_DISTANCES[-1]} µm {ratio_large:.2f}",
              grow_mindev < grow_onoff and ratio_large > ratio_small,
              "MinDev grows less, and the gap widens"),
    ]
    chosen = ", ".join(f"{d}: {r['alpha0_deg']:g}°"
                       for d, r in zip(D_VS_L_DISTANCES, best_onoff, strict=True))
    plots.merit_curves({"MinDev": mindev, "OnOff, D-optimal alpha0": best_onoff},
                       "distance_um", ["D_um"], figures.path("D_vs_l"),
                       x_label=plots.DISTANCE_LABEL, error="std", dpi=figures.dpi,
                       title="D versus the distance l (band: mean ± SD)")
    return claims, (f"D-optimal OnOff alpha0 per l (from {D_OPTIMAL_CANDIDATES}°): {chosen}.\n\n"
                    f"![D versus l]({figures.link('D_vs_l')})")


def section_epsilon(rows: dict[str, list[Row]], figures: Figures) -> tuple[list[Claim], str]:
    eps_rows = rows["epsilon"]
    t = {r["epsilon"]: _mean(r, "T_s") for r in eps_rows}
    best = min(t.values())
    r150 = _find(eps_rows, epsilon=150)
    beyond = [r for r in eps_rows if r["epsilon"] >= 150]
    spread = max(abs(_mean(r, "T_s") - _mean(r150, "T_s"))
                 / math.hypot(_sem(r, "T_s"), _sem(r150, "T_s")) for r in beyond)
    claims = [
        Claim("rotation control improves T by more than a factor of two",
              f"T(eps = 1) / min T = {t[1] / best:.2f}", t[1] / best > 2, "ratio > 2"),
        Claim("above eps of about 150 the improvement saturates",
              f"for eps >= 150, T stays within {spread:.1f} SE of T(150) = {t[150]:.0f} s",
              spread <= 3.0, "every eps >= 150 within 3 SE of T(150)"),
    ]
    plots.merit_curves({"OnOff 63°, l = 30 µm": eps_rows}, "epsilon", ["T_s"],
                       figures.path("T_vs_epsilon"), x_label="epsilon", log_x=True,
                       dpi=figures.dpi,
                       marks={"eps = 150": [150]}, title="OnOff 63°: T versus epsilon")
    return claims, f"![T versus epsilon]({figures.link('T_vs_epsilon')})"


SECTIONS: list[tuple[str, Callable[[dict[str, list[Row]], Figures],
                                    tuple[list[Claim], str]]]] = [
    ("1. OnOff: T and D versus alpha0", section_alpha0),
    ("2. Strategy tables and normalised fingerprints", section_tables),
    ("3. Arrival probability within six hours, without and with control", section_arrival),
    ("4. T versus the sampling period dt", section_dt),
    ("5. D versus the target distance l", section_d_vs_l),
    ("6. Rotation control: T versus epsilon", section_epsilon),
]


def write_report(rows: dict[str, list[Row]], figures: Figures, runs: int, seed: int,
                 elapsed_s: float, notes: str, command: str) -> tuple[int, int]:
    """Write ``reproduction.md`` (its "Generated by" line quotes ``command``), the figures and
    ``reproduction.json`` into ``figures.out``; returns (claims that agree, claims)."""
    out = figures.out
    body, agree, total = [], 0, 0
    for title, section in SECTIONS:
        claims, text = section(rows, figures)
        body += [f"## {title}", "", "| paper | navctl | agrees | rule |", "|---|---|---|---|"]
        for c in claims:
            body.append(f"| {c.paper} | {c.navctl} | {'yes' if c.agrees else '**no**'} | "
                        f"{c.rule} |")
            agree += c.agrees
            total += 1
        body += ["", text, ""]
    header = [
        "# Reproduction of the paper's simulation results",
        "",
        f"Generated by `{command}` in {elapsed_s:.0f} s; do not edit by hand. Parameters: "
        "D_T = 0.027 µm²/s, D_R = 1/120 s⁻¹, v_max = 0.2 µm/s, dt = 0.5 s, sigma_T = 4.2 µm, "
        f"6 h limit, {runs} runs per condition, p pointing at the target at the start, "
        "E from the default calibration (I_th = 0.28 W/mm², 0.5 µm/s per W/mm²). "
        "Statistics are over the runs that arrived: ± SD is their standard deviation, ± SE "
        "the standard error of the mean (of a fraction of runs: the binomial standard error).",
        "",
        f"**{agree} of {total} claims agree.** Where a claim does not, see the notes at the end.",
        "",
    ]
    text = "\n".join(header + body + ["## Notes on the differences", "", notes, ""])
    (out / "reproduction.md").write_text(text)
    (out / "reproduction.json").write_text(json.dumps(
        {"runs": runs, "seed": seed, "studies": rows}, indent=1, allow_nan=False,
        default=lambda o: None))
    return agree, total


NOTES = """\
- **E of OnOff 63° at l = 30 µm.** The paper's fingerprint shows OnOff 63° worse than average in
  E; in navctl it is about average. navctl's OnOff E hardly depends on alpha0 (13°, 32°, 63°:
  see the table): the propelled time needed to cover 30 µm is nearly the same, only the waiting
  time differs. OnOff 63°'s *relative* E is therefore set by the other strategies in the mean,
  and LinScl is the most expensive of them here, because each of its reduced speeds still pays
  the threshold intensity (v = k (I - I_th): the first 0.28 W/mm² move nothing). If the paper
  charged LinScl's intensity differently (say I proportional to v), its fingerprint would rank
  OnOff 63° higher. navctl keeps E exactly as defined, sum of the commanded I dt through the
  calibration, and reports the difference rather than tune it away.
- **Arrival of the always-on particle at 30 µm.** The caption of the paper's arrival-probability
  figure says "about 25 %", its text "below 25 %". navctl finds about 20 %, consistent with
  the text.
- **The optima of alpha0** are flat: T at l = 30 µm changes by only a few percent between about
  55° and 80°, comparable to the statistical error of 600 runs. The report therefore gives the
  range of alpha0 that is statistically indistinguishable from the minimum, not just its argmin.
- **MinDev on the line.** The paper leaves MinDev undefined on the line r0 -> r_T (y = 0, e.g. at
  the start). navctl propels there only when p points into the target circle (see
  `strategies/laws.py`). This matters only at the first step.
- **"OnOff 32° performs equally well at all figures"** is read as "no weak criterion": none
  above 1 and all within 0.2 of each other. (A first version of this report read it as "all
  within 0.8–1.2"; OnOff 32° is *better* than average in all four, T and S by 25 %, so that
  rule mis-stated the claim.)
- Any claim marked **no** above that is not discussed here appeared after a change of the seed or
  the number of runs: the verdict rules are fixed, the numbers are what the ensemble produced.
"""


PROG = "python -m navctl.controller.studies.reproduction"


def command_line(args: argparse.Namespace) -> str:
    """The command that makes this report again: every argument explicit, --out as given."""
    return shlex.join([*PROG.split(), "--out", str(args.out), "--runs", str(args.runs),
                       "--seed", str(args.seed), "--format", args.format,
                       "--dpi", str(args.dpi)])


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog=PROG, description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--out", type=Path, required=True,
                        help="the folder to write the report into (docs: the shipped one)")
    parser.add_argument("--runs", type=int, default=600)
    parser.add_argument("--seed", type=int, default=1)
    add_figure_flags(parser)
    args = parser.parse_args(argv)
    start = time.perf_counter()

    def log(message: str) -> None:
        print(f"[{time.perf_counter() - start:5.1f} s] {message}", file=sys.stderr, flush=True)

    rows = run_all(args.runs, args.seed, log)
    elapsed = time.perf_counter() - start
    agree, total = write_report(rows, Figures(args.out, args.format, args.dpi), args.runs,
                                args.seed, elapsed, NOTES, command_line(args))
    log(f"wrote {args.out / 'reproduction.md'}: {agree} of {total} claims agree "
        f"({time.perf_counter() - start:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(run_parsed(main))
