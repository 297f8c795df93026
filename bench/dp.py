"""The dp solver: kernel build and solve time per grid and distance, against a baseline measured
in the same run (one ensemble evaluation of 600 runs of OnOff 63° at the same distance).

    python bench/dp.py [--distance 30 100] [--out bench/results/dp.json]
    python bench/dp.py --lateral [--distance 30] [--out bench/results/dp_lateral.json]

For each distance and each grid of ``navctl optimize --method dp`` (and the report's finest):
the build time of the one-step kernel, the solve time (value iteration to the stated bound),
the sweeps, the Bellman value at the start, and both times as multiples of the baseline. A
"front point" of the dp method is one weight W_e (W_d is not solved by dp); its cost is the
sum over the grids of ``optimize --method dp``'s levels.

With ``--lateral``: the lateral solver of the D-weighted front
(:mod:`navctl.controller.studies.dp.front`) instead, at each distance: the lattice's build
time, one Bellman sweep (the mean of 5), one front point solved from the start values (lambda
0.01, cold), and the table written from it, against the same baseline;
each by the front's two-level cycle and by plain Anderson sweeps (``coarse_levels=0``), so
that the two solve times are a ratio measured in one run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("PYTHONWARNINGS", "ignore")

import numba  # noqa: E402
import numpy as np  # noqa: E402

from navctl.controller.studies.dp.polar import PolarProblem  # noqa: E402
from navctl.controller.studies.dp.solve import FINE, LEVELS, TOL_S  # noqa: E402
from navctl.controller.studies.ensemble import (  # noqa: E402
    Condition,
    EnsembleSettings,
    simulate,
)


def baseline_s(distance: float) -> float:
    """Seconds of one ensemble evaluation: 600 runs of OnOff 63 (after a warm-up)."""
    simulate([Condition("onoff", 63.0, distance)], EnsembleSettings(runs=16), 0)
    began = time.perf_counter()
    simulate([Condition("onoff", 63.0, distance)], EnsembleSettings(runs=600), 1)
    return time.perf_counter() - began


def lateral_rows(distance: float, base: float) -> list[dict[str, object]]:
    from navctl.controller.studies.dp import front
    from navctl.controller.studies.dp.lateral import LateralProblem, table

    setup = front.setup_for(distance)
    weight = 0.01  # a point of the 30 µm front
    grid = setup.grid
    rows: list[dict[str, object]] = []
    for levels, kind in ((1, "two-level"), (0, "plain Anderson")):
        problem = LateralProblem(distance, grid, EnsembleSettings(), weight_y2=weight,
                                 coarse_levels=levels)
        apply, _ = problem.operator(problem.costs)
        values = problem.initial()
        apply(values)  # compiled, warm
        began = time.perf_counter()
        for _ in range(5):
            values = apply(values)
        sweep_s = (time.perf_counter() - began) / 5
        solution = problem.solve(tol_s=front.TOL_S)
        began = time.perf_counter()
        written = table(problem, solution, "bench", "bench", {},
                        window_um=setup.window_um)
        table_s = time.perf_counter() - began
        row = {"distance_um": distance, "grid": f"lateral {grid.label()}", "solver": kind,
               "lambda_per_um2": weight, "nodes": int(np.prod(problem.shape)),
               "build_s": problem.build_s, "sweep_s": sweep_s, "solve_s": solution.solve_s,
               "sweeps": solution.sweeps, "table_s": table_s,
               "table_cells": list(written.shape), "bellman_value_s": solution.start_value_s,
               "error_bound_s": solution.error_bound_s, "converged": solution.converged,
               "baseline_s": base, "build_x": problem.build_s / base,
               "sweep_x": sweep_s / base, "solve_x": solution.solve_s / base}
        rows.append(row)
        print(f"l = {distance:5g} µm  lateral ({kind}), lambda {weight:g}: {row['nodes']} "
              f"nodes  build {problem.build_s:.2f} s  sweep {sweep_s:.3f} s "
              f"({row['sweep_x']:.2f} x)  solve {solution.solve_s:.0f} s "
              f"({row['solve_x']:.0f} x, {solution.sweeps} sweeps, every value within "
              f"{solution.error_bound_s:.2g} s)  table {table_s:.1f} s  J = "
              f"{solution.start_value_s:.1f} s", flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--distance", type=float, nargs="+",
                        help="µm (default: 30 100; with --lateral, 30)")
    parser.add_argument("--lateral", action="store_true",
                        help="time the lateral solver of the D-weighted front instead")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    out = args.out or ROOT / "bench" / "results" / ("dp_lateral.json" if args.lateral
                                                    else "dp.json")
    PolarProblem(6.0, LEVELS[0], EnsembleSettings()).solve(tol_s=1e9)  # compile
    rows = []
    for distance in args.distance or ([30.0] if args.lateral else [30.0, 100.0]):
        base = baseline_s(distance)
        if args.lateral:
            rows += lateral_rows(distance, base)
            continue
        for grid in (*LEVELS, FINE):
            problem = PolarProblem(distance, grid, EnsembleSettings())
            solution = problem.solve(tol_s=TOL_S)
            rows.append({"distance_um": distance, "grid": grid.label(),
                         "nodes": int(problem.r_w.shape[0] * problem.r_w.shape[1]
                                      * problem.r_w.shape[2]),
                         "build_s": problem.build_s, "solve_s": solution.solve_s,
                         "sweeps": solution.sweeps, "bellman_value_s": solution.start_value_s,
                         "converged": solution.converged, "baseline_s": base,
                         "build_x": problem.build_s / base, "solve_x": solution.solve_s / base})
            r = rows[-1]
            print(f"l = {distance:5g} µm  {r['grid']:22s} {r['nodes']:8d} nodes  build "
                  f"{r['build_s']:6.2f} s ({r['build_x']:5.1f} x)  solve {r['solve_s']:7.1f} s "
                  f"({r['solve_x']:6.1f} x)  {r['sweeps']:5d} sweeps  V = "
                  f"{r['bellman_value_s']:.2f} s", flush=True)
        point = sum(r["build_s"] + r["solve_s"] for r in rows
                    if r["distance_um"] == distance and r["grid"] != FINE.label())
        print(f"l = {distance:5g} µm  baseline (600 runs of OnOff 63): {base:.2f} s; one dp "
              f"front point (optimize's {len(LEVELS)} grids): {point:.0f} s "
              f"({point / base:.0f} x)")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.platform(), "cpus": os.cpu_count(),
                                    "numba_threads": numba.get_num_threads(), "rows": rows},
                                   indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
