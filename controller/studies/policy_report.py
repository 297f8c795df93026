"""The policy report: optimised policies on the (T, D) front against the paper's strategies.

    python -m navctl.controller.studies.policy_report --out docs [--dp] [--dp-front [L ...]]
        [--optimize]
        [--runs 19200]

With ``--dp`` it first solves the Bellman equation of T at each distance on three refined grids
(:mod:`navctl.controller.studies.dp`): T*, the limit of every policy, with its refinement error,
and the T-optimal tables ``strategies/policies/optimal-<l>um.json``; without it the limit of the
last ``--dp`` run is read back from ``policies.json``. The tables are then measured against the
paper's OnOff 63° and the best fixed cone with :data:`LIMIT_RUNS` runs on one seed (paired).

With ``--dp-front`` it first solves the D-weighted dp front
(:mod:`navctl.controller.studies.dp.front`) and writes its tables
``strategies/policies/dpfront-<l>um-l<lambda>.json``: at the distances given, or with none at
every distance with weights; the other distances' records are kept.

With ``--optimize`` it first regenerates the shipped front (``strategies/policies/``): one
``navctl optimize`` search per distance and weight w_D, each started from the previous one's
result. Then it evaluates every shipped policy and the paper's
strategies on one fresh seed (common random numbers: all of them see the same noise) and
writes ``docs/policies.md`` (tables, goals, verdicts), ``docs/policies.json`` and one figure
per distance under ``docs/figures/``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from navctl.controller.offline.plots import save_figure, standard_error
from navctl.controller.output import DEFAULT_DPI, OneLineParser, add_figure_flags, run_parsed
from navctl.controller.policy_files import read_policy, shipped_folder, shipped_names, write_policy
from navctl.controller.studies.dp import navctl_version
from navctl.controller.studies.ensemble import (
    Condition,
    ConditionResult,
    EnsembleSettings,
    simulate,
)
from navctl.controller.studies.family import ConeFamily
from navctl.controller.studies.optimize import Objective, search
from navctl.controller.studies.reproduction import Figures

if TYPE_CHECKING:
    from navctl.controller.studies.dp.solve import Level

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
#: cem points searched (the next weight starts from them) but not shipped: dominated by a dp
#: table (as good in T and D, > 2 SE better in one). The first two were measured in the report
#: with 1200 runs (seed 7); the others as the report measures (seed 7, 19200 runs) while they
#: were still shipped, beside the dp tables `--dp-front` solves.
NOT_SHIPPED = {
    "front-30um-w0": "dominated by optimal-30um: T 673 ± 13 s, D 4.93 ± 0.07 µm against "
                     "711 ± 14 s, 5.16 ± 0.07 µm (1200 runs)",
    "front-30um-w1000": "dominated by dpfront-30um-l0.3 (a table of an earlier front): T 940 ± "
                        "23 s, D 2.44 ± 0.03 µm against 1052 ± 23 s, 2.56 ± 0.03 µm (1200 runs)",
    "front-30um-w40": "dominated by dpfront-30um-l0.01: T 727.8 ± 3.7 s, D 3.683 ± 0.012 µm "
                      "against 729.4 ± 3.7 s, 3.830 ± 0.013 µm (by 8.3 SE in D)",
    "front-30um-w100": "dominated by dpfront-30um-l0.02: T 751.8 ± 3.9 s, D 3.338 ± 0.010 µm "
                       "against 761.6 ± 3.9 s, 3.524 ± 0.012 µm (by 11.9 SE in D)",
    "front-30um-w400": "dominated by dpfront-30um-l0.07: T 836.9 ± 4.6 s, D 2.769 ± 0.009 µm "
                       "against 869.4 ± 4.5 s, 2.831 ± 0.009 µm (by 5.1 SE in T)",
    "front-100um-w0": "dominated by dpfront-100um-l0.001: T 2149.1 ± 5.7 s, D 8.712 ± 0.026 µm "
                      "against 2157.0 ± 5.8 s, 10.146 ± 0.030 µm (by 36 SE in D)",
    "front-100um-w150": "dominated by dpfront-100um-l0.004: T 2311.9 ± 6.2 s, D 5.939 ± 0.013 "
                        "µm against 2325.3 ± 6.2 s, 6.137 ± 0.017 µm (by 9.2 SE in D)",
}
#: Runs of the limit's paired comparison (an SE of about 0.35 % of T).
LIMIT_RUNS = 40_000
#: Runs of each table and paper strategy in the report (an SE of about 0.5 % of T: the goal of
#: the cem tables against the dp front is 1 %, and at 1200 runs, an SE of 2 %, the fast end's
#: verdicts changed from seed to seed).
REPORT_RUNS = 19_200
#: Runs of each fixed cone of the sweep, which only picks the best cone: the limit's table
#: measures that one again with :data:`LIMIT_RUNS`.
SWEEP_RUNS = 4800


def optimal_name(distance_um: float) -> str:
    return f"optimal-{distance_um:g}um"


def solve_limit(folder: Path, log: Callable[[str], None]) -> dict[str, Any]:
    """T* at each distance on the dp grids and the finest, and the optimal tables written."""
    from navctl.controller.studies.dp.polar import table
    from navctl.controller.studies.dp.solve import FINE, LEVELS, provenance, solve_levels

    out: dict[str, Any] = {}
    for distance in FRONT:
        objective = Objective((distance,))
        settings = EnsembleSettings()
        began = time.perf_counter()
        levels, _, solution = solve_levels(objective, settings, (*LEVELS, FINE), log)
        name = optimal_name(distance)
        description = (f"the T-optimal policy at l = {distance:g} µm (and any shorter "
                       "distance): the Bellman equation solved by value iteration")
        write_policy(folder / f"{name}.json",
                     table(solution, name, description, provenance(levels, objective,
                                                                   settings)))
        out[f"{distance:g}"] = {"levels": [level.row() for level in levels],
                                "T_star_s": _value(levels[-1]),
                                "refinement_error_s": abs(_value(levels[-1])
                                                          - _value(levels[-2])),
                                "elapsed_s": time.perf_counter() - began}
        log(f"{name}: T* = {_value(levels[-1]):.1f} s ({time.perf_counter() - began:.0f} s)")
    return out


def _value(level: Level) -> float:
    return float(np.mean(level.start_values_s))


def measure_limit(distance: float, points: Sequence[Point], limit: dict[str, Any], seed: int,
                  runs: int = LIMIT_RUNS) -> dict[str, Any]:
    """The optimal table, OnOff 63° and the best fixed cone of the sweep, on one seed with
    ``runs`` runs: mean T over every run (the time limit where one did not arrive), its SE,
    the ratio to T* and the paired difference from the optimal table."""
    sweep = [p for p in points if p.kind == "sweep"]
    best = min(sweep, key=lambda p: p.mean("T_s"))
    best_deg = float(best.row["alpha0_deg"])
    name = optimal_name(distance)
    conditions = [Condition(f"policy:{name}", 63.0, distance, policy=read_policy(name)),
                  Condition("onoff", 63.0, distance),
                  Condition("onoff", best_deg, distance)]
    if FAST[distance] != 63.0:
        conditions.append(Condition("onoff", FAST[distance], distance))
    results = simulate(conditions, EnsembleSettings(runs=runs), seed)
    t_star = float(limit["T_star_s"])
    base = results[0].every_run
    assert base is not None
    rows = []
    for cond, result in zip(conditions, results, strict=True):
        every = result.every_run
        assert every is not None
        t = every.time_s
        diff = t - base.time_s
        label = name if cond.policy is not None else f"onoff {cond.alpha0_deg:g}°"
        rows.append({"label": label, "T_s": float(np.mean(t)),
                     "T_se_s": float(np.std(t, ddof=1) / math.sqrt(len(t))),
                     "ratio": float(np.mean(t)) / t_star,
                     "ratio_se": float(np.std(t, ddof=1) / math.sqrt(len(t))) / t_star,
                     "minus_optimal_s": float(np.mean(diff)),
                     "minus_optimal_se_s": float(np.std(diff, ddof=1) / math.sqrt(len(t))),
                     "arrived_fraction": result.arrived_fraction,
                     "D_um": float(np.nanmean(result.merit.deviation_um))})
    return {"runs": runs, "seed": seed, "T_star_s": t_star,
            "refinement_error_s": float(limit["refinement_error_s"]),
            "levels": limit["levels"], "best_fixed": f"onoff {best_deg:g}°", "rows": rows}


def limit_figure(measured: dict[float, dict[str, Any]], path: Path, dpi: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2), constrained_layout=True)
    labels: dict[str, list[tuple[float, float, float]]] = {}
    for distance, m in measured.items():
        for row in m["rows"]:
            key = "the optimal table" if row["label"].startswith("optimal") else (
                "the best fixed cone" if row["label"] == m["best_fixed"] else row["label"])
            labels.setdefault(key, []).append((distance, row["ratio"], row["ratio_se"]))
    for i, (key, pts) in enumerate(labels.items()):
        xs = [p[0] * (1 + 0.02 * (i - 1)) for p in pts]
        ax.errorbar(xs, [p[1] for p in pts], yerr=[p[2] for p in pts], fmt="o", capsize=3,
                    label=key)
    ax.axhline(1.0, color="k", lw=1, label="T* (Bellman value)")
    for distance, m in measured.items():
        err = m["refinement_error_s"] / m["T_star_s"]
        ax.fill_between([distance * 0.93, distance * 1.07], 1 - err, 1 + err, color="0.85")
    ax.set(xscale="log", xlabel="distance l (µm)", ylabel="mean T / T* (± SE)",
           title="Arrival time against the limit T* (grey: T*'s refinement error)")
    from matplotlib.ticker import NullFormatter

    ax.set_xticks(list(measured), [f"{d:g}" for d in measured])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi)


def limit_lines(measured: dict[float, dict[str, Any]], link: str) -> list[str]:
    lines = ["## The limit: the Bellman-optimal T", "",
             "T* is the smallest mean arrival time of any feedback policy for this model and "
             "noise: the value at the start of the Bellman equation, solved by `navctl optimize "
             "--method dp` on the state (distance, alpha, tilt), which is exact for the "
             "objective T (the policy sees only the in-plane p, and the model is symmetric). It "
             "replaces the straight swim at v_max, (l - sigma_T/2)/v_max (139 s at 30 µm), "
             "which no policy comes near and so says nothing about how good one is. The value "
             "is computed on three grids, each finer; the change from the second to the "
             "finest is the refinement error stated. The tables below are measured with "
             f"{next(iter(measured.values()))['runs']} runs each on one seed (every policy "
             "sees the same noise); T is the mean over every run, ± its SE; the last column "
             "is the paired difference from the optimal table, ± its SE.", "",
             f"![T against T*]({link})", ""]
    for distance, m in measured.items():
        grids = "; ".join(f"{lv['grid']}: {lv['bellman_value_s']:.1f} s"
                          for lv in m["levels"])
        lines += [f"**l = {distance:g} µm**: T* = {m['T_star_s']:.1f} s ± "
                  f"{m['refinement_error_s']:.1f} s (grid refinement; {grids}).", "",
                  "| strategy | T (s, ± SE) | T / T* | minus the optimal table (s, paired SE) "
                  "| arrived |", "|---|---|---|---|---|"]
        for row in m["rows"]:
            label = row["label"] + (" (the best fixed cone of the sweep)"
                                    if row["label"] == m["best_fixed"] else "")
            lines.append(f"| {label} | {row['T_s']:.1f} ± {row['T_se_s']:.1f} | "
                         f"{row['ratio']:.4f} ± {row['ratio_se']:.4f} | "
                         f"{row['minus_optimal_s']:+.1f} ± {row['minus_optimal_se_s']:.1f} | "
                         f"{100 * row['arrived_fraction']:.2f} % |")
        lines.append("")
    gaps = []
    for d, m in measured.items():
        row = next(r for r in m["rows"] if r["label"] == f"onoff {FAST[d]:g}°")
        gaps.append(f"OnOff {FAST[d]:g}° is {100 * (row['ratio'] - 1):.1f} % above T* at "
                    f"{d:g} µm")
    fast = ", ".join(gaps)
    lines += ["What the limit settles, and what it does not: no policy, however it uses what "
              "the camera sees, has a mean T below T*, so every point of a (T, D) front left of "
              "the dashed line in the figures below is impossible, and a fast end of the front "
              "can gain at most the gap between T* and the fastest strategy there "
              f"({fast}). Whether a policy can be as fast as OnOff 63° with 15 % less D is not "
              "settled by T*: that needs the D-weighted front, which the dp front on the lateral "
              "state (offset and heading; below, per distance) answers for its own additive "
              "objective.", ""]
    return lines


def limit_goals(measured: dict[float, dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for distance, m in measured.items():
        opt = m["rows"][0]
        gap = opt["ratio"] - 1
        out.append({"distance_um": distance,
                    "goal": "the T-optimal table's measured T within 0.5 % of T*",
                    "met": abs(gap) <= 0.005, "policy": opt["label"],
                    "by": (f"T {opt['T_s']:.1f} ± {opt['T_se_s']:.1f} s (SE) against T* "
                           f"{m['T_star_s']:.1f} ± {m['refinement_error_s']:.1f} s: "
                           f"{100 * gap:+.2f} ± {100 * opt['ratio_se']:.2f} %")})
    return out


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
                "navctl": navctl_version()})
            timings[name] = time.perf_counter() - began
            if previous is not None and np.array_equal(result.cones_deg, previous):
                (folder / f"{name}.json").unlink(missing_ok=True)
                log(f"{name}: {result.evaluations} evaluations, {timings[name]:.0f} s: the "
                    "previous point again (nothing better on validation): not shipped")
                continue
            start = previous = result.cones_deg  # the next weight starts from here
            if name in NOT_SHIPPED:
                (folder / f"{name}.json").unlink(missing_ok=True)
                log(f"{name}: {result.evaluations} evaluations, {timings[name]:.0f} s: not "
                    f"shipped ({NOT_SHIPPED[name]})")
                continue
            write_policy(folder / f"{name}.json", table)
            log(f"{name}: {result.evaluations} evaluations, {timings[name]:.0f} s")
    return timings


def solve_dp_front(folder: Path, distances: Sequence[float], log: Callable[[str], None],
                   settings: EnsembleSettings | None = None
                   ) -> Iterator[tuple[str, dict[str, Any]]]:
    """The dp front's tables at each of ``distances`` (keys of :data:`dp.front.SETUPS` with
    weights), written, and that distance's tables of other weights removed; yields each
    distance's record as soon as it is solved."""
    from navctl.controller.studies.dp import front

    for distance in distances:
        points = front.solve(distance, front.SETUPS[distance].lambdas,
                             settings or EnsembleSettings(), log=log)
        written = {f"{point.table.name}.json" for point in points}
        for point in points:
            write_policy(folder / f"{point.table.name}.json", point.table)
        for stale in folder.glob(f"dpfront-{distance:g}um-l*.json"):
            if stale.name not in written:
                stale.unlink()
                log(f"dp front: {stale.stem} removed (its weight is no longer on the front)")
        yield f"{distance:g}", {"elapsed_s": front.elapsed(points),
                                "points": [p.row() for p in points]}


