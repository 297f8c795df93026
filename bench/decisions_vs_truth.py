"""The live loop's decisions against the same strategy's on the particle's true orientation:
how often they differ, by the true tilt, on the simulated rig.

    python bench/decisions_vs_truth.py [--legs 15] [--out bench/results/decisions_vs_truth.json]

A one-particle campaign (the many-particle loop, spot mode) at OnOff 63°, l = 30 µm; at every
tick with a leg in progress, the loop's decision (lit or dark, from the image's p) is set
beside OnOff on the rig's truth (the true in-plane p and position, the same target), and the
image's p against the true p: the direction error and the measured |p|, in bins of the true
|p| (= cos psi). The ensemble (`navctl simulate`, a campaign's prediction) decides on the true
p: this is the part of the rig that it does not model.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from navctl.controller.config import load_config  # noqa: E402
from navctl.controller.live.events import StepCallback  # noqa: E402
from navctl.controller.live.many.loop import LegPlanner  # noqa: E402
from navctl.controller.live.session import LiveRun  # noqa: E402
from navctl.controller.live.steps import Step  # noqa: E402

ALPHA0_DEG = 63.0
BINS = (0.0, 0.3, 0.5, 0.7, 0.85, 0.95, 1.01)


def _off_by(p: np.ndarray, towards: np.ndarray) -> float:
    """The angle (rad, 0..pi) between p and the direction ``towards``."""
    diff = math.atan2(p[1], p[0]) - math.atan2(towards[1], towards[0])
    return abs((diff + math.pi) % (2 * math.pi) - math.pi)


def measure(legs: int, seed: int) -> np.ndarray:
    """Per tick in a leg: lit (live), lit on the truth, the direction error (deg), the true
    |p|, the measured |p|."""
    config = load_config(None, {"many": {"particles": 1}, "seed": seed,
                                "strategy": {"alpha0_deg": ALPHA0_DEG},
                                "target": {"distance_um": 30.0}})
    rows: list[tuple[float, float, float, float, float]] = []
    holder: dict[str, LiveRun] = {}

    def on_step(step: Step) -> None:
        p = step.particles[0]
        if p.target_um is None or p.x_um is None or p.p_x is None or p.p_y is None:
            return
        truth = holder["run"].rig.sim.particle_truth()
        target = np.array(p.target_um)
        true_p, true_r = truth.p[0], truth.r_um[0]
        seen_p = np.array([p.p_x, p.p_y])
        alpha0 = math.radians(ALPHA0_DEG)
        rows.append((float(p.v_um_s > 0), float(_off_by(true_p, target - true_r) < alpha0),
                     math.degrees(_off_by(seen_p, true_p)),
                     float(np.hypot(*true_p)), float(np.hypot(*seen_p))))

    planner = LegPlanner(30.0, config.many, legs_per_particle=None, total_legs=legs)
    holder["run"] = LiveRun(config, subscribers=[StepCallback(on_step, "the bench")],
                            planner=planner)
    holder["run"].execute()
    return np.array(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--legs", type=int, default=15)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--out", type=Path,
                        default=ROOT / "bench/results/decisions_vs_truth.json")
    args = parser.parse_args()
    a = measure(args.legs, args.seed)
    lit, truth_lit, error_deg, true_p, seen_p = a.T
    result: dict[str, Any] = {
        "ticks": len(a), "lit": float(lit.mean()), "lit_on_the_truth": float(truth_lit.mean()),
        "agree": float((lit == truth_lit).mean()), "bins": []}
    print(f"{len(a)} ticks in {args.legs} legs: lit {100 * lit.mean():.1f} % (on the truth "
          f"{100 * truth_lit.mean():.1f} %); the decisions agree on "
          f"{100 * result['agree']:.1f} % of the ticks")
    for lo, hi in itertools.pairwise(BINS):
        m = (true_p >= lo) & (true_p < hi)
        if not m.any():
            continue
        row = {"true_p": [lo, min(hi, 1.0)], "ticks": int(m.sum()),
               "agree": float((lit[m] == truth_lit[m]).mean()),
               "direction_error_median_deg": float(np.median(error_deg[m])),
               "direction_error_p90_deg": float(np.quantile(error_deg[m], 0.9)),
               "measured_p_median": float(np.median(seen_p[m]))}
        result["bins"].append(row)
        print(f"true |p| {lo:.2f}-{min(hi, 1.0):.2f}: {row['ticks']:6d} ticks, agree "
              f"{100 * row['agree']:.1f} %, direction error median "
              f"{row['direction_error_median_deg']:.1f}° (p90 "
              f"{row['direction_error_p90_deg']:.1f}°), measured |p| median "
              f"{row['measured_p_median']:.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
