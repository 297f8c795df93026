"""The policy report: optimised policies on the (T, D) front against the paper's strategies.

    python -m navctl.controller.studies.policy_report --out docs [--optimize] [--runs 1200]

With ``--optimize`` it first regenerates the shipped front (``strategies/policies/``): one
``navctl optimize`` search per distance and weight w_D, each started from the previous one's
result. Then it evaluates every shipped policy and the paper's
strategies on one fresh seed (common random numbers: all of them see the same noise) and
writes ``docs/policies.md`` (tables, goals, verdicts), ``docs/policies.json`` and one figure
per distance under ``docs/figures/``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navctl.controller.offline.plots import standard_error
from navctl.controller.policy_files import read_policy, shipped_folder, shipped_names, write_policy
from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate
from navctl.controller.studies.family import ConeFamily
from navctl.controller.studies.optimize import Objective, search

Row = dict[str, Any]

#: The front: per distance, its policies as (w_D in s per µm of D, training runs, budget in
#: nominal s), searched in this order, each started from the one before; the OnOff cone that
#: starts the first. Where the goals' references are close (the fast end), more runs.
FRONT: dict[float, dict[str, Any]] = {
    30.0: {"points": [(0, 600, 40.0), (40, 1800, 120.0), (100, 600, 50.0), (400, 600, 50.0),
                      (1000, 600, 50.0)], "start_deg": 63.0},
    100.0: {"points": [(0, 300, 50.0), (20, 600, 100.0), (150, 300, 60.0), (600, 300, 60.0),
                       (2000, 300, 80.0)], "start_deg": 73.0},
}
#: The paper's strategies at each distance, and the references of the goals.
PAPER = {
    30.0: [("onoff", 13.0), ("onoff", 32.0), ("onoff", 63.0), ("linscl", 63.0),
           ("mindev", 63.0)],
    100.0: [("onoff", 35.0), ("onoff", 76.0), ("mindev", 63.0)],
}
FAST = {30.0: 63.0, 100.0: 76.0}  # OnOff's T-optimal cone (the paper's)
MIDDLE = {30.0: 32.0, 100.0: 35.0}
#: The fixed cones searched for the best fixed alpha0 (T).
ALPHA0_SWEEP = [float(a) for a in range(40, 101, 3)]
TRAINING_SEED = 1


def policy_name(distance_um: float, weight_d: float) -> str:
    return f"front-{distance_um:g}um-w{weight_d:g}"


def regenerate(folder: Path, log: Callable[[str], None]) -> dict[str, float]:
    """Run every search of the front and write the tables; seconds each took."""
    timings: dict[str, float] = {}
    for distance, spec in FRONT.items():
        family = ConeFamily()
        start, previous = family.uniform(spec["start_deg"]), None
        for weight, runs, budget_s in spec["points"]:
            settings = EnsembleSettings(runs=runs)
            name = policy_name(distance, weight)
            began = time.perf_counter()
            objective = Objective((distance,), float(weight))
            result = search(family, start, objective, settings, TRAINING_SEED, budget_s, name)
            description = (f"the (T, D) front at l = {distance:g} µm: minimises mean(T + "
                           f"{weight:g} D); T in s, D in µm")
            table = family.table(result.cones_deg, name, description, {
                "method": "cross-entropy", "physics": settings.physics(),
                "distances_um": [distance], "weights": {"d_s_per_um": weight,
                                                        "e_s_per_j_mm2": 0.0},
                "runs": settings.runs, "seed": TRAINING_SEED,
                "budget_nominal_s": budget_s, "evaluations": result.evaluations,
                "generations": result.generations, "chosen": result.chosen,
                "objective_validation": result.validation_objective,
                "objective_start_validation": result.start_objective,
                "navctl": _version()})
            timings[name] = time.perf_counter() - began
            if previous is not None and np.array_equal(result.cones_deg, previous):
                (folder / f"{name}.json").unlink(missing_ok=True)
                log(f"{name}: {result.evaluations} evaluations, {timings[name]:.0f} s: the "
                    "previous point again (nothing better on validation): not shipped")
                continue
            write_policy(folder / f"{name}.json", table)
            start = previous = result.cones_deg  # the next weight starts from here
            log(f"{name}: {result.evaluations} evaluations, {timings[name]:.0f} s")
    return timings


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("navctl")
    except PackageNotFoundError:
        return "unknown"


@dataclass
class Point:
    """One strategy's figures at one distance: mean and standard error."""

    label: str
    kind: str  # "policy", "paper" or "sweep"
    row: Row

    def mean(self, key: str) -> float:
        value = self.row[key]["mean"]
        return math.nan if value is None else float(value)

    def se(self, key: str) -> float:
        return standard_error(self.row, key)