def dp_front_distances(asked: Sequence[float]) -> list[float]:
    """The distances ``--dp-front`` solves: ``asked``, or with none every distance of
    :data:`dp.front.SETUPS` with weights; ValueError (one line) for one without."""
    from navctl.controller.studies.dp import front

    weighted = [d for d, setup in front.SETUPS.items() if setup.lambdas]
    for distance in asked:
        if distance not in weighted:
            raise ValueError(f"--dp-front {distance:g}: the dp front has weights at "
                             f"{', '.join(f'{d:g}' for d in weighted)} µm only")
    return list(asked) or weighted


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
    """The shipped policies of ``distance`` and the paper's strategies with ``runs`` runs, and
    the OnOff sweep with :data:`SWEEP_RUNS` (at most ``runs``), on one seed: the sweep's first
    runs see the same noise as the others' (:mod:`navctl.controller.studies.ensemble`)."""
    names = [n for n in shipped_names() if n.startswith((f"front-{distance:g}um-",
                                                         f"dpfront-{distance:g}um-"))
             or n == optimal_name(distance)]
    conditions = [Condition(f"policy:{n}", 63.0, distance, policy=read_policy(n))
                  for n in names]
    conditions += [Condition(s, a, distance) for s, a in PAPER[distance]]
    kinds = ["policy"] * len(names) + ["paper"] * len(PAPER[distance])
    sweep = [Condition("onoff", a, distance) for a in ALPHA0_SWEEP]
    results = simulate(conditions, EnsembleSettings(runs=runs), seed) + \
        simulate(sweep, EnsembleSettings(runs=min(runs, SWEEP_RUNS)), seed)
    conditions += sweep
    kinds += ["sweep"] * len(sweep)
    points = []
    for cond, kind, result in zip(conditions, kinds, results, strict=True):
        label = cond.strategy.removeprefix("policy:") if kind == "policy" else (
            f"{cond.strategy} {cond.alpha0_deg:g}°" if cond.strategy != "mindev" else "mindev")
        row = result.summary()
        if cond.policy is not None and label.startswith("dpfront-"):
            row |= bellman_check(cond.policy.trained, result)
        points.append(Point(label, kind, row))
    return points


