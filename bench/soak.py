"""Soak: many long runs on the simulated rig, for memory growth, overruns and outcomes.

    python bench/soak.py [--runs 100] [--realtime-s 1800] [--out bench/results/soak.json]

1. ``--runs`` runs of up to six hours each in virtual time (full 1280 x 1024 frames, default
   settings, l = 30 µm, strategies in turn: onoff, linscl, mindev, always-on, off; seeds 0..),
   the resident memory of the process after every run.
2. One run of ``--realtime-s`` seconds in real time (0.5 s period, ROI recording to a
   temporary directory), the resident memory every minute, overruns and deadline error.

Memory growth is reported from run 10 on (the first runs load compiled kernels and caches).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from navctl.controller.config import load_config  # noqa: E402
from navctl.controller.live.events import StepCallback  # noqa: E402
from navctl.controller.live.recording import read_steps  # noqa: E402
from navctl.controller.live.session import LiveRun  # noqa: E402

STRATEGIES = ["onoff", "linscl", "mindev", "always-on", "off"]


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def virtual_runs(n: int) -> dict[str, Any]:
    outcomes: Counter[str] = Counter()
    rss, ticks, overruns, wall = [], 0, 0, time.perf_counter()
    for k in range(n):
        name = STRATEGIES[k % len(STRATEGIES)]
        config = load_config(None, {"strategy": {"name": name}, "seed": k})
        result = LiveRun(config).execute()
        outcomes[f"{name}: {result.outcome.value}"] += 1
        ticks += result.step_count
        overruns += result.overruns
        rss.append(rss_mb())
        assert result.safe_off is not None and result.safe_off.confirmed, result.reason
        print(f"run {k + 1}/{n}: {name} {result.outcome.value} after {result.elapsed_s:.0f} s "
              f"({result.step_count} ticks), RSS {rss[-1]:.1f} MB", file=sys.stderr, flush=True)
    base = rss[min(9, len(rss) - 1)]
    return {"runs": n, "ticks": ticks, "virtual_hours": ticks * 0.5 / 3600,
            "wall_s": time.perf_counter() - wall, "overruns": overruns,
            "outcomes": dict(sorted(outcomes.items())),
            "rss_mb": {"after_run_1": rss[0], "after_run_10": base, "last": rss[-1],
                       "growth_from_run_10": rss[-1] - base, "max": max(rss)},
            "safe_off_confirmed": n}


def realtime_run(seconds: float) -> dict[str, Any]:
    samples: list[tuple[float, float]] = []
    next_sample = [0.0]

    def sample(step: Any) -> None:
        if step.t_s >= next_sample[0]:
            samples.append((step.t_s, rss_mb()))
            next_sample[0] += 60.0

    with tempfile.TemporaryDirectory() as tmp:
        config = load_config(None, {"strategy": {"name": "onoff"}, "seed": 1, "realtime": True,
                                    "target": {"distance_um": 150.0},
                                    "loop": {"max_duration_s": seconds}})
        run = LiveRun(config, record_root=Path(tmp), subscribers=[StepCallback(sample)])
        result = run.execute()
        steps = read_steps(Path(result.record_dir))  # type: ignore[arg-type]
    error = np.array([s.times["t_start"] - s.times["t_deadline"] for s in steps[1:]]) * 1e3
    assert run.loop is not None
    compute = np.asarray(run.loop.latencies_ms[1:])
    return {"seconds": seconds, "ticks": result.step_count, "outcome": result.outcome.value,
            "overruns": result.overruns, "stale_frames": result.stale_frames,
            "deadline_error_ms": {"p50": float(np.percentile(error, 50)),
                                  "p99": float(np.percentile(error, 99)),
                                  "max": float(error.max())},
            "compute_ms": {"p50": float(np.percentile(compute, 50)),
                           "p99": float(np.percentile(compute, 99)),
                           "max": float(compute.max())},
            "rss_mb": {"first": samples[0][1], "last": samples[-1][1],
                       "growth": samples[-1][1] - samples[0][1]},
            "safe_off_confirmed": bool(result.safe_off and result.safe_off.confirmed)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--realtime-s", type=float, default=1800.0)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "soak.json")
    args = parser.parse_args()
    results = {"virtual": virtual_runs(args.runs), "realtime": realtime_run(args.realtime_s)}
    v, r = results["virtual"], results["realtime"]
    mem = v["rss_mb"]
    print(f"virtual: {v['runs']} runs, {v['virtual_hours']:.0f} h of rig time in "
          f"{v['wall_s'] / 60:.1f} min; overruns {v['overruns']}; RSS "
          f"{mem['after_run_10']:.1f} -> {mem['last']:.1f} MB "
          f"(growth {mem['growth_from_run_10']:+.1f} MB)")
    print(f"  outcomes: {v['outcomes']}")
    print(f"real time: {r['seconds'] / 60:.0f} min, {r['ticks']} ticks, {r['outcome']}, overruns "
          f"{r['overruns']}, deadline error p99 {r['deadline_error_ms']['p99']:.3f} ms, compute "
          f"p99 {r['compute_ms']['p99']:.2f} ms, RSS growth {r['rss_mb']['growth']:+.1f} MB")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"benchmark": "soak", "results": results}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
