"""The dp solver: kernel build and solve time per grid and distance, against a baseline measured
in the same run (one ensemble evaluation of 600 runs of OnOff 63° at the same distance).

    python bench/dp.py [--distance 30 100] [--out bench/results/dp.json]

For each distance and each grid of ``navctl optimize --method dp`` (and the report's finest):
the build time of the one-step kernel, the solve time (value iteration to the stated bound),
the sweeps, the Bellman value at the start, and both times as multiples of the baseline. A
"front point" of the dp method is one weight W_e (W_d is not solved by dp); its cost is the
sum over the grids of ``optimize --method dp``'s levels.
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--distance", type=float, nargs="+", default=[30.0, 100.0])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "dp.json")
    args = parser.parse_args()
    PolarProblem(6.0, LEVELS[0], EnsembleSettings()).solve(tol_s=1e9)  # compile
    rows = []
    for distance in args.distance:
        base = baseline_s(distance)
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
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": platform.platform(), "cpus": os.cpu_count(),
                                    "numba_threads": numba.get_num_threads(), "rows": rows},
                                   indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