def bellman_check(trained: Mapping[str, Any], result: ConditionResult) -> dict[str, Any]:
    """A dp front table's Bellman value J = E[T + lambda sum y^2 dt] beside the same J measured
    over every run (sum y^2 dt = D^2 T per run): ``J_s`` {mean, std}, ``J_bellman_s``, and
    ``J_bound_s``, the start value's error bound (the stopping bound where the solve reached it
    and recorded no other)."""
    from navctl.controller.studies.dp.front import TOL_S

    every = result.every_run
    assert every is not None
    weight = float(trained["weights"]["y2_per_um2"])
    j_s = every.time_s * (1.0 + weight * every.deviation_um ** 2)
    bound = trained.get("bellman_error_bound_s")
    if bound is None:
        bound = TOL_S if trained.get("converged") else math.inf
    return {"J_s": {"mean": float(np.mean(j_s)), "std": float(np.std(j_s, ddof=1))},
            "J_bellman_s": float(trained["bellman_value_s"]), "J_bound_s": float(bound)}


#: The part of a dp table's J that its lattice does not model, as a fraction of the Bellman
#: value: the table merges the lattice's cells (its runs measure J above the lattice policy's)
#: and the lattice's walls reflect (its J a little low). With 19200 runs (seed 7) the measured
#: J is 0.0-1.5 % above the Bellman value at 30 µm and 0.6-1.2 % at 100 µm (0-4 SE); with the
#: 30 µm walls at 14 µm it was 0.5-3.1 % above. At 1200 runs, an SE of 2-5 %, this check was
#: bound + 3 SE alone.
BELLMAN_REL_TOL = 0.01


