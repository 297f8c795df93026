"""Regenerate the small recordings under tests/data/ (committed; CI replays them).

    python -m tests.data.make_recordings

* ``run_onoff/``: a 40 s closed-loop OnOff run on a 256 x 192 simulated rig, seed 5, 56 px ROI
  crops (navctl's own recording format; the crop holds the 48 px analysis window).
* ``drift.tif``: a foreign 8-bit multi-page TIFF, 30 frames of a particle moving 1.5 px per
  frame along +x and 0.5 px along +y (known path length 30 x hypot(1.5, 0.5) x 0.305 µm),
  rendered at 0.305 µm/px.
* ``three_particles.tif``: a foreign 8-bit multi-page TIFF, 30 frames of 128 x 96 px, three
  particles (:data:`THREE_PATHS`): two that pass each other head-on on lines 18 px apart (a
  diameter and a third), and one that wanders below them (``navctl analyze --particles``).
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
#: (x0, y0, vx, vy, phi) in px, px a frame and rad of the three particles of
#: three_particles.tif; each also walks at random, 0.2 px a frame (seeded)
THREE_PATHS = ((12.0, 30.0, 3.5, 0.0, 0.2), (116.0, 48.0, -3.5, 0.0, 2.8),
               (62.0, 80.0, 0.5, -0.2, -1.2))
THREE_FRAMES = 30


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


def three_truth() -> tuple[np.ndarray, np.ndarray]:
    """x and y (px) of the particles of three_particles.tif, shape (frames, 3)."""
    rng = np.random.default_rng(11)
    t = np.arange(THREE_FRAMES, dtype=np.float64)[:, None]
    paths = np.array(THREE_PATHS)
    walk = np.cumsum(rng.normal(0, 0.2, (2, THREE_FRAMES, 3)), axis=1)
    return paths[:, 0] + paths[:, 2] * t + walk[0], paths[:, 1] + paths[:, 3] * t + walk[1]


def make_three(where: Path = HERE) -> Path:
    renderer = Renderer(CameraModel(128, 96), rng=np.random.default_rng(12))
    x, y = three_truth()
    frames = [renderer.render([ParticleView(x[k, i], y[k, i], THREE_PATHS[i][4], 0.1)
                               for i in range(3)]) for k in range(THREE_FRAMES)]
    path = where / "three_particles.tif"
    tifffile.imwrite(path, np.stack(frames), photometric="minisblack")
    return path


if __name__ == "__main__":
    for made in (make_run(), make_drift(), make_three()):
        size = sum(p.stat().st_size for p in ([made] if made.is_file() else made.rglob("*")))
        print(f"{made.relative_to(HERE.parent.parent)}: {size / 1024:.0f} KB")
