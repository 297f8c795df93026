"""Ensemble throughput: particle-steps per second of ``navctl.controller.studies.ensemble`` versus a
plain scalar Python loop of the same model (tests/reference_model.py), measured in the same run;
and the cost of a particle-step at N interacting particles a run (``--particles``, default 10)
against N = 1 (the single-particle kernel), same run, same thread count.

    python bench/ensemble.py [--runs 600] [--particles 10] [--repeats 3]
                             [--out bench/results/ensemble.json]

Workload: OnOff 63 degrees at l = 30 µm (the paper's standard condition), seeded. The compile
time of the kernels is reported apart (first call) and excluded from the rates. With N
particles a run, ``--runs`` / N runs (the same number of legs), and a particle-step is every
particle's step, an arrived one's too (it stays, diffusing, until the run's last leg arrives):
N x the run's longest leg, summed over the runs; a leg-step is a step of a leg until it
arrives (what the statistics are made of: at N = 1 the two are the same). The time includes
placing the particles (in Python), which is also timed alone. Prints a table and writes JSON.
Ratios, not absolute numbers, are what to compare across machines.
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

from navctl.controller.studies.ensemble import (  # noqa: E402
    Condition,
    EnsembleSettings,
    placements,
    simulate,
)
from tests.reference_model import run_once  # noqa: E402

CONDITION = Condition("onoff", 63.0, 30.0)


def ensemble_rate(runs: int, seed: int, threads: int,
                  particles: int = 1) -> tuple[float, int, float]:
    """(particle-steps per second, particle-steps, leg-steps per second) of one ensemble
    call."""
    numba.set_num_threads(threads)
    start = time.perf_counter()
    result = simulate([CONDITION], EnsembleSettings(runs=runs, particles=particles),
                      seed=seed)[0]
    elapsed = time.perf_counter() - start
    assert result.every_run is not None
    longest = result.every_run.steps.reshape(runs, particles).max(axis=1)
    steps = int(longest.sum()) * particles
    return steps / elapsed, steps, int(result.every_run.steps.sum()) / elapsed


def placement_s(runs: int, seed: int, particles: int) -> float:
    """Seconds to place the particles of ``runs`` runs (part of every call above)."""
    start = time.perf_counter()
    placements(CONDITION, EnsembleSettings(runs=runs, particles=particles), seed)
    return time.perf_counter() - start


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
    parser.add_argument("--particles", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "ensemble.json")
    args = parser.parse_args()

    max_threads = numba.config.NUMBA_NUM_THREADS
    start = time.perf_counter()
    simulate([CONDITION], EnsembleSettings(runs=16), seed=0)  # compile (or load the cache)
    first_call_s = time.perf_counter() - start
    n = args.particles
    many_runs = max(1, args.runs // n)
    start = time.perf_counter()
    simulate([CONDITION], EnsembleSettings(runs=2, particles=n), seed=0)
    first_call_many_s = time.perf_counter() - start

    threads = [1, max_threads] if max_threads > 1 else [1]
    rows: dict[str, list[float]] = {"scalar": []}
    for t in threads:
        rows[f"ensemble, {t} thread{'s' * (t > 1)}"] = []
        rows[f"ensemble N = {n}, {t} thread{'s' * (t > 1)}"] = []
    leg_rates: dict[str, list[float]] = {}
    placing: list[float] = []
    for k in range(args.repeats):  # interleaved, so load on the machine hits all alike
        rows["scalar"].append(scalar_rate(args.scalar_runs, seed=k)[0])
        for t in threads:
            name = f"{t} thread{'s' * (t > 1)}"
            rows[f"ensemble, {name}"].append(ensemble_rate(args.runs, seed=k, threads=t)[0])
            rate, _, legs = ensemble_rate(many_runs, seed=k, threads=t, particles=n)
            rows[f"ensemble N = {n}, {name}"].append(rate)
            leg_rates.setdefault(f"ensemble N = {n}, {name}", []).append(legs)
        placing.append(placement_s(many_runs, seed=k, particles=n))
    numba.set_num_threads(max_threads)

    baseline = statistics.median(rows["scalar"])
    print(f"workload: {CONDITION.strategy} {CONDITION.alpha0_deg:g} deg, l = "
          f"{CONDITION.distance_um:g} µm, {args.runs} runs (scalar: {args.scalar_runs} runs)")
    print(f"kernel first call (compile or cache load): {first_call_s:.2f} s; N = {n}: "
          f"{first_call_many_s:.2f} s")
    print(f"N = {n}: {many_runs} runs of {n} particles ({many_runs * n} legs); placing them "
          f"takes {statistics.median(placing):.3f} s of each call")
    print(f"{'implementation':28} {'M particle-steps/s':>20} {'vs scalar':>10}")
    summary = {}
    for name, rates in rows.items():
        median = statistics.median(rates)
        summary[name] = {"median_per_s": median, "all_per_s": rates, "ratio": median / baseline}
        print(f"{name:28} {median / 1e6:20.2f} {median / baseline:9.1f}x")
    print(f"cost of a step, N = {n} / N = 1 (same threads, same run; < 1: cheaper at N = {n}):")
    per_step = {}
    for t in threads:
        name = f"{t} thread{'s' * (t > 1)}"
        one = statistics.median(rows[f"ensemble, {name}"])
        many = statistics.median(rows[f"ensemble N = {n}, {name}"])
        legs = statistics.median(leg_rates[f"ensemble N = {n}, {name}"])
        per_step[name] = {"ns_per_particle_step_n1": 1e9 / one,
                          "ns_per_particle_step": 1e9 / many, "cost_ratio": one / many,
                          "ns_per_leg_step": 1e9 / legs, "leg_step_cost_ratio": one / legs}
        print(f"  {name}: per particle-step {1e9 / one:.0f} ns at N = 1, {1e9 / many:.0f} ns "
              f"at N = {n}: {one / many:.2f}; per leg-step {1e9 / legs:.0f} ns: "
              f"{one / legs:.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "benchmark": "ensemble", "workload": CONDITION.__dict__, "runs": args.runs,
        "particles": n, "runs_of_n_particles": many_runs,
        "repeats": args.repeats, "first_call_s": first_call_s,
        "first_call_many_s": first_call_many_s, "placement_s": placing, "rates": summary,
        "leg_step_rates": leg_rates, "particle_step_cost": per_step,
        "machine": {"python": platform.python_version(), "cpus": max_threads,
                    "numba": numba.__version__},
    }, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
