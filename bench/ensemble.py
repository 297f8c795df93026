"""Ensemble throughput: particle-steps per second of ``navctl.controller.studies.ensemble`` versus a
plain scalar Python loop of the same model (tests/reference_model.py), measured in the same run.

    python bench/ensemble.py [--runs 600] [--repeats 3] [--out bench/results/ensemble.json]

Workload: OnOff 63 degrees at l = 30 µm (the paper's standard condition), seeded. The compile
time of the kernel is reported apart (first call) and excluded from the rates. Prints a table and
writes JSON. Ratios, not absolute numbers, are what to compare across machines.
"""

from __future__ import annotations

import argparse
import json
import platform
import random
import statistics
import sys
import time
from pathlib import Path

import numba

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate  # noqa: E402
from tests.reference_model import run_once  # noqa: E402

CONDITION = Condition("onoff", 63.0, 30.0)


def ensemble_rate(runs: int, seed: int, threads: int) -> tuple[float, int]:
    """(particle-steps per second, particle-steps) of one ensemble call."""
    numba.set_num_threads(threads)
    start = time.perf_counter()
    result = simulate([CONDITION], EnsembleSettings(runs=runs), seed=seed)[0]
    elapsed = time.perf_counter() - start
    steps = int(result.merit.steps.sum())
    return steps / elapsed, steps


def scalar_rate(runs: int, seed: int) -> tuple[float, int]:
    """(particle-steps per second, particle-steps) of the scalar reference loop."""
    rng = random.Random(seed)
    start = time.perf_counter()
    steps = sum(round(run_once("onoff", 63.0, 30.0, rng).T / 0.5) for _ in range(runs))
    return steps / (time.perf_counter() - start), steps


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--runs", type=int, default=600)
    parser.add_argument("--scalar-runs", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "ensemble.json")
    args = parser.parse_args()

    max_threads = numba.config.NUMBA_NUM_THREADS
    start = time.perf_counter()
    simulate([CONDITION], EnsembleSettings(runs=16), seed=0)  # compile (or load the cache)
    first_call_s = time.perf_counter() - start

    rows: dict[str, list[float]] = {"scalar": [], "ensemble, 1 thread": []}
    if max_threads > 1:
        rows[f"ensemble, {max_threads} threads"] = []
    for k in range(args.repeats):  # interleaved, so load on the machine hits all alike
        rows["scalar"].append(scalar_rate(args.scalar_runs, seed=k)[0])
        rows["ensemble, 1 thread"].append(ensemble_rate(args.runs, seed=k, threads=1)[0])
        if max_threads > 1:
            rows[f"ensemble, {max_threads} threads"].append(
                ensemble_rate(args.runs, seed=k, threads=max_threads)[0])
    numba.set_num_threads(max_threads)

    baseline = statistics.median(rows["scalar"])
    print(f"workload: {CONDITION.strategy} {CONDITION.alpha0_deg:g} deg, l = "
          f"{CONDITION.distance_um:g} µm, {args.runs} runs (scalar: {args.scalar_runs} runs)")
    print(f"kernel first call (compile or cache load): {first_call_s:.2f} s")
    print(f"{'implementation':24} {'M particle-steps/s':>20} {'vs scalar':>10}")
    summary = {}
    for name, rates in rows.items():
        median = statistics.median(rates)
        summary[name] = {"median_per_s": median, "all_per_s": rates, "ratio": median / baseline}
        print(f"{name:24} {median / 1e6:20.2f} {median / baseline:9.1f}x")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "benchmark": "ensemble", "workload": CONDITION.__dict__, "runs": args.runs,
        "repeats": args.repeats, "first_call_s": first_call_s, "rates": summary,
        "machine": {"python": platform.python_version(), "cpus": max_threads,
                    "numba": numba.__version__},
    }, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