def evaluate(distance: float, runs: int, seed: int) -> list[Point]:
    """The shipped policies of ``distance``, the paper's strategies and the OnOff sweep, on
    one seed."""
    names = [n for n in shipped_names() if n.startswith(f"front-{distance:g}um-")]
    conditions = [Condition(f"policy:{n}", 63.0, distance, policy=read_policy(n))
                  for n in names]
    conditions += [Condition(s, a, distance) for s, a in PAPER[distance]]
    conditions += [Condition("onoff", a, distance) for a in ALPHA0_SWEEP]
    kinds = ["policy"] * len(names) + ["paper"] * len(PAPER[distance]) + \
        ["sweep"] * len(ALPHA0_SWEEP)
    results = simulate(conditions, EnsembleSettings(runs=runs), seed)
    points = []
    for cond, kind, result in zip(conditions, kinds, results, strict=True):
        label = cond.strategy.removeprefix("policy:") if kind == "policy" else (
            f"{cond.strategy} {cond.alpha0_deg:g}°" if cond.strategy != "mindev" else "mindev")
        points.append(Point(label, kind, result.summary()))
    return points


def _find(points: Sequence[Point], label: str) -> Point:
    return next(p for p in points if p.label == label)


def goals(distance: float, points: Sequence[Point]) -> list[dict[str, Any]]:
    """The issue's goals at one distance, each with its verdict and the numbers behind it."""
    policies = [p for p in points if p.kind == "policy"]
    fast = _find(points, f"onoff {FAST[distance]:g}°")
    middle = _find(points, f"onoff {MIDDLE[distance]:g}°")
    mindev = _find(points, "mindev")
    out = []

    def best_for(t_max: float, d_max: float, title: str) -> dict[str, Any]:
        # the policy that comes closest: the smallest worst ratio to the two limits
        scored = sorted(policies, key=lambda p: max(p.mean("T_s") / t_max,
                                                    p.mean("D_um") / d_max))
        p = scored[0]
        met = p.mean("T_s") <= t_max and p.mean("D_um") <= d_max
        return {"goal": title, "met": met, "policy": p.label, "T_s": p.mean("T_s"),
                "D_um": p.mean("D_um"), "T_limit_s": t_max, "D_limit_um": d_max,
                "by": (f"T {100 * (p.mean('T_s') / t_max - 1):+.1f} %, "
                       f"D {100 * (p.mean('D_um') / d_max - 1):+.1f} % against the limits")}

    out.append(best_for(fast.mean("T_s"), 0.85 * fast.mean("D_um"),
                        f"T <= T({fast.label}) and D <= 0.85 D({fast.label})"))
    out.append(best_for(0.70 * mindev.mean("T_s"), mindev.mean("D_um"),
                        "D <= D(mindev) and T <= 0.70 T(mindev)"))
    out.append(best_for(0.90 * middle.mean("T_s"), 0.90 * middle.mean("D_um"),
                        f"T <= 0.90 T({middle.label}) and D <= 0.90 D({middle.label})"))
    for paper in (p for p in points if p.kind == "paper"):
        winners = []
        for p in policies:
            if p.mean("T_s") > paper.mean("T_s") or p.mean("D_um") > paper.mean("D_um"):
                continue
            margin = max((paper.mean(k) - p.mean(k)) / math.hypot(paper.se(k), p.se(k))
                         for k in ("T_s", "D_um"))
            if margin > 2:
                winners.append((margin, p.label))
        out.append({"goal": f"{paper.label} dominated (as good in T and D, > 2 SE better "
                            "in one)", "met": bool(winners),
                    "policy": max(winners)[1] if winners else None,
                    "by": f"by {max(winners)[0]:.1f} SE" if winners else "no policy"})
    return out


