"""``navctl simulate`` (the ensemble study) and ``navctl optimize`` (a search over a family of
policy tables for the best trade-off of T, D and E; the search itself:
:mod:`navctl.controller.studies.optimize`). Both take the physics from the study flags and the
config (:func:`navctl.controller.commands.settings.resolve_study`) and run in-process or on Dask."""

from __future__ import annotations

import argparse
import contextlib
import itertools
import sys
import time
from pathlib import Path
from typing import Any

from navctl.controller.commands.settings import resolve_study
from navctl.controller.output import EXIT_OK, UsageError, check_output_file, print_json
from navctl.controller.policy_files import is_policy_file, table_of, write_policy
from navctl.controller.progress import Progress
from navctl.controller.studies.cluster import connect
from navctl.controller.studies.ensemble import (
    Condition,
    ConditionResult,
    EnsembleSettings,
    Executor,
    run_here,
)
from navctl.controller.studies.ensemble import simulate as run_ensemble
from navctl.controller.studies.family import ConeFamily
from navctl.controller.studies.optimize import (
    Generation,
    Objective,
    SearchResult,
    least_budget_s,
    search,
)

#: The largest budget of a search (nominal seconds): a week.
MAX_BUDGET_S = 7 * 86_400.0
#: Progress lines at most this often (s of wall clock; the search itself never looks at it).
_PROGRESS_EVERY_S = 2.0


def where(args: argparse.Namespace) -> contextlib.AbstractContextManager[Executor]:
    """Where the study runs: the Dask cluster of --scheduler, else in this process."""
    return connect(args.scheduler) if args.scheduler is not None else \
        contextlib.nullcontext(run_here)


def simulate(args: argparse.Namespace) -> int:
    results, seed = study(args)
    for result in results:
        if args.json:
            print_json(result.summary() | {"seed": seed})
    if not args.json:
        print(format_table(results))
    return EXIT_OK


def study(args: argparse.Namespace, progress: bool = True) -> tuple[list[ConditionResult], int]:
    """The conditions ``navctl simulate`` asks for, run (and the seed they ran with)."""
    config = resolve_study(args)
    table = table_of(args.strategy)
    try:
        if config.steered_particles is None:
            raise ValueError("--particles all: a simulation places a number of particles; "
                             "give N (1 to 500)")
        settings = EnsembleSettings.from_config(config, args.runs, config.steered_particles)
        conditions = [Condition(args.strategy, a, d, policy=table)
                      for a, d in itertools.product(args.alpha0, args.distance)]
        with where(args) as run:
            results = run_ensemble(conditions, settings, seed=config.seed,
                                   progress=Progress("simulate: runs") if progress else None,
                                   executor=run)
    except ValueError as exc:
        raise UsageError(f"navctl simulate: {exc}") from None
    return results, config.seed


#: What the ± of :func:`format_table` is (the line above the table says it).
TABLE_SPREAD = ("T, D, E, S: mean ± SD (standard deviation, the JSON's std) over the runs "
                "that arrived; SE = SD/√(runs arrived)")


def _cell(stat: dict[str, float | None], digits: int) -> str:
    """``mean ± std`` (the caller says that the ± is the standard deviation)."""
    mean, std = stat["mean"], stat["std"]
    if mean is None:
        return "-"
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if std is not None else f"{mean:.{digits}f}"


def format_table(results: list[ConditionResult]) -> str:
    """A plain-text table of the conditions' figures of merit: mean ± SD (the standard
    deviation, as the JSON's ``std``) over the runs that arrived, said in its first line
    (over the legs, runs x particles, with several particles a run)."""
    many = any(r.settings.particles > 1 for r in results)
    header = ("strategy", "alpha0 (°)", "distance l (µm)",
              "runs x particles" if many else "runs", "arrived", "T (s)", "D (µm)",
              "E (J/mm²)", "S (µm)")
    rows = [header]
    for r in results:
        s = r.summary()
        runs = f"{s['runs']} x {s['particles']}" if many else str(s["runs"])
        rows.append((
            s["strategy"], f"{s['alpha0_deg']:g}", f"{s['distance_um']:g}", runs,
            f"{100 * s['arrived_fraction']:.1f} %", _cell(s["T_s"], 0), _cell(s["D_um"], 2),
            _cell(s["E_J_mm2"], 1), _cell(s["S_um"], 0),
        ))
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = [
        "  ".join(c.rjust(w) if i else c.ljust(w)
                  for i, (c, w) in enumerate(zip(row, widths, strict=True)))
        for row in rows
    ]
    lines.insert(1, "-" * len(lines[0]))
    spread = TABLE_SPREAD.replace("over the runs", "over the legs (runs x particles)").replace(
        "runs arrived", "legs arrived") if many else TABLE_SPREAD
    return "\n".join([spread, *lines])