def bellman_agrees(point: Point) -> bool:
    """A dp point's measured J is within its Bellman value's bound, plus
    :data:`BELLMAN_REL_TOL` of it, plus 3 SE (True for a point without the check): the proof
    that its lattice describes its runs."""
    if "J_s" not in point.row:
        return True
    bellman_s = float(point.row["J_bellman_s"])
    gap_s = abs(point.mean("J_s") - bellman_s)
    return gap_s <= float(point.row["J_bound_s"]) + BELLMAN_REL_TOL * bellman_s \
        + 3 * point.se("J_s")


def dp_points(points: Sequence[Point]) -> list[Point]:
    """The dp front: the dp tables whose Bellman value agrees with their measurement."""
    return [p for p in points if p.label.startswith("dpfront-") and bellman_agrees(p)]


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
    out += cem_goal(distance, points)
    for paper in (p for p in points if p.kind == "paper"):
        winners = [(m, p.label) for p in policies if (m := dominates(p, paper)) is not None]
        out.append({"goal": f"{paper.label} dominated (as good in T and D, > 2 SE better "
                            "in one)", "met": bool(winners),
                    "policy": max(winners)[1] if winners else None,
                    "by": f"by {max(winners)[0]:.1f} SE" if winners else "no policy"})
    return out


def not_shipped_at(distance: float) -> dict[str, str]:
    """The entries of :data:`NOT_SHIPPED` at ``distance``: name and why."""
    return {n: why for n, why in NOT_SHIPPED.items() if n.startswith(f"front-{distance:g}um-")}