def t_optimal(distance: float, points: Sequence[Point]) -> dict[str, Any]:
    policies = [p for p in points if p.kind == "policy"]
    sweep = [p for p in points if p.kind == "sweep"]
    best_policy = min(policies, key=lambda p: p.mean("T_s"))
    best_cone = min(sweep, key=lambda p: p.mean("T_s"))
    limit = (distance - 0.5 * EnsembleSettings().target_diameter_um) / \
        EnsembleSettings().v_max_um_s
    return {"policy": best_policy.label, "T_s": best_policy.mean("T_s"),
            "T_se_s": best_policy.se("T_s"), "best_fixed_alpha0": best_cone.label,
            "T_fixed_s": best_cone.mean("T_s"), "T_fixed_se_s": best_cone.se("T_s"),
            "limit_s": limit}


def figure(distance: float, points: Sequence[Point], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.2), constrained_layout=True)
    sweep = [p for p in points if p.kind == "sweep"]
    ax.plot([p.mean("T_s") for p in sweep], [p.mean("D_um") for p in sweep], "-", color="0.7",
            lw=1, label=f"OnOff, alpha0 {ALPHA0_SWEEP[0]:g}–{ALPHA0_SWEEP[-1]:g}°")
    policies = sorted((p for p in points if p.kind == "policy"), key=lambda p: p.mean("T_s"))
    ax.errorbar([p.mean("T_s") for p in policies], [p.mean("D_um") for p in policies],
                xerr=[p.se("T_s") for p in policies], yerr=[p.se("D_um") for p in policies],
                fmt="o-", color="tab:blue", capsize=3, label="optimised policies (navctl)")
    for p in policies:
        ax.annotate(p.label.split("-")[-1], (p.mean("T_s"), p.mean("D_um")), fontsize=8,
                    xytext=(4, 4), textcoords="offset points", color="tab:blue")
    for p in (p for p in points if p.kind == "paper"):
        ax.errorbar(p.mean("T_s"), p.mean("D_um"), xerr=p.se("T_s"), yerr=p.se("D_um"),
                    fmt="s", color="tab:red", capsize=3)
        ax.annotate(p.label, (p.mean("T_s"), p.mean("D_um")), fontsize=8, xytext=(4, -10),
                    textcoords="offset points", color="tab:red")
    ax.plot([], [], "s", color="tab:red", label="the paper's strategies")
    runs = policies[0].row["runs"] if policies else 0
    ax.set(xlabel="T, time to target (s), mean ± SE", ylabel="D, rms deviation (µm), mean ± SE",
           title=f"l = {distance:g} µm: the (T, D) front, {runs} runs each, one seed")
    ax.set_xscale("log")
    from matplotlib.ticker import FuncFormatter

    plain = FuncFormatter(lambda x, _: f"{x:g}")
    ax.xaxis.set_major_formatter(plain)
    ax.xaxis.set_minor_formatter(plain)
    ax.tick_params(axis="x", which="minor", labelsize=7)
    ax.legend(loc="upper right", fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _cell(p: Point, key: str, digits: int) -> str:
    return f"{p.mean(key):.{digits}f} ± {p.se(key):.{digits}f}"


def write_report(out: Path, evaluated: dict[float, list[Point]], runs: int, seed: int,
                 timings: dict[str, float] | None, elapsed_s: float) -> list[dict[str, Any]]:
    (out / "figures").mkdir(parents=True, exist_ok=True)
    lines = [
        "# Optimised policies against the paper's strategies",
        "",
        "Generated by `python -m navctl.controller.studies.policy_report --out docs` "
        "(add `--optimize` to regenerate the shipped policies first). Every strategy below is "
        f"evaluated on the same fresh seed ({seed}, not the training seed {TRAINING_SEED}) with "
        f"{runs} runs per distance and the paper's physics; ± is the standard error of the mean "
        "over the arrived runs. The policies are `navctl-policy/1` tables in "
        "`strategies/policies/` (`--strategy policy:NAME`), found by `navctl optimize` with "
        "the weight w_D in the name: each minimises mean(T + w_D D). Their family "
        "(`controller/studies/family.py`) is OnOff with a cone that depends on the distance to "
        "the target (< 8 µm or not), the distance from the line (< 0.5, < 1.5 µm or more) and "
        "whether p points back to the line or away from it.",
        "",
    ]
    if timings is not None:
        lines += [f"Regenerating the whole front (`--optimize`, {len(timings)} searches) took "
                  f"{sum(timings.values()) / 60:.1f} min on the 2-core development machine "
                  "(goal: at most 20 min), measured when it was last regenerated; "
                  f"evaluating it for this report {elapsed_s:.0f} s.", ""]
    all_goals = []
    for distance, points in evaluated.items():
        figure(distance, points, out / "figures" / f"policies_{distance:g}um.png")
        lines += [f"## l = {distance:g} µm", "",
                  f"![the front at {distance:g} µm](figures/policies_{distance:g}um.png)", "",
                  "| strategy | T (s) | D (µm) | E (J/mm²) | S (µm) | arrived |",
                  "|---|---|---|---|---|---|"]
        for p in (p for p in points if p.kind != "sweep"):
            lines.append(f"| {p.label} | {_cell(p, 'T_s', 0)} | {_cell(p, 'D_um', 2)} | "
                         f"{_cell(p, 'E_J_mm2', 1)} | {_cell(p, 'S_um', 0)} | "
                         f"{100 * p.row['arrived_fraction']:.1f} % |")
        lines += ["", "| goal | met | policy | numbers |", "|---|---|---|---|"]
        for g in goals(distance, points):
            all_goals.append({"distance_um": distance} | g)
            lines.append(f"| {g['goal']} | {'yes' if g['met'] else '**no**'} | "
                         f"{g['policy'] or '-'} | {g['by']} |")
        t = t_optimal(distance, points)
        change = 100 * (t["T_s"] / t["T_fixed_s"] - 1)
        lines += ["", f"The T-optimal policy, {t['policy']}: T = {t['T_s']:.0f} ± "
                  f"{t['T_se_s']:.0f} s; the best fixed cone (OnOff, alpha0 "
                  f"{ALPHA0_SWEEP[0]:g}–{ALPHA0_SWEEP[-1]:g}° in steps of 3°), "
                  f"{t['best_fixed_alpha0']}: {t['T_fixed_s']:.0f} ± {t['T_fixed_se_s']:.0f} s "
                  f"(the policy {abs(change):.1f} % {'slower' if change > 0 else 'faster'}); "
                  f"the physical limit (l - sigma_T/2)/v_max = {t['limit_s']:.0f} s (the "
                  f"policy's T is {t['T_s'] / t['limit_s']:.1f} times that).", ""]
        all_goals.append({"distance_um": distance, "goal": "T-optimal"} | t)
    missed = [g for g in all_goals if g.get("met") is False]
    lines += ["## Goals missed", ""]
    lines += [f"- l = {g['distance_um']:g} µm: {g['goal']}: {g['by']}"
              + (f" (closest: {g['policy']})" if g.get("policy") else "") for g in missed] \
        or ["None: every goal above is met on this seed."]
    lines.append("")
    (out / "policies.md").write_text("\n".join(lines))
    (out / "policies.json").write_text(json.dumps({
        "runs": runs, "seed": seed, "timings_s": timings, "goals": all_goals,
        "rows": {f"{d:g}": [{"label": p.label, "kind": p.kind} | p.row for p in pts]
                 for d, pts in evaluated.items()}}, indent=1, default=float) + "\n")
    return all_goals


def last_timings(out: Path) -> dict[str, float] | None:
    """The search times of the last regeneration, from the report it wrote (None if none)."""
    try:
        timings = json.loads((out / "policies.json").read_text()).get("timings_s")
    except (OSError, ValueError, AttributeError):
        return None
    return timings if isinstance(timings, dict) else None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m navctl.controller.studies.policy_report",
                                     description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--out", type=Path, required=True,
                        help="the folder to write the report into (docs: the shipped one)")
    parser.add_argument("--optimize", action="store_true",
                        help="regenerate the shipped policies first")
    parser.add_argument("--runs", type=int, default=1200)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    start = time.perf_counter()

    def log(message: str) -> None:
        print(f"[{time.perf_counter() - start:6.1f} s] {message}", file=sys.stderr, flush=True)

    timings = regenerate(shipped_folder(), log) if args.optimize else last_timings(args.out)
    evaluated = {d: evaluate(d, args.runs, args.seed) for d in FRONT}
    all_goals = write_report(args.out, evaluated, args.runs, args.seed, timings,
                             time.perf_counter() - start - sum((timings or {}).values())
                             if args.optimize else time.perf_counter() - start)
    met = sum(1 for g in all_goals if g.get("met"))
    scored = sum(1 for g in all_goals if "met" in g)
    log(f"wrote {args.out / 'policies.md'}: {met} of {scored} goals met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
