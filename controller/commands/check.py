"""``navctl check`` (bring a rig up: is each device there, and who is it?) and ``navctl warmup``
(compile the kernels now).

``navctl check`` opens every device the config and the flags name (a device without a port is
the simulated one, and says so), identifies it, reads its state, switches it off and reads it
back, through the rig every run uses (:func:`~navctl.controller.live.rig.open_rig`): swapped
ports, a silent port, a device that answers as another kind are each one line, and whatever
answered is switched off in the protocol it answered. ``--dry-run S`` then grabs frames for S
seconds with the light armed at the threshold intensity (the particle is lit but not driven)
and reports the camera's frame rate, the frames dropped and how often the particle was found;
the light ends off. Exit 0 when every device answered and ended off, 1 otherwise, 2 for bad
input.

``navctl warmup``: numba compiles a kernel the first time it is called and caches the machine
code beside the sources (in ``__pycache__``; in a user cache folder when that is not
writable), so only the very first command after an install pays the compilation. This command
pays it up front.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from navctl.controller import logs
from navctl.controller.commands.settings import resolve
from navctl.controller.live.rig import Rig, StartFailed, open_rig
from navctl.controller.live.ticks import FreshFrames, Schedule
from navctl.controller.output import EXIT_FAILED, EXIT_OK, print_json
from navctl.hardware.errors import ConfigError
from navctl.imaging import Tracker


def check(args: argparse.Namespace) -> int:
    config = resolve(args)
    kept = logs.keep_records()  # the devices' lines, for --debug and a failure's report
    rig = open_rig(config, getattr(args, "guard", None), warm_up=args.dry_run is not None)
    camera: dict[str, Any] | None = None
    started = True
    try:
        with rig:
            if args.dry_run is not None:
                camera = dry_run(rig, args.dry_run)
    except StartFailed as failed:
        if isinstance(failed.cause, ConfigError) and not rig.devices:
            raise failed.cause from None  # bad input before any device: exit 2
        started = False
    finally:
        kept.close()
    devices = rig.device_list()
    problems = [d["problem"] if d["problem"].lower().startswith(d["role"]) else
                f"{d['role']}: {d['problem']}" for d in devices if d["problem"]]
    report = rig.safe_off
    if report is not None:
        problems += [e for e in report.errors
                     if not any(e.startswith(f"{d['role']}: ") for d in devices)
                     and "never opened" not in e]
    for line in problems:
        print(f"navctl: {line}", file=sys.stderr)
    ok = started and all(d["off_confirmed"] is True for d in devices
                         if d["role"] in ("laser", "aod"))
    print(_table(devices, camera), file=sys.stderr)
    if args.json:
        print_json({"devices": devices} | ({"camera": camera} if camera is not None else {})
                   | {"ok": ok})
    return EXIT_OK if ok else EXIT_FAILED


def dry_run(rig: Rig, seconds: float) -> dict[str, Any]:
    """Frames for ``seconds`` with the light at the threshold intensity (lit, not driven);
    the rig's teardown switches it off."""
    assert rig.camera is not None and rig.illumination is not None
    config = rig.config
    period = config.loop.period_s
    rig.illumination.arm()
    rig.illumination.set_intensity_w_mm2(config.calibration.threshold_w_mm2)
    frames = FreshFrames(rig.camera, rig.clock, period, config.camera.timeout_s)
    tracker = Tracker(config.imaging_settings())
    dropped_before = rig.camera.dropped_frames
    grabbed = found = 0
    began = rig.clock()
    for _, _ in Schedule(rig.clock, rig.wait, period).ticks():
        if rig.clock() - began >= seconds:
            break
        frame = frames.grab()
        rig.illumination.check()
        if frame is None:
            continue
        grabbed += 1
        found += tracker.update(frame.image).found
    elapsed = max(rig.clock() - began, 1e-9)
    dropped = rig.camera.dropped_frames - dropped_before
    return {"frames": grabbed, "fps": (grabbed + dropped) / elapsed, "dropped": dropped,
            "stale": frames.stale, "found_fraction": found / grabbed if grabbed else 0.0,
            "seconds": elapsed, "intensity_w_mm2": config.calibration.threshold_w_mm2}


def _table(devices: list[dict[str, Any]], camera: dict[str, Any] | None) -> str:
    rows = []
    for d in devices:
        who = ", ".join(f"{k} {v}" for k, v in d["identity"].items()) or "-"
        where = f"{d['url']}" if d["url"] else "-"
        state = {True: "off, read back", False: "NOT OFF", None: "-"}[d["off_confirmed"]]
        if d["role"] == "camera":
            state = "opened" if not d["problem"] else "failed"
        rows.append((d["role"], "real" if d["real"] else "simulated", where, who,
                     d["problem"] or state))
    if camera is not None:
        rows.append(("dry run", f"{camera['frames']} frames", f"{camera['fps']:.1f} fps",
                     f"{camera['dropped']} dropped",
                     f"particle found in {100 * camera['found_fraction']:.0f} %"))
    widths = [max(len(str(r[i])) for r in rows) for i in range(5)]
    return "\n".join("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in rows)


def warm_up_all() -> dict[str, float]:
    """Seconds each group of kernels took to compile or load."""
    import numpy as np

    timings: dict[str, float] = {}
    start = time.perf_counter()
    from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate

    simulate([Condition("onoff", 63.0, 30.0)], EnsembleSettings(runs=1, max_duration_s=1.0),
             seed=0)
    simulate([Condition("onoff", 63.0, 30.0)],  # the kernel of runs of several particles
             EnsembleSettings(runs=1, max_duration_s=1.0, particles=2), seed=0)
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


def warmup(args: argparse.Namespace) -> int:
    timings = warm_up_all()
    print("kernels ready: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    return EXIT_OK