def cem_goal(distance: float, points: Sequence[Point]) -> list[dict[str, Any]]:
    """The goal "every cem table within 1 % in T of the dp front at its D" (none without a dp
    front); met with no cem table in the dp front's range of D, and then says which tables
    were not shipped, dominated by a dp table (:data:`NOT_SHIPPED`)."""
    dp = sorted(p.mean("D_um") for p in dp_points(points))
    if len(dp) < 2:
        return []
    title = "every cem table within 1 % in T of the dp front at its D"
    gaps = [(gap, p) for p in points if p.kind == "policy" and p.label.startswith("front-")
            and (gap := dp_gap(p, points)) is not None]
    if not gaps:
        dropped = sorted(not_shipped_at(distance))
        return [{"goal": title, "met": True, "policy": None,
                 "by": f"no shipped cem table has its D in the dp front's range ({dp[0]:.2f}-"
                       f"{dp[-1]:.2f} µm)" + (f"; not shipped, dominated by a dp table: "
                                              f"{', '.join(dropped)}" if dropped else "")}]
    worst, worst_p = max(gaps, key=lambda g: g[0])
    return [{"goal": title, "met": worst <= 0.01, "policy": worst_p.label,
             "by": ", ".join(f"{p.label} {100 * gap:+.1f} % (SE "
                             f"{100 * p.se('T_s') / p.mean('T_s'):.1f} %)" for gap, p in gaps)}]


def t_optimal(distance: float, points: Sequence[Point]) -> dict[str, Any]:
    """The fastest shipped table (the T-optimal one, where it is shipped) and the best fixed
    cone of the sweep."""
    best_policy = min((p for p in points if p.kind == "policy"), key=lambda p: p.mean("T_s"))
    best_cone = min((p for p in points if p.kind == "sweep"), key=lambda p: p.mean("T_s"))
    limit = (distance - 0.5 * EnsembleSettings().target_diameter_um) / \
        EnsembleSettings().v_max_um_s
    return {"policy": best_policy.label, "T_s": best_policy.mean("T_s"),
            "T_se_s": best_policy.se("T_s"), "best_fixed_alpha0": best_cone.label,
            "T_fixed_s": best_cone.mean("T_s"), "T_fixed_se_s": best_cone.se("T_s"),
            "fixed_runs": int(best_cone.row["runs"]), "limit_s": limit}


def dominates(a: Point, b: Point) -> float | None:
    """By how many SE ``a`` is better than ``b`` in T or D where it is as good in both (the
    larger margin; None if it is worse in one, or better by 2 SE in neither)."""
    if a.mean("T_s") > b.mean("T_s") or a.mean("D_um") > b.mean("D_um"):
        return None
    margin = max((b.mean(k) - a.mean(k)) / math.hypot(b.se(k), a.se(k))
                 for k in ("T_s", "D_um"))
    return margin if margin > 2 else None


def dp_gap(table: Point, points: Sequence[Point]) -> float | None:
    """T of ``table`` over the dp front's T at its D, minus 1 (the dp front linear in D between
    its points); None outside the dp front's range of D, or without two dp points."""
    front = sorted((p.mean("D_um"), p.mean("T_s")) for p in dp_points(points))
    d = table.mean("D_um")
    if len(front) < 2 or not front[0][0] <= d <= front[-1][0]:
        return None
    d_um, t_s = [x for x, _ in front], [t for _, t in front]
    return table.mean("T_s") / float(np.interp(d, d_um, t_s)) - 1


def stopped_sentence(rows: Sequence[dict[str, Any]]) -> str:
    """What the dp front's points that stopped at their sweep budget are sure of ("" when
    every point reached its bound)."""
    from navctl.controller.studies.dp.front import TOL_S

    stopped = [r for r in rows if not r["converged"]]
    if not stopped:
        return ""
    parts = "; ".join(f"{r['name']} J = {r['bellman_value_s']:.0f} s within "
                      f"{r.get('start_error_bound_s', math.inf):.0f} s" for r in stopped)
    return (f" {len(stopped)} of its points stopped at their budget of sweeps "
            f"({max(r['sweeps'] for r in stopped)}), short of the {TOL_S:g} s bound of every "
            f"value: {parts}, by the bound at the start state (docs/studies.md): each Bellman "
            "value is within its bound of the optimum's J and of its lattice policy's, so that "
            "policy is at most twice the bound from the optimum.")


