"""Start-up time of navctl's commands, as whole processes, against ``python -c "import numpy"``
measured in the same run.

    python bench/startup.py [--repeats 7] [--out bench/results/startup.json]

Each command is run ``--repeats`` times, interleaved with the baseline (so load on the machine
hits all alike); the table gives medians and the ratio to the baseline's median. The start-up
of ``navctl simulate`` is the wall time of the same command with one run of one second, so the
fraction of a 600-run simulation spent starting up is (start-up) / (wall time of 600 runs).
The kernels are compiled (or loaded from numba's cache) once before timing.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NAVCTL = str(Path(sys.executable).with_name("navctl"))

BASELINE = [sys.executable, "-c", "import numpy"]
COMMANDS: dict[str, list[str]] = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "navctl --help": [NAVCTL, "--help"],
    "navctl --version": [NAVCTL, "--version"],
    "navctl config --show": [NAVCTL, "config", "--show"],
    "simulate start-up (1 run of 1 s)": [NAVCTL, "simulate", "--strategy", "onoff", "--runs",
                                         "1", "--max-duration", "1"],
    "simulate onoff 63, l 30, 600 runs": [NAVCTL, "simulate", "--strategy", "onoff", "--runs",
                                          "600"],
    "simulate mindev, l 30, 600 runs": [NAVCTL, "simulate", "--strategy", "mindev", "--runs",
                                        "600"],
    "simulate mindev, l 100, 600 runs": [NAVCTL, "simulate", "--strategy", "mindev",
                                         "--distance", "100", "--runs", "600"],
}


def wall_s(cmd: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   cwd=ROOT)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description="Start-up time of navctl's commands, as "
                                     "whole processes, against importing numpy.")
    parser.add_argument("--repeats", type=int, default=7, help="runs of each (default 7)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "startup.json",
                        help="where to write the JSON (default bench/results/startup.json)")
    args = parser.parse_args()
    subprocess.run([NAVCTL, "warmup"], check=True, stdout=subprocess.DEVNULL)
    times: dict[str, list[float]] = {"baseline": [], **{name: [] for name in COMMANDS}}
    for _ in range(args.repeats):
        for name, cmd in [("baseline", BASELINE), *COMMANDS.items()]:
            times[name].append(wall_s(cmd))
    medians = {name: statistics.median(values) for name, values in times.items()}
    base = medians["baseline"]
    startup = medians["simulate start-up (1 run of 1 s)"]
    print(f"baseline: python -c 'import numpy', median {base * 1e3:.0f} ms "
          f"({args.repeats} repeats)")
    print(f"{'command':36} {'median ms':>10} {'x numpy':>8} {'start-up share':>15}")
    rows = {}
    for name in COMMANDS:
        share = startup / medians[name] if name.startswith("simulate") and "600" in name \
            else None
        rows[name] = {"median_s": medians[name], "all_s": times[name],
                      "ratio_to_numpy_import": medians[name] / base, "startup_share": share}
        print(f"{name:36} {medians[name] * 1e3:10.0f} {medians[name] / base:8.2f} "
              f"{'' if share is None else f'{100 * share:.0f} %':>15}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "benchmark": "startup", "repeats": args.repeats, "baseline_s": base,
        "baseline_all_s": times["baseline"], "commands": rows,
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