def optimize(args: argparse.Namespace) -> int:
    if getattr(args, "method", "cem") == "dp":
        return _optimize_dp(args)
    config = resolve_study(args)
    out = Path(args.out)
    # before the work: a search must not end in a write that fails, or replace a config
    check_output_file(out, "--out", is_policy_file, "navctl-policy/1 table", args.force)
    if not 0.0 < args.budget_s <= MAX_BUDGET_S:
        raise UsageError(f"--budget-s {args.budget_s!r}: must be seconds in (0, "
                         f"{MAX_BUDGET_S:g}]")
    try:
        objective = Objective(tuple(args.distance), args.weight_d, args.weight_e)
        settings = EnsembleSettings.from_config(config, args.runs)
        family, start = _start(args.start)
        least = least_budget_s(objective, settings)
    except ValueError as exc:
        raise UsageError(f"navctl optimize: {exc}") from None
    if args.budget_s < least:  # the budget is the budget: refused before anything runs
        raise UsageError(f"navctl optimize: --budget-s {args.budget_s:g}: the least search "
                         f"needs at least {least:.3g} nominal s with {args.runs} runs and "
                         f"{len(objective.distances_um)} distance(s); give more, or fewer")
    name = args.name or out.stem
    began = time.monotonic()
    try:
        with where(args) as run:
            result = search(family, start, objective, settings, config.seed, args.budget_s,
                            name, executor=run, report=_progress())
    except ValueError as exc:
        raise UsageError(f"navctl optimize: {exc}") from None
    elapsed = time.monotonic() - began
    table = family.table(result.cones_deg, name, _description(objective),
                         _provenance(result, objective, settings, config.seed, args.budget_s))
    out = write_policy(out, table)  # elsewhere, said, if --out can no longer be written
    row = _row(result, out, elapsed, config.seed)
    if args.json:
        print_json(row)
    else:
        print(_summary(row))
    return EXIT_OK


def _start(spec: str | None) -> tuple[ConeFamily, Any]:
    if spec is None:
        family = ConeFamily()
        return family, family.uniform(63.0)
    table = table_of(spec)
    if table is None:
        raise ValueError(f"--start {spec!r}: give policy:NAME or policy:FILE of the cone "
                         "family (a named strategy is not a table)")
    return ConeFamily.of_table(table)


def _progress() -> Any:
    last = [-_PROGRESS_EVERY_S]

    def report(g: Generation) -> None:
        now = time.monotonic()
        if now - last[0] < _PROGRESS_EVERY_S:
            return
        last[0] = now
        print(f"optimize: generation {g.number}: best {g.best:.1f} (start {g.start:.1f}), "
              f"{g.evaluations} evaluations, {g.evaluations_per_s:.1f}/s, budget "
              f"{100 * min(g.budget_used, 1):.0f} %", file=sys.stderr, flush=True)

    return report


def _description(objective: Objective) -> str:
    distances = ", ".join(f"{d:g}" for d in objective.distances_um)
    return (f"navctl optimize: minimises mean(T + {objective.weight_d:g} D + "
            f"{objective.weight_e:g} E) at l = {distances} µm")


def _provenance(result: SearchResult, objective: Objective, settings: EnsembleSettings,
                seed: int, budget_s: float) -> dict[str, Any]:
    from navctl.controller.live.recording import versions

    return {
        "method": "cross-entropy", "physics": settings.physics(),
        "distances_um": list(objective.distances_um),
        "weights": {"d_s_per_um": objective.weight_d, "e_s_per_j_mm2": objective.weight_e},
        "runs": settings.runs, "seed": seed, "budget_nominal_s": budget_s,
        "evaluations": result.evaluations, "generations": result.generations,
        "objective_validation": result.validation_objective,
        "objective_start_validation": result.start_objective, "chosen": result.chosen,
        "objective_fresh": result.fresh_objective,
        "fresh_runs": len(result.fresh[0].arrived), "navctl": versions()["navctl"],
    }