def dp_front_lines(distance: float, points: Sequence[Point],
                   solved: dict[str, Any] | None) -> list[str]:
    """The dp front at one distance: what it dominates, and the fast end's best D."""
    shipped = [p for p in points if p.label.startswith("dpfront-")]
    dp = sorted(dp_points(points), key=lambda p: p.mean("T_s"))
    if not shipped:
        return [f"The D-weighted dp front is not built at l = {distance:g} µm (no "
                f"`dpfront-{distance:g}um-*` table: `dp/front.py` has no weights there): the "
                "cem front here is compared with T* only.", ""]
    lines = ["The dp front: " + "; ".join(
        f"{p.label} T {p.mean('T_s'):.0f} s, D {p.mean('D_um'):.2f} µm" for p in dp) + "."
             if dp else "No dp table's Bellman value agrees with its measurement: no dp front."]
    lines[-1] += " Bellman value against the J measured over the same runs: " + "; ".join(
        f"{p.label} {p.row['J_bellman_s']:.0f} s within {p.row['J_bound_s']:.1f} s against "
        f"{p.mean('J_s'):.0f} ± {p.se('J_s'):.0f} s "
        f"({'agree' if bellman_agrees(p) else 'disagree: not counted as the dp front'})"
        for p in shipped if "J_s" in p.row) + "."
    for cem in (p for p in points if p.label.startswith("front-")):
        beaten = [(m, p.label) for p in dp if (m := dominates(p, cem)) is not None]
        lines[-1] += (f" {cem.label} is dominated by {max(beaten)[1]} (by {max(beaten)[0]:.1f}"
                      " SE)." if beaten else f" {cem.label} is not dominated by a dp table.")
    dropped = [f"{n}, {why}" for n, why in not_shipped_at(distance).items()]
    if dropped:
        lines[-1] += (" Searched by `--optimize` but not shipped (the cem front stays only where "
                      "no dp table dominates it): " + "; ".join(dropped) + ".")
    fast = _find(points, f"onoff {FAST[distance]:g}°")
    under = [p for p in points if p.kind == "policy" and p.mean("T_s") <= fast.mean("T_s")]
    if under:
        best = min(under, key=lambda p: p.mean("D_um"))
        lines[-1] += (f" At T <= T({fast.label}) = {fast.mean('T_s'):.0f} s the smallest D of "
                      f"any table is {best.mean('D_um'):.2f} ± {best.se('D_um'):.2f} µm "
                      f"({best.label}, {100 * (best.mean('D_um') / fast.mean('D_um') - 1):+.0f}"
                      f" % against {fast.label}).")
    lines[-1] += (" The dp front is optimal for E[T + lambda sum y^2 dt], not for mean D: it is "
                  "not a limit of D, so beyond T* no (T, D) point is shown impossible.")
    if solved:
        lines[-1] += (f" Solving it (`--dp-front`, {len(solved['points'])} points) took "
                      f"{solved['elapsed_s'] / 60:.1f} min on the 2-core development machine, "
                      "measured when it was last solved.")
        lines[-1] += stopped_sentence(solved["points"])
    return [*lines, ""]


def figure(distance: float, points: Sequence[Point], path: Path,
           t_star_s: float | None = None, dpi: int = DEFAULT_DPI) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.2), constrained_layout=True)
    sweep = [p for p in points if p.kind == "sweep"]
    ax.plot([p.mean("T_s") for p in sweep], [p.mean("D_um") for p in sweep], "-", color="0.7",
            lw=1, label=f"OnOff, alpha0 {ALPHA0_SWEEP[0]:g}–{ALPHA0_SWEEP[-1]:g}°")
    policies = sorted((p for p in points if p.kind == "policy" and p.label.startswith("front-")),
                      key=lambda p: p.mean("T_s"))
    for p in (p for p in points if p.label == optimal_name(distance)):
        ax.errorbar(p.mean("T_s"), p.mean("D_um"), xerr=p.se("T_s"), yerr=p.se("D_um"),
                    fmt="*", ms=11, color="tab:green", capsize=3,
                    label=f"{p.label}: the T-optimal table (dp)")
    if t_star_s is not None:
        ax.axvline(t_star_s, color="tab:green", ls="--", lw=1,
                   label=f"T* = {t_star_s:.0f} s, the limit: no policy's mean T is below it "
                   "(a point left of it is within its SE)")
    if policies:  # none where a dp table dominates each
        ax.errorbar([p.mean("T_s") for p in policies], [p.mean("D_um") for p in policies],
                    xerr=[p.se("T_s") for p in policies], yerr=[p.se("D_um") for p in policies],
                    fmt="o-", color="tab:blue", capsize=3,
                    label="cem tables (navctl optimize, W_d in the name)")
    dp_front = sorted((p for p in points if p.label.startswith("dpfront-")),
                      key=lambda p: p.mean("T_s"))
    if dp_front:
        ax.errorbar([p.mean("T_s") for p in dp_front], [p.mean("D_um") for p in dp_front],
                    xerr=[p.se("T_s") for p in dp_front], yerr=[p.se("D_um") for p in dp_front],
                    fmt="D-", ms=5, color="tab:green", capsize=3,
                    label="dp front (lateral Bellman policies, lambda in the name)")
        for p in dp_front:
            ax.annotate(p.label.split("-")[-1], (p.mean("T_s"), p.mean("D_um")), fontsize=8,
                        xytext=(5, 4), textcoords="offset points", color="tab:green")
    for p in policies:  # below left: the paper's labels are below right
        ax.annotate(p.label.split("-")[-1], (p.mean("T_s"), p.mean("D_um")), fontsize=8,
                    xytext=(-5, -11), textcoords="offset points", ha="right",
                    color="tab:blue")
    for p in (p for p in points if p.kind == "paper"):
        ax.errorbar(p.mean("T_s"), p.mean("D_um"), xerr=p.se("T_s"), yerr=p.se("D_um"),
                    fmt="s", color="tab:red", capsize=3)
        ax.annotate(p.label, (p.mean("T_s"), p.mean("D_um")), fontsize=8, xytext=(4, -10),
                    textcoords="offset points", color="tab:red")
    ax.plot([], [], "s", color="tab:red", label="the paper's strategies")
    runs = table_runs(points)
    ax.set(xlabel="T, time to target (s), mean ± SE", ylabel="D, rms deviation (µm), mean ± SE",
           title=f"distance l = {distance:g} µm: the (T, D) front, {runs} runs each, one "
           "seed")
    ax.set_xscale("log")
    _plain_log_ticks(ax.xaxis, *ax.get_xlim())
    ax.legend(loc="upper right", fontsize=8)
    save_figure(fig, path, dpi)


