"""The many-particle loop on the simulated rig: the compute of a tick for N = 1, 5, 10, 20
steered particles against the one-particle loop's, and a campaign's legs per rig hour for
N = 1 and N = 10, in the same run.

    python bench/many_loop.py [--ticks 200] [--legs 40] [--out bench/results/many_loop.json]

Tick compute: the wall-clock time of a tick's own work, what the rig would spend: the analysis
(every particle detected and linked), the decisions and the spot set (the simulated rig's
rendering of the frame, its "grab", is left out: at the rig a grab is a frame read). Full frames
of 1280 x 1024 px, the particles placed by the seed, OnOff at l = 30 µm; each N's median and
99th percentile over ``--ticks`` ticks after a warm-up, and the ratio of each p99 to the
one-particle loop's (the baseline, measured here) and to the 500 ms deadline. The goal
(issue #25): p99 <= 20 ms at N = 20.

Throughput: a campaign of ``--legs`` legs at the issue's condition, OnOff 63° at l = 30 µm in
the paper's 390 x 312 µm field (1280 x 1024 px at 0.305 µm), N = 1 and N = 10 (virtual time,
so rig time is what the rig would take): legs per rig hour and their ratio, over the whole
campaign (its last legs run alone: the campaign waits for the slowest, which a short campaign
pays for) and over its steady part (until the last leg began: the legs begun after the start,
each one's particle having ended its previous, per rig hour until then); and each campaign's
mean T with its standard error, N = 10 against N = 1.
The goals: >= 8x the legs per rig hour at N = 10, and T within 10 %.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from navctl.controller.campaign.record import read_legs, rig_seconds  # noqa: E402
from navctl.controller.campaign.runner import run_campaign, start  # noqa: E402
from navctl.controller.config import load_config  # noqa: E402
from navctl.controller.live.events import StepCallback  # noqa: E402
from navctl.controller.live.session import LiveRun  # noqa: E402

GOAL_P99_MS = 20.0
GOAL_THROUGHPUT = 8.0


def tick_compute(n: int, ticks: int) -> dict[str, float]:
    """Median and p99 (ms) of a tick's analysis + decision + actuation with n particles."""
    config = load_config(None, {"many": {"particles": n}, "seed": 7,
                                "target": {"distance_um": 30.0},
                                "loop": {"max_duration_s": 0.5 * (ticks + 20)}})
    spent: list[float] = []

    def keep(step: Any) -> None:
        if step.tick >= 10:  # after the warm-up
            stage = step.stage_ms
            spent.append(stage["analysis"] + stage["decision"] + stage["actuation"])
    LiveRun(config, subscribers=[StepCallback(keep, "bench")]).execute()
    values = np.asarray(spent)
    return {"ticks": len(values), "median_ms": float(np.median(values)),
            "p99_ms": float(np.percentile(values, 99))}


