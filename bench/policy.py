"""Policy tables and Dask: the lookup per tick, the table in the ensemble kernel, and the
ensemble on 1 and 2 Dask workers, each against a baseline measured in the same run.

    python bench/policy.py [--repeats 5] [--out bench/results/policy.json]

* lookup: one decision of the live loop (``speed_one``) with a shipped 4-axis table
  (front-100um-w600), against OnOff's and MinDev's laws on the same inputs;
* kernel: particle-steps per second of the ensemble with the table against OnOff 63
  (600 runs at 30 µm, in-process, every core);
* Dask: one study (8 conditions of 600 runs of MinDev at 30 µm, 24 tasks) on a LocalCluster of
  1 and of 2 worker processes (one thread each) against in-process on 1 and on every thread;
  and the
  overhead per task: 200 tiny tasks (16 runs of 1 step) on 1 worker, per task.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("PYTHONWARNINGS", "ignore")

import numba  # noqa: E402
import numpy as np  # noqa: E402

from navctl.controller.policy_files import read_policy  # noqa: E402
from navctl.controller.studies.cluster import connect  # noqa: E402
from navctl.controller.studies.ensemble import (  # noqa: E402
    Condition,
    EnsembleSettings,
    run_task,
    simulate,
)
from navctl.strategies import StrategyParams, get_strategy  # noqa: E402
from navctl.strategies.policy import Policy  # noqa: E402

POLICY = "front-100um-w600"


def lookup_us(decide, inputs) -> float:
    """Median µs of one decision over the inputs (10 passes)."""
    times = []
    for _ in range(10):
        start = time.perf_counter()
        for r, p in inputs:
            decide(r, p)
        times.append((time.perf_counter() - start) / len(inputs) * 1e6)
    return statistics.median(times)


def kernel_rate(condition: Condition, seed: int) -> float:
    start = time.perf_counter()
    result = simulate([condition], EnsembleSettings(runs=600), seed=seed)[0]
    return float(result.merit.steps.sum()) / (time.perf_counter() - start) / 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "policy.json")
    args = parser.parse_args()
    out: dict[str, object] = {"machine": platform.machine(), "cpus": os.cpu_count()}

    table = read_policy(POLICY)
    policy = Policy(f"policy:{POLICY}", table)
    params = StrategyParams()
    rng = np.random.default_rng(1)
    inputs = []
    for _ in range(2000):
        phi = rng.uniform(-math.pi, math.pi)
        inputs.append(((float(rng.uniform(0, 30)), float(rng.normal(0, 3))),
                       (math.cos(phi), math.sin(phi))))
    r0, rt = (0.0, 0.0), (30.0, 0.0)
    deciders = {
        f"policy {POLICY} ({len(table.features)} axes, {table.speed_fraction.size} cells)":
            lambda r, p: policy.speed_one(r, p, r0, rt, params),
        "onoff law": lambda r, p: get_strategy("onoff").speed_one(r, p, r0, rt, params),
        "mindev law": lambda r, p: get_strategy("mindev").speed_one(r, p, r0, rt, params),
    }
    lookups = {name: statistics.median(lookup_us(f, inputs) for _ in range(args.repeats))
               for name, f in deciders.items()}
    base = lookups["onoff law"]
    print(f"{'one decision (live loop)':52} {'µs':>8} {'x onoff':>8}")
    for name, us in lookups.items():
        print(f"{name:52} {us:8.2f} {us / base:8.2f}")
    out["lookup_us"] = lookups

    simulate([Condition("onoff", 63, 30)], EnsembleSettings(runs=16), 0)  # load the kernel
    rates: dict[str, list[float]] = {"onoff 63": [], POLICY: []}
    for k in range(args.repeats):
        rates["onoff 63"].append(kernel_rate(Condition("onoff", 63.0, 30.0), k))
        rates[POLICY].append(kernel_rate(Condition(f"policy:{POLICY}", 63.0, 30.0,
                                                   policy=table), k))
    medians = {name: statistics.median(v) for name, v in rates.items()}
    print(f"\n{'ensemble kernel, 600 runs at 30 µm':52} {'M st/s':>8} {'x onoff':>8}")
    for name, rate in medians.items():
        print(f"{name:52} {rate:8.2f} {rate / medians['onoff 63']:8.2f}")
    out["kernel_m_steps_s"] = medians

    study = [Condition("mindev", 63.0 + k, 30.0) for k in range(8)]
    settings = EnsembleSettings(runs=600)
    dask: dict[str, float] = {}
    for threads in (1, numba.config.NUMBA_NUM_THREADS):
        start = time.perf_counter()
        reference = simulate(study, settings, seed=3, executor=lambda tasks, done, n=threads: [
            run_task(t, threads=n) for t in tasks])
        dask[f"in-process, {threads} thread(s)"] = time.perf_counter() - start
    for workers in (1, 2):
        with connect(f"local:{workers}") as run:
            simulate(study[:1], EnsembleSettings(runs=16), seed=0, executor=run)  # warm
            start = time.perf_counter()
            result = simulate(study, settings, seed=3, executor=run)
            dask[f"dask, {workers} worker(s)"] = time.perf_counter() - start
            assert all(np.array_equal(a.merit.steps, b.merit.steps)
                       for a, b in zip(result, reference, strict=True))
            if workers == 1:
                tiny = [Condition("onoff", 63.0, 30.0 + k) for k in range(200)]
                short = EnsembleSettings(runs=16, max_duration_s=0.5)
                start = time.perf_counter()
                simulate(tiny, short, seed=0, executor=run)
                dask["per-task overhead"] = (time.perf_counter() - start) / len(tiny)
    print(f"\n{'8 x 600 runs of MinDev at 30 µm (24 tasks)':52} {'s':>8} {'x 1 wkr':>8}")
    for name, seconds in dask.items():
        if name != "per-task overhead":
            print(f"{name:52} {seconds:8.2f} {seconds / dask['dask, 1 worker(s)']:8.2f}")
    speed_up = dask["dask, 1 worker(s)"] / dask["dask, 2 worker(s)"]
    print(f"speed-up from 1 to 2 workers: {speed_up:.2f}x; overhead per task (200 tasks of "
          f"one step on 1 worker): {dask['per-task overhead'] * 1e3:.1f} ms")
    out["dask_s"] = dask | {"speed_up_1_to_2": speed_up}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
