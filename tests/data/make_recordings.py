"""Regenerate the small recordings under tests/data/ (committed; CI replays them).

    python -m tests.data.make_recordings

* ``run_onoff/``: a 40 s closed-loop OnOff run on a 256 x 192 simulated rig, seed 5, 56 px ROI
  crops (navctl's own recording format; the crop holds the 48 px analysis window).
* ``drift.tif``: a foreign 8-bit multi-page TIFF, 30 frames of a particle moving 1.5 px per
  frame along +x and 0.5 px along +y (known path length 30 x hypot(1.5, 0.5) x 0.305 µm),
  rendered at 0.305 µm/px.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import tifffile

from navctl.controller.config import load_config
from navctl.controller.live.session import LiveRun
from navctl.sim_camera.render import CameraModel, ParticleView, Renderer

HERE = Path(__file__).resolve().parent

RUN_CONFIG = {
    "seed": 5,
    "sim": {"width_px": 256, "height_px": 192, "start_px": [60.0, 96.0]},
    "loop": {"max_duration_s": 40.0},
    "recording": {"frames": "roi", "roi_size_px": 56},
}
DRIFT_STEP_PX = (1.5, 0.5)
DRIFT_FRAMES = 30


def make_run(where: Path = HERE) -> Path:
    target = where / "run_onoff"
    shutil.rmtree(target, ignore_errors=True)
    scratch = where / "_scratch"
    shutil.rmtree(scratch, ignore_errors=True)
    config = load_config(None, RUN_CONFIG)
    result = LiveRun(config, record_root=scratch).execute()
    made = Path(result.record_dir)  # type: ignore[arg-type]
    (made / "navctl.log").unlink(missing_ok=True)
    made.rename(target)
    shutil.rmtree(scratch)
    header = json.loads((target / "run.json").read_text())
    header["started_utc"] = "2026-12-13T00:00:00+00:00"  # stable across regenerations
    (target / "run.json").write_text(json.dumps(header, indent=2))
    summary = json.loads((target / "summary.json").read_text())
    summary["record_dir"] = target.name  # renamed above
    (target / "summary.json").write_text(json.dumps(summary, indent=2))
    return target


def make_drift(where: Path = HERE) -> Path:
    renderer = Renderer(CameraModel(128, 96), rng=np.random.default_rng(3))
    frames = [renderer.render([ParticleView(30 + DRIFT_STEP_PX[0] * k, 40 + DRIFT_STEP_PX[1] * k,
                                            math.radians(20), 0.1)])
              for k in range(DRIFT_FRAMES + 1)]
    path = where / "drift.tif"
    tifffile.imwrite(path, np.stack(frames), photometric="minisblack")
    return path


if __name__ == "__main__":
    for made in (make_run(), make_drift()):
        size = sum(p.stat().st_size for p in ([made] if made.is_file() else made.rglob("*")))
        print(f"{made.relative_to(HERE.parent.parent)}: {size / 1024:.0f} KB")