def _row(result: SearchResult, out: Path, elapsed_s: float, seed: int) -> dict[str, Any]:
    return {"objective": result.fresh_objective, **result.figures(), "policy": str(out),
            "evaluations": result.evaluations, "elapsed_s": elapsed_s,
            "generations": result.generations,
            "objective_validation": result.validation_objective,
            "objective_start_validation": result.start_objective, "chosen": result.chosen,
            "seed": seed,
            "per_distance": [r.summary() for r in result.fresh]}


def _summary(row: dict[str, Any]) -> str:
    cell = _cell
    return "\n".join([
        f"optimize: wrote {row['policy']} after {row['evaluations']} evaluations in "
        f"{row['generations']} generations ({row['elapsed_s']:.0f} s)",
        f"  objective on the validation seed: {row['objective_validation']:.1f} (the "
        f"{row['chosen']}), start {row['objective_start_validation']:.1f}",
        f"  fresh seed, {row['per_distance'][0]['runs']} runs per distance: objective "
        f"{row['objective']:.1f}; mean ± SD: T {cell(row['T_s'], 0)} s, "
        f"D {cell(row['D_um'], 2)} µm, E {cell(row['E_J_mm2'], 1)} J/mm², "
        f"arrived {100 * row['arrived_fraction']:.1f} %",
        f"  use it: navctl --strategy policy:{row['policy']}",
    ])


def _optimize_dp(args: argparse.Namespace) -> int:
    """``--method dp``: :mod:`navctl.controller.studies.dp.solve`, then the same output."""
    from navctl.controller.studies.dp import solve as dp

    config = resolve_study(args)
    out = Path(args.out)
    check_output_file(out, "--out", is_policy_file, "navctl-policy/1 table", args.force)
    name = args.name or out.stem
    try:
        objective = Objective(tuple(args.distance), args.weight_d, args.weight_e)
        settings = EnsembleSettings.from_config(config, args.runs)
        with where(args) as run:
            result = dp.run(objective, settings, config.seed, name, _description(objective),
                            executor=run,
                            log=lambda line: print(line, file=sys.stderr, flush=True))
    except ValueError as exc:
        raise UsageError(f"navctl optimize: {exc}") from None
    out = write_policy(out, result.table)  # elsewhere, said, if --out can no longer be written
    levels = [level.row() for level in result.levels]
    row = {"objective": result.fresh_objective, **result.figures(), "policy": str(out),
           "evaluations": 1, "elapsed_s": result.elapsed_s, "method": "dp",
           "bellman_value_s": result.bellman_value_s,
           "refinement_error_s": result.refinement_error_s,
           "objective_se": result.fresh_objective_se, "grid": levels[-1]["grid"],
           "converged": result.converged, "levels": levels, "seed": config.seed,
           "per_distance": [r.summary() for r in result.fresh]}
    if args.json:
        print_json(row)
    else:
        print("\n".join([
            f"optimize: wrote {out} (dp on {row['grid']}, {row['elapsed_s']:.0f} s)",
            f"  Bellman value at the start: {row['bellman_value_s']:.1f} s"
            + (" (of T + lambda sum y^2 dt + W_e E, one grid" if args.weight_d > 0 else
               f" (grid refinement changed it by {row['refinement_error_s'] or 0:.1f} s")
            + f"; converged: {'yes' if row['converged'] else 'NO'})",
            f"  the table measured on a fresh seed, {settings.runs} runs per distance: "
            f"{row['objective']:.1f} ± {row['objective_se']:.1f} (SE); T "
            f"{_cell(row['T_s'], 0)} s, D {_cell(row['D_um'], 2)} µm, arrived "
            f"{100 * row['arrived_fraction']:.1f} %",
            f"  use it: navctl --strategy policy:{out}"]))
    return EXIT_OK

