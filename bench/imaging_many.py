"""Every particle of a full frame, detected and linked (MultiTracker.update), for N = 1, 10
and 20 particles, against the single-particle analysis of a full frame and one read of the
frame, in the same run.

    python bench/imaging_many.py [--frames 150] [--repeats 3] [--seeds 10]
                                 [--out bench/results/imaging_many.json]

Frames: 1280 x 1024, 8-bit, noise 5 DN (navctl.sim_camera.render); N particles placed at
random (seeded), each moving 1 px a frame in its own direction plus a random walk of
0.3 px, reflected at the borders, their axes turning. Each measurement is the median and 99th
percentile of per-frame wall-clock times (a fresh tracker for each repeat, after a warm-up);
ratios to the single-particle full-frame analysis are what to compare across machines. For
N = 20 the update is also split into its detection (analyze_all) and its linking, and set
beside the alternative of windowed analysis: one ROI window around each of the 20 known
positions (analyze_roi, what a windowed tracker would do besides a search for new particles).
The goal (issue #25): detect + link of 20 particles within 20 ms p99.

Accuracy, first: the rendered video of ten particles of the tests (tests/imaging/scenes.py:
pairs passing within two diameters, a pair colliding and touching for five frames, one
entering, one leaving), for ``--seeds`` seeds: identity swaps, the median position and
orientation errors of the FOUND detections, the largest error of a MERGED one.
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

from navctl.imaging import MultiTracker, Tracker, analyze, analyze_all, analyze_roi  # noqa: E402
from navctl.sim_camera.render import ParticleView, Renderer  # noqa: E402
from tests.imaging.scenes import crowd, score  # noqa: E402

GOAL_MS = 20.0
WIDTH, HEIGHT = 1280, 1024


def movie(n: int, frames: int, seed: int) -> tuple[list[Any], np.ndarray]:
    """``frames`` frames of ``n`` moving particles, and their positions (frames, n, 2)."""
    rng = np.random.default_rng(seed)
    renderer = Renderer(rng=np.random.default_rng(seed + 1))
    low, high = np.array([20.0, 20.0]), np.array([WIDTH - 21.0, HEIGHT - 21.0])
    at = rng.uniform(low, high, (n, 2))
    heading = rng.uniform(-math.pi, math.pi, n)
    velocity = np.column_stack([np.cos(heading), np.sin(heading)])
    phi = rng.uniform(-math.pi, math.pi, n)
    psi = rng.uniform(-0.5, 0.5, n)
    images, places = [], []
    for _ in range(frames):
        images.append(renderer.render([ParticleView(x, y, a, b)
                                       for (x, y), a, b in zip(at, phi, psi, strict=True)]))
        places.append(at.copy())
        at = at + velocity + rng.normal(0, 0.3, (n, 2))
        out = (at < low) | (at > high)
        velocity[out] *= -1
        at = np.clip(at, low, high)
        phi = phi + rng.normal(0, 0.05, n)
    return images, np.array(places)


def timed(frames: list[Any], fn: Callable[[Any], object], repeats: int,
          fresh: Callable[[], None] = lambda: None) -> list[float]:
    """Per-frame ms of ``fn`` over ``frames``, ``repeats`` times (``fresh`` before each)."""
    fresh()
    for frame in frames[:10]:  # warm-up (caches, compiled kernels)
        fn(frame)
    out = []
    for _ in range(repeats):
        fresh()
        for frame in frames:
            start = time.perf_counter()
            fn(frame)
            out.append((time.perf_counter() - start) * 1e3)
    return out


def found_by(frames: list[Any], places: np.ndarray) -> dict[str, Any]:
    """What the timed work finds: one pass of a new tracker, against the truth."""
    tracker, ids, far = MultiTracker(), set(), 0.0
    found = []
    for frame, truth in zip(frames, places, strict=True):
        items = tracker.update(frame)
        found.append(sum(item.detection.found for item in items))
        for item in items:
            ids.add(item.id)
            if item.detection.found:
                at = np.array([item.detection.x_px, item.detection.y_px])
                far = max(far, float(np.min(np.hypot(*(truth - at).T))))
    return {"found per frame (median)": float(np.median(found)), "ids in a pass": len(ids),
            "largest error px": round(far, 3)}


def parts(frames: list[Any], places: np.ndarray, repeats: int) -> dict[str, list[float]]:
    """The update's two parts, and the windowed alternative to its detection."""
    out = {"N = 20: of it, analyze_all (detect)": timed(frames, analyze_all, repeats)}
    detections = {id(f): analyze_all(f) for f in frames}
    linker = MultiTracker()
    out["N = 20: of it, MultiTracker.link (link)"] = timed(
        frames, lambda f: linker.link(detections[id(f)]), repeats, linker.reset)
    half = Tracker().settings.roi_size_px / 2
    truth = {id(f): at for f, at in zip(frames, places, strict=True)}

    def windows(frame: Any) -> None:
        for x, y in truth[id(frame)]:
            box = (math.floor(x - half), math.floor(y - half), math.ceil(x + half) + 1,
                   math.ceil(y + half) + 1)
            analyze_roi(frame, box, near=(float(x), float(y)))

    out["N = 20: alternative, 20 ROI windows (analyze_roi)"] = timed(frames, windows, repeats)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--out", type=Path,
                        default=ROOT / "bench" / "results" / "imaging_many.json")
    args = parser.parse_args()

    accuracy = []
    for seed in range(1, args.seeds + 1):
        scene, tracker_ = crowd(seed), MultiTracker()
        rows = [{"frame": k, "id": item.id} | item.detection.as_dict()
                for k, frame in enumerate(scene.frames) for item in tracker_.update(frame)]
        result = score(scene, rows)
        accuracy.append({"seed": seed, "swaps": result.swaps, "ids": len(result.owners),
                         "position_median_px": float(np.median(result.position_px)),
                         "orientation_median_deg": float(np.median(result.orientation_deg)),
                         "merged_max_px": max(result.merged_position_px, default=math.nan)})
    print(f"the rendered video of 10 particles (60 frames of 384 x 288), {args.seeds} seeds:")
    for key in ("swaps", "ids", "position_median_px", "orientation_median_deg",
                "merged_max_px"):
        values = [a[key] for a in accuracy]
        print(f"  {key:24} {min(values):8.3f} .. {max(values):8.3f}")

    results: dict[str, list[float]] = {}
    checks: dict[str, Any] = {}
    single, _ = movie(1, args.frames, seed=1)
    buffer = np.empty_like(single[0])
    results["one read of the frame (floor)"] = timed(
        single, lambda f: np.copyto(buffer, f), args.repeats)
    results["single particle: analyze, full frame"] = timed(single, analyze, args.repeats)
    tracker = Tracker()
    results["single particle: Tracker.update (ROI)"] = timed(
        single, tracker.update, args.repeats, tracker.reset)
    for n in (1, 10, 20):
        frames, places = movie(n, args.frames, seed=10 + n)
        many = MultiTracker()
        results[f"N = {n}: MultiTracker.update (detect + link)"] = timed(
            frames, many.update, args.repeats, many.reset)
        checks[f"N = {n}"] = found_by(frames, places)
        if n == 20:
            results |= parts(frames, places, args.repeats)
        del frames

    base = float(np.median(results["single particle: analyze, full frame"]))
    print(f"{args.frames} frames x {args.repeats} of {WIDTH} x {HEIGHT} px, 8-bit, per N")
    print(f"{'':52} {'median ms':>10} {'p99 ms':>8} {'x single':>9}")
    summary = {}
    for name, values in results.items():
        median, p99 = float(np.median(values)), float(np.percentile(values, 99))
        summary[name] = {"median_ms": median, "p99_ms": p99, "vs_single": median / base}
        print(f"{name:52} {median:10.3f} {p99:8.3f} {median / base:9.2f}")
    p99_20 = summary["N = 20: MultiTracker.update (detect + link)"]["p99_ms"]
    print(f"goal: detect + link of 20 particles p99 <= {GOAL_MS:g} ms: {p99_20:.2f} ms "
          f"({'met' if p99_20 <= GOAL_MS else 'NOT met'})")
    for name, check in checks.items():
        print(f"{name}: {check}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"benchmark": "imaging_many", "frames": args.frames,
                                    "repeats": args.repeats, "results": summary,
                                    "checks": checks, "goal_p99_ms": GOAL_MS,
                                    "accuracy": accuracy,
                                    "python": platform.python_version()}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