#: The values a log axis of seconds is labelled at: 1, 1.5, 2, 3, 4, 5, 6, 8 x 10^k.
_NICE = (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0)


def _plain_log_ticks(axis: Any, low: float, high: float) -> None:
    """Label a log axis at round values in plain numbers, all alike (no minor labels)."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    ticks = [m * 10.0 ** k for k in range(math.floor(math.log10(low)),
                                          math.ceil(math.log10(high)) + 1)
             for m in _NICE if low <= m * 10.0 ** k <= high]
    axis.set_major_locator(FixedLocator(ticks))
    axis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
    axis.set_minor_locator(NullLocator())


def table_runs(points: Sequence[Point]) -> int:
    """The runs of the tables and the paper's strategies (the sweep's may be fewer)."""
    return max(int(p.row["runs"]) for p in points)


def _cell(p: Point, key: str, digits: int) -> str:
    return f"{p.mean(key):.{digits}f} ± {p.se(key):.{digits}f}"


def write_report(out: Path, evaluated: dict[float, list[Point]], runs: int, seed: int,
                 timings: dict[str, float] | None, elapsed_s: float,
                 measured: dict[float, dict[str, Any]] | None = None,
                 command: str = "python -m navctl.controller.studies.policy_report --out docs",
                 limit: dict[str, Any] | None = None,
                 figures: Figures | None = None,
                 dp_front: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    figures = figures or Figures(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    lines = [
        "# Optimised policies against the paper's strategies and the limit",
        "",
        f"Generated by `{command}` (`--dp` solves the limit and writes the optimal tables "
        "first; `--optimize` regenerates the cem front first). Every strategy in the per-distance "
        f"tables is evaluated on the same fresh seed ({seed}, not the training seed "
        f"{TRAINING_SEED}) with "
        f"{runs} runs and the paper's physics (the sweep of fixed cones with "
        f"{min(runs, SWEEP_RUNS)}, the first of the same noise); ± is the standard error (SE) "
        "of the mean over the arrived runs. The policies are `navctl-policy/1` tables in "
        "`strategies/policies/` (`--strategy policy:NAME`), found by `navctl optimize` with "
        "the weight w_D in the name: each minimises mean(T + w_D D). Their family "
        "(`controller/studies/family.py`) is OnOff with a cone that depends on the distance to "
        "the target (< 8 µm or not), the distance from the line (< 0.5, < 1.5 µm or more) and "
        "whether p points back to the line or away from it. `optimal-<l>um` is the "
        "T-optimal table of the Bellman equation (`navctl optimize --method dp`; see the "
        "limit below). `dpfront-<l>um-l<lambda>` is the dp policy of E[T + lambda sum y^2 "
        "dt] on the lateral lattice (progress, offset, heading, tilt; `--dp-front` solves "
        "them; `navctl optimize --method dp --weight-d W` solves one): D is a root mean square "
        "per run, not a sum of step costs, so these are Bellman-optimal for their own "
        "objective only, and their (T, D) is what the ensemble measures.",
        "",
    ]
    all_goals: list[dict[str, Any]] = []
    if measured:
        limit_figure(measured, figures.path("policies_limit"), figures.dpi)
        lines += limit_lines(measured, figures.link("policies_limit"))
        all_goals += limit_goals(measured)
    if limit is not None:
        solve_s = sum(float(v.get("elapsed_s", 0.0)) for v in limit.values())
        lines += [f"Solving the limit (`--dp`: both distances, three grids each) took "
                  f"{solve_s / 60:.1f} min on the 2-core development machine, measured when it "
                  "was last solved (`bench/dp.py` times each grid).", ""]
    if timings is not None:
        lines += [f"Regenerating the whole front (`--optimize`, {len(timings)} searches) took "
                  f"{sum(timings.values()) / 60:.1f} min on the 2-core development machine "
                  "(goal: at most 20 min), measured when it was last regenerated; "
                  f"evaluating it for this report {elapsed_s:.0f} s.", ""]
    for distance, points in evaluated.items():
        figure(distance, points, figures.path(f"policies_{distance:g}um"),
               measured[distance]["T_star_s"] if measured and distance in measured else None,
               figures.dpi)
        lines += [f"## l = {distance:g} µm", "",
                  f"![the front at {distance:g} µm]({figures.link(f'policies_{distance:g}um')})",
                  "",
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
        cone = (f"the best fixed cone (OnOff, alpha0 {ALPHA0_SWEEP[0]:g}–{ALPHA0_SWEEP[-1]:g}° "
                f"in steps of 3°, {t['fixed_runs']} runs each), "
                f"{t['best_fixed_alpha0']}: {t['T_fixed_s']:.0f} ± {t['T_fixed_se_s']:.0f} s")
        change = 100 * (t["T_s"] / t["T_fixed_s"] - 1)
        lines += ["", f"The fastest table, {t['policy']}: T = {t['T_s']:.0f} ± "
                  f"{t['T_se_s']:.0f} s (SE); {cone} (the table {abs(change):.1f} % "
                  f"{'slower' if change > 0 else 'faster'})"]
        if measured and distance in measured:
            t_star = measured[distance]["T_star_s"]
            t["T_star_s"] = t_star
            lines[-1] += (f"; the limit T* = {t_star:.0f} s (the table's T is "
                          f"{t['T_s'] / t_star:.3f} times that, the cone's "
                          f"{t['T_fixed_s'] / t_star:.3f}). No policy has a mean T below "
                          "T*: a point of the front left of it is impossible")
        lines[-1] += "."
        lines.append("")
        all_goals.append({"distance_um": distance, "goal": "T-optimal"} | t)
        lines += dp_front_lines(distance, points, (dp_front or {}).get(f"{distance:g}"))
    missed = [g for g in all_goals if g.get("met") is False]
    lines += ["## Goals missed", ""]
    lines += [f"- l = {g['distance_um']:g} µm: {g['goal']}: {g['by']}"
              + (f" (closest: {g['policy']})" if g.get("policy") else "") for g in missed] \
        or ["None: every goal above is met on this seed."]
    lines.append("")
    (out / "policies.md").write_text("\n".join(lines))
    (out / "policies.json").write_text(json.dumps({
        "runs": runs, "seed": seed, "timings_s": timings, "goals": all_goals,
        "limit": limit, "dp_front": dp_front,
        "limit_measured": {f"{d:g}": m for d, m in (measured or {}).items()},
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
    parser = OneLineParser(prog="python -m navctl.controller.studies.policy_report",
                           description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--out", type=Path, required=True,
                        help="the folder to write the report into (docs: the shipped one)")
    parser.add_argument("--optimize", action="store_true",
                        help="regenerate the shipped policies first")
    parser.add_argument("--dp", action="store_true",
                        help="solve the limit T* (dp) and write the optimal tables first")
    parser.add_argument("--dp-front", type=float, nargs="*", metavar="L_UM",
                        help="solve the D-weighted dp front (at these distances; by default "
                             "at all) and write its tables first")
    parser.add_argument("--runs", type=int, default=REPORT_RUNS,
                        help="runs of each table and paper strategy (the sweep: at most "
                             f"{SWEEP_RUNS})")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--limit-runs", type=int, default=LIMIT_RUNS)
    add_figure_flags(parser)
    args = parser.parse_args(argv)
    try:  # refused before any solve or search runs
        front_distances = [] if args.dp_front is None else dp_front_distances(args.dp_front)
    except ValueError as exc:
        parser.error(str(exc))
    start = time.perf_counter()

    def log(message: str) -> None:
        print(f"[{time.perf_counter() - start:6.1f} s] {message}", file=sys.stderr, flush=True)

    timings = regenerate(shipped_folder(), log) if args.optimize else last_timings(args.out)
    limit = solve_limit(shipped_folder(), log) if args.dp else last_limit(args.out)
    if args.dp:  # kept at once: a report that fails later still has the limit to read back
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "policies.json").write_text(json.dumps(
            _previous(args.out) | {"limit": limit}, indent=1, default=float) + "\n")
    dp_front = _previous(args.out).get("dp_front") or {}
    front_solve_s = 0.0
    for key, record in solve_dp_front(shipped_folder(), front_distances, log):
        # kept at once, beside the distances not solved now
        dp_front = dp_front | {key: record}
        front_solve_s += float(record["elapsed_s"])
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "policies.json").write_text(json.dumps(
            _previous(args.out) | {"dp_front": dp_front}, indent=1, default=float) + "\n")
    evaluated = {d: evaluate(d, args.runs, args.seed) for d in FRONT}
    measured = None
    if limit is not None:
        measured = {d: measure_limit(d, evaluated[d], limit[f"{d:g}"], args.seed,
                                     args.limit_runs) for d in FRONT if f"{d:g}" in limit}
    command = " ".join(["python -m navctl.controller.studies.policy_report",
                        *(argv if argv is not None else sys.argv[1:])])
    solve_s = sum(float(v.get("elapsed_s", 0.0)) for v in limit.values()) \
        if args.dp and limit else 0.0
    solve_s += front_solve_s
    all_goals = write_report(args.out, evaluated, args.runs, args.seed, timings,
                             time.perf_counter() - start - solve_s
                             - (sum((timings or {}).values()) if args.optimize else 0.0),
                             measured, command, limit, Figures(args.out, args.format, args.dpi),
                             dp_front)
    met = sum(1 for g in all_goals if g.get("met"))
    scored = sum(1 for g in all_goals if "met" in g)
    log(f"wrote {args.out / 'policies.md'}: {met} of {scored} goals met")
    return 0


def _previous(out: Path) -> dict[str, Any]:
    try:
        data = json.loads((out / "policies.json").read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def last_limit(out: Path) -> dict[str, Any] | None:
    """The limit of the last ``--dp`` run, from the report it wrote (None if none)."""
    try:
        limit = json.loads((out / "policies.json").read_text()).get("limit")
    except (OSError, ValueError, AttributeError):
        return None
    return limit if isinstance(limit, dict) else None


if __name__ == "__main__":
    sys.exit(run_parsed(main))
