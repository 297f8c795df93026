"""Image-pipeline latency per frame: full frame and ROI (tracking) mode, against the floor of
one read of the frame, trackpy.locate (if installed) and the paper's 50 ms, in the same run.

    python bench/imaging.py [--frames 400] [--out bench/results/imaging.json]

Frames: 1280 x 1024, 8-bit, one particle at a random place and orientation, noise 5 DN
(navctl.sim_camera.render). Each measurement is the median and 99th percentile of per-frame
wall-clock times after a warm-up; ratios to the floor are what to compare across machines.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from navctl.imaging import Tracker, analyze  # noqa: E402
from navctl.sim_camera.render import ParticleView, Renderer  # noqa: E402

PAPER_MS = 50.0


def latencies_ms(frames: list[Any], fn: Callable[[Any], object], repeats: int = 1) -> list[float]:
    for frame in frames[:20]:  # warm-up (caches, compiled kernels)
        fn(frame)
    out = []
    for _ in range(repeats):
        for frame in frames:
            start = time.perf_counter()
            fn(frame)
            out.append((time.perf_counter() - start) * 1e3)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "imaging.json")
    args = parser.parse_args()

    rng = np.random.default_rng(1)
    renderer = Renderer(rng=rng)
    views = [ParticleView(rng.uniform(40, 1240), rng.uniform(40, 984),
                          rng.uniform(-math.pi, math.pi), rng.uniform(-0.5, 0.5))
             for _ in range(args.frames)]
    frames = [renderer.render([v]) for v in views]
    # ROI mode: a particle that moves a little between frames, as in the loop.
    track = [renderer.render([ParticleView(640 + 0.3 * k, 512 - 0.2 * k, 0.01 * k, 0.2)])
             for k in range(args.frames)]

    buffer = np.empty_like(frames[0])
    tracker = Tracker()
    results: dict[str, list[float]] = {
        "one read of the frame (floor)": latencies_ms(frames, lambda f: np.copyto(buffer, f), 3),
        "navctl full frame": latencies_ms(frames, analyze),
        "navctl ROI (tracking)": latencies_ms(track, tracker.update),
    }
    try:
        import trackpy  # type: ignore[import-not-found]

        trackpy.quiet()
        results["trackpy.locate full frame (diameter 15, invert)"] = latencies_ms(
            frames[:50], lambda f: trackpy.locate(f, 15, invert=True))
    except ImportError:
        print("trackpy is not installed: its row is skipped (pip install trackpy)")

    floor = float(np.median(results["one read of the frame (floor)"]))
    print(f"{len(frames)} frames of {frames[0].shape[1]} x {frames[0].shape[0]} px, 8-bit")
    print(f"{'':48} {'median ms':>10} {'p99 ms':>8} {'x floor':>8} {'x paper':>8}")
    summary = {}
    for name, values in results.items():
        median, p99 = float(np.median(values)), float(np.percentile(values, 99))
        summary[name] = {"median_ms": median, "p99_ms": p99, "vs_floor": median / floor,
                         "paper_over_this": PAPER_MS / median}
        print(f"{name:48} {median:10.3f} {p99:8.3f} {median / floor:8.1f} "
              f"{PAPER_MS / median:7.1f}x")
    print(f"{'the paper (whole analysis)':48} {PAPER_MS:10.1f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"benchmark": "imaging", "frames": len(frames),
                                    "results": summary, "paper_ms": PAPER_MS,
                                    "python": platform.python_version()}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