def throughput(n: int, legs: int, margin_um: float | None = None,
               seed: int = 11) -> dict[str, float]:
    """A campaign's legs per rig hour with n particles (virtual time), its mean T, and the
    share of the particles' time spent in a leg (the rest: waiting for a leg that fits or
    for the particle to be in the plane, or a lost particle's empty place)."""
    many: dict[str, Any] = {"particles": n}
    if margin_um is not None:
        many["margin_um"] = margin_um
    config = load_config(None, {"many": many, "seed": seed, "target": {"distance_um": 30.0}})
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp) / "campaign"
        start(directory, config, legs)
        began = time.perf_counter()
        outcome = run_campaign(directory, config, legs)
        wall = time.perf_counter() - began
        done = read_legs(directory)
        hours = rig_seconds(directory) / 3600.0
        in_legs = sum(leg.ended_s - leg.started_s for leg in done) / (n * hours * 3600.0)
    # the steady part of each session, until its last leg began: every leg begun after the
    # session's start is one that ended (its particle's previous), so that many legs ended
    # in it (a session ends when its particles are lost; the next one starts at 0 again)
    steady_legs, steady_s = 0, 0.0
    for session in sorted({leg.session for leg in done}):
        mine = [leg for leg in done if leg.session == session]
        steady_legs += sum(leg.started_s > 0 for leg in mine)
        steady_s += max(leg.started_s for leg in mine)
    last_start = steady_s
    steady = [None] * steady_legs
    t = np.array([leg.T_s for leg in done if leg.T_s is not None])
    return {"legs": len(done), "sessions": len({leg.session for leg in done}),
            "rig_hours": hours, "legs_per_rig_hour": len(done) / hours,
            "steady_legs_per_rig_hour": len(steady) / (last_start / 3600.0)
            if last_start > 0 else float("nan"),
            "arrived": len(t), "lost": sum(leg.outcome == "lost" for leg in done),
            "timeout": sum(leg.outcome == "timeout" for leg in done),
            "T_mean_s": float(t.mean()),
            "T_se_s": float(t.std(ddof=1) / np.sqrt(len(t))), "wall_s": wall,
            "share_in_legs": in_legs,
            "predicted_T_s": outcome.result["predicted"]["T_s"]["mean"],
            "z": outcome.result["predicted"]["z"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=200)
    parser.add_argument("--legs", type=int, default=40)
    parser.add_argument("--margin", type=float, default=None,
                        help="[many] margin_um of the campaigns (default: the config's)")
    parser.add_argument("--seed", type=int, default=11, help="the campaigns' seed")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/many_loop.json")
    args = parser.parse_args()
    ticks = {n: tick_compute(n, args.ticks) for n in (1, 5, 10, 20)}
    base = ticks[1]["p99_ms"]
    for row in ticks.values():
        row["p99_vs_one"] = row["p99_ms"] / base
        row["p99_of_deadline"] = row["p99_ms"] / 500.0
    legs = {n: throughput(n, args.legs, args.margin, args.seed) for n in (1, 10)}
    ratio = legs[10]["legs_per_rig_hour"] / legs[1]["legs_per_rig_hour"]
    steady = legs[10]["steady_legs_per_rig_hour"] / legs[1]["steady_legs_per_rig_hour"]
    t_ratio = legs[10]["T_mean_s"] / legs[1]["T_mean_s"]
    t_ratio_se = t_ratio * float(np.hypot(legs[10]["T_se_s"] / legs[10]["T_mean_s"],
                                          legs[1]["T_se_s"] / legs[1]["T_mean_s"]))
    result = {"machine": platform.platform(), "python": platform.python_version(),
              "tick_compute": ticks, "campaign": legs, "throughput_ratio_10_vs_1": ratio,
              "steady_throughput_ratio_10_vs_1": steady,
              "T_ratio_10_vs_1": t_ratio, "T_ratio_se": t_ratio_se,
              "goals": {"p99_at_20_ms": GOAL_P99_MS, "throughput_ratio": GOAL_THROUGHPUT},
              "met": {"p99_at_20": ticks[20]["p99_ms"] <= GOAL_P99_MS,
                      "throughput": ratio >= GOAL_THROUGHPUT,
                      "T_within_10_percent": abs(t_ratio - 1) <= 0.10}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    for n, row in ticks.items():
        print(f"N = {n:2d}: tick compute median {row['median_ms']:.2f} ms, p99 "
              f"{row['p99_ms']:.2f} ms ({row['p99_vs_one']:.2f}x the one-particle loop's, "
              f"{100 * row['p99_of_deadline']:.1f} % of the deadline)")
    for n, row in legs.items():
        print(f"campaign N = {n:2d}: {row['legs']} legs in {row['rig_hours']:.2f} rig h: "
              f"{row['legs_per_rig_hour']:.2f} legs per rig hour (steady part "
              f"{row['steady_legs_per_rig_hour']:.2f}); T {row['T_mean_s']:.0f} ± "
              f"{row['T_se_s']:.0f} s (SE, {row['arrived']} arrived, {row['lost']} lost, "
              f"{row['timeout']} timeout; {100 * row['share_in_legs']:.0f} % of the "
              f"particle-time in a leg; {row['wall_s']:.0f} s wall); predicted T "
              f"{row['predicted_T_s']:.0f} s, z T {row['z']['T_s']:+.2f}, "
              f"D {row['z']['D_um']:+.2f}")
    print(f"throughput N = 10 vs N = 1: {ratio:.1f}x over the whole campaign, {steady:.1f}x "
          f"over its steady part (goal >= {GOAL_THROUGHPUT:g}x); T ratio {t_ratio:.3f} ± "
          f"{t_ratio_se:.3f} (goal within 10 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
