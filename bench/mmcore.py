"""The cost of one grab through Micro-Manager (pymmcore-plus's UniMMCore, navctl's simulated
camera as a Python device adapter, sequence acquisition) against one grab from SimCamera,
measured in the same run.

    python bench/mmcore.py [--grabs 200] [--out bench/results/mmcore.json]

Both render the same 1280 x 1024 frames of the simulated rig. SimCamera renders at the grab
(so its grab includes the rendering); through MMCore the device renders in the acquisition
thread, and a grab takes the newest image from the circular buffer (waiting first, so that
one is there: what is timed is the grab, not the exposure). Median and p99, in ms.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from navctl.hardware.cameras import MMCoreCamera  # noqa: E402
from navctl.sim_camera import mm_device  # noqa: E402
from navctl.sim_camera.rig import SimRig  # noqa: E402


def timed(grab, grabs: int, before=None) -> list[float]:  # type: ignore[no-untyped-def]
    out = []
    for _ in range(grabs):
        if before is not None:
            before()
        start = time.perf_counter()
        grab()
        out.append((time.perf_counter() - start) * 1e3)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description="The cost of one grab through Micro-Manager "
                                     "against one from SimCamera, in the same run.")
    parser.add_argument("--grabs", type=int, default=200)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "mmcore.json")
    args = parser.parse_args()
    sim = SimRig(seed=1)
    camera = sim.camera()
    camera.open()
    rig = SimRig(seed=1)
    mm_device.attach(rig)
    mm = MMCoreCamera(ROOT / "sim_camera" / "navctl-sim.cfg", exposure_ms=5.0, timeout_s=2.0)
    mm.open()
    mm.grab()
    results = {
        "SimCamera.grab (renders the frame)": timed(camera.grab, args.grabs),
        "MMCoreCamera.grab (newest image from the buffer)": timed(
            mm.grab, args.grabs, before=lambda: time.sleep(0.012)),
    }
    mm.close()
    mm_device.attach(None)
    print(f"{'grab':50} {'median ms':>10} {'p99 ms':>8}")
    summary = {}
    for name, values in results.items():
        p99 = float(np.percentile(values, 99))
        summary[name] = {"median_ms": statistics.median(values), "p99_ms": p99}
        print(f"{name:50} {statistics.median(values):10.3f} {p99:8.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"benchmark": "mmcore", "grabs": args.grabs,
                                    "results": summary}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
