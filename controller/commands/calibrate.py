"""``navctl calibrate propulsion`` and ``navctl calibrate orientation``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from navctl.controller import signals
from navctl.controller.calibration_files import is_calibration_file
from navctl.controller.commands.settings import resolve
from navctl.controller.live.calibration import measure_levels
from navctl.controller.live.rig import StartFailed, open_rig
from navctl.controller.offline.calibrate import (
    fit_levels,
    orientation_from_frames,
    orientation_from_run,
    write_orientation,
    write_propulsion,
)
from navctl.controller.offline.replay import is_run_dir
from navctl.controller.output import EXIT_OK, check_output_file, print_json
from navctl.controller.progress import Progress
from navctl.hardware.errors import InputFileError
from navctl.hardware.files import iter_frames, video_fps
from navctl.imaging import Tracker


def propulsion(args: argparse.Namespace) -> int:
    intensities = args.intensities
    config = resolve(args)
    out = Path(args.out)  # checked before hours at the rig, not after them
    check_output_file(out, "--out", is_calibration_file, "navctl calibration file",
                      args.force)
    if config.simulated_camera and config.sim.start_px is None:  # the middle of the field:
        width, height = config.sim.width_px, config.sim.height_px  # room to move for hours
        config = config.model_copy(update={"sim": config.sim.model_copy(
            update={"start_px": (width / 2, height / 2)})})
    top = max(intensities)
    if top > config.calibration.max_intensity_w_mm2:  # let the rig's own limit decide
        config = config.model_copy(update={"calibration": config.calibration.model_copy(
            update={"max_intensity_w_mm2": top})})
    rig = open_rig(config, getattr(args, "guard", None))
    try:
        with rig:
            assert rig.camera is not None and rig.illumination is not None
            rig.illumination.arm()
            levels = measure_levels(
                rig.camera, rig.illumination, Tracker(config.imaging_settings()), intensities,
                args.dwell, config.loop.period_s, rig.pixel_size_um,
                config.loop.in_plane_p_px, rig.clock, rig.wait,
                progress=Progress("calibrate: levels"), timeout_s=config.camera.timeout_s)
    except StartFailed as failed:  # every device opened was switched off and released
        raise failed.cause from None
    report = rig.safe_off
    assert report is not None
    for lv in levels:  # the operator hears of a level that went wrong, whatever comes next
        if lv.note():
            print(f"navctl: warning: level {lv.intensity_w_mm2:g} W/mm²: {lv.note()}"
                  f"{'' if lv.usable else ' (not used in the fit)'}", file=sys.stderr)
    fit = fit_levels(levels)  # CalibrationError (exit 1) with too few usable levels
    out = write_propulsion(fit, out, rig="simulated" if config.all_simulated_devices else
                           "rig", dwell_s=args.dwell)
    summary = {
        "threshold_w_mm2": fit.threshold_w_mm2, "threshold_se_w_mm2": fit.threshold_se_w_mm2,
        "slope_um_s_per_w_mm2": fit.slope_um_s_per_w_mm2,
        "slope_se_um_s_per_w_mm2": fit.slope_se_um_s_per_w_mm2,
        "max_intensity_w_mm2": fit.max_intensity_w_mm2, "file": str(out),
        "levels": [{"intensity_w_mm2": lv.intensity_w_mm2, "speed_um_s": lv.speed_um_s,
                    "speed_se_um_s": lv.speed_se_um_s, "found": lv.found, "frames": lv.frames,
                    "planned_frames": lv.planned_frames, "usable": lv.usable,
                    "note": lv.note(), "return_s": lv.return_s}
                   for lv in levels],
        "safe_off": report.as_dict(),
    }
    if args.json:
        print_json(summary)
    else:
        print(f"threshold {fit.threshold_w_mm2:.4f} ± {fit.threshold_se_w_mm2:.4f} W/mm², "
              f"slope {fit.slope_um_s_per_w_mm2:.4f} ± {fit.slope_se_um_s_per_w_mm2:.4f} "
              f"µm/s per W/mm²; written to {out}")
        for lv in levels:
            print(f"  I {lv.intensity_w_mm2:.3f} W/mm²: v {lv.speed_um_s:.4f} ± "
                  f"{lv.speed_se_um_s:.4f} µm/s ({lv.found}/{lv.frames} frames"
                  f"{', ' + lv.note() if lv.note() else ''}"
                  f"{', NOT USED' if not lv.usable else ''})")
    return EXIT_OK


def orientation(args: argparse.Namespace) -> int:
    path = Path(args.path)
    check_output_file(Path(args.out), "--out", is_calibration_file, "navctl calibration file",
                      args.force)
    try:
        result = _orientation_of(path, args)
    except InputFileError:
        raise
    except ValueError as exc:  # too few frames, no orientation to calibrate...
        raise InputFileError(f"{path}: {exc}") from None
    out = write_orientation(result, Path(args.out), rig="unknown", source=str(path))
    summary: dict[str, Any] = {
        "in_plane_p_px": result["in_plane_p_px"],
        "speed_vs_p": {k: result["speed_vs_p"][k] for k in ("slope_um_s", "intercept_um_s")},
        "angle_median_abs_deg": result["angle_median_abs_deg"], "file": str(out)}
    if args.json:
        print_json(summary)
    else:
        print(f"in-plane |p| {result['in_plane_p_px']:.3f} px (loop.in_plane_p_px); written "
              f"to {out}")
        for kind, value in result["angle_median_abs_deg"].items():
            print(f"  {kind}: median |angle between p and the motion| "
                  f"{'-' if value is None else f'{value:.0f}°'}")
    return EXIT_OK


def _orientation_of(path: Path, args: argparse.Namespace) -> dict[str, Any]:
    """The orientation calibration of a run directory, or of a recording of a free particle."""
    if is_run_dir(path):
        return orientation_from_run(path)
    if not path.exists():
        raise InputFileError(f"{path}: no such file or folder")
    config = resolve(args)
    pixel = args.pixel_size_um or config.camera.pixel_size_um
    dt = args.period or (1.0 / fps if (fps := video_fps(path)) else config.loop.period_s)
    tracker = Tracker(config.imaging_settings())
    rows: list[tuple[float, ...]] = []
    for frame in iter_frames(path):
        signals.check()  # a safe point
        d = tracker.update(frame)
        rows.append((d.x_px * pixel, d.y_px * pixel, d.px_px, d.py_px) if d.found
                    else (math.nan,) * 4)
    x, y, px, py = (np.array(c, float) for c in zip(*rows, strict=True))
    return orientation_from_frames(x, y, px, py, dt)
