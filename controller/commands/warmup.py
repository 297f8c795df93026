"""``navctl warmup``: compile (or load from numba's cache) every compiled kernel navctl has.

numba compiles a kernel the first time it is called and caches the machine code beside the
sources (in ``__pycache__``; in a user cache folder when that is not writable), so only the
very first command after an install pays the compilation. This command pays it up front.
"""

from __future__ import annotations

import argparse
import time

from navctl.controller.output import EXIT_OK


def warm_up_all() -> dict[str, float]:
    """Seconds each group of kernels took to compile or load."""
    import numpy as np

    timings: dict[str, float] = {}
    start = time.perf_counter()
    from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate

    simulate([Condition("onoff", 63.0, 30.0)], EnsembleSettings(runs=1, max_duration_s=1.0),
             seed=0)
    timings["ensemble"] = time.perf_counter() - start
    start = time.perf_counter()
    from navctl.imaging import warm_up

    warm_up()
    timings["imaging"] = time.perf_counter() - start
    start = time.perf_counter()
    from navctl.sim_camera.render import CameraModel, ParticleView, Renderer

    Renderer(CameraModel(64, 64), rng=np.random.default_rng(0)).render([ParticleView(32, 32)])
    timings["renderer"] = time.perf_counter() - start
    return timings


def main(args: argparse.Namespace) -> int:
    timings = warm_up_all()
    print("kernels ready: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    return EXIT_OK
