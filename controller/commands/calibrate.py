"""``navctl calibrate propulsion``, ``navctl calibrate orientation`` and ``navctl calibrate
aod``."""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from navctl.controller import logs, signals
from navctl.controller.calibration_files import is_calibration_file
from navctl.controller.commands.run import Live, StatusLine
from navctl.controller.commands.settings import resolve
from navctl.controller.config import RigConfig
from navctl.controller.live.calibration import (
    MIN_STEPS,
    PROCEDURE,
    GridPoint,
    StepPublisher,
    aod_grid,
    measure_aod_grid,
    measure_levels,
)
from navctl.controller.live.events import Hub, RunInfo
from navctl.controller.live.loop import RunState
from navctl.controller.live.recording import Recorder, prepare_root
from navctl.controller.live.rig import Rig, StartFailed, open_rig
from navctl.controller.offline.calibrate import (
    MIN_LEVELS,
    fit_aod_map,
    fit_levels,
    orientation_from_frames,
    orientation_from_run,
    write_aod,
    write_orientation,
    write_propulsion,
)
from navctl.controller.offline.replay import is_run_dir
from navctl.controller.output import EXIT_OK, UsageError, check_output_file, print_json
from navctl.controller.progress import Progress
from navctl.controller.signals import RunAborted, SignalGuard
from navctl.hardware.aod import FREQUENCY_RANGE_MHZ
from navctl.hardware.errors import InputFileError
from navctl.hardware.files import iter_frames, video_fps
from navctl.hardware.illumination import SafeOffReport
from navctl.hardware.protocols import Camera
from navctl.imaging import Tracker
from navctl.sim_camera.spots import SimAOD, SpotCamera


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
    if args.view is not None:  # someone watches: real time
        config = config.model_copy(update={"realtime": True})
    record = Path(args.record) if args.record else None
    if record is not None:
        prepare_root(record)
    live = Live(args.view, pick_target=False) if args.view is not None else None
    hub = Hub([StatusLine(), *([live.server] if live is not None else [])])
    rig = open_rig(config, getattr(args, "guard", None))
    recorder: Recorder | None = None
    run_log: logging.Handler | None = None
    kept = logs.keep_records()
    publisher: StepPublisher | None = None
    outcome = "done"
    try:
        with rig:
            assert rig.camera is not None and rig.illumination is not None
            if record is not None:  # a run directory like a run's: run.json, steps, frames
                recorder = Recorder(record, "calibrate-propulsion", {
                    "procedure": PROCEDURE, "config": config.model_dump(mode="json"),
                    "imaging": config.imaging_settings().model_dump(mode="json"),
                    "calibration": config.calibration.model_dump(mode="json"),
                    "pixel_size_um": rig.pixel_size_um, "period_s": config.loop.period_s,
                    "intensities_w_mm2": list(intensities), "dwell_s": args.dwell,
                    "devices": rig.device_list()}, config.recording.frames,
                    config.recording.roi_size_px)
                run_log = logs.run_log(recorder.path / "navctl.log",
                                       getattr(args, "console", None), kept)
                hub.subscribers.insert(0, recorder)
            publisher = StepPublisher(hub, rig.illumination, rig.pixel_size_um, rig.clock,
                                      config.loop.in_plane_p_px, rig.device_list())
            rig.illumination.arm()
            levels = measure_levels(
                rig.camera, rig.illumination, Tracker(config.imaging_settings()), intensities,
                args.dwell, config.loop.period_s, rig.pixel_size_um,
                config.loop.in_plane_p_px, rig.clock, rig.wait,
                progress=Progress("calibrate: levels"), timeout_s=config.camera.timeout_s,
                publish=publisher, poll=live.stop_poll if live is not None else None)
    except StartFailed as failed:  # every device opened was switched off and released
        outcome = "fault"
        raise failed.cause from None
    except RunAborted:
        outcome = "aborted"
        raise
    finally:
        ended = {"outcome": outcome, "procedure": PROCEDURE,
                 "safe_off": rig.safe_off.as_dict() if rig.safe_off else None,
                 "devices": rig.device_list()}
        info = publisher.info if publisher is not None and publisher.info is not None else \
            RunInfo(devices=tuple(rig.device_list()))
        with contextlib.suppress(Exception):
            hub.state(RunState.SAFE.value, info)
        hub.end(ended)
        if run_log is not None:
            logs.close_run_log(run_log, getattr(args, "console", None))
        kept.close()
        if live is not None:
            live.close()
    report = rig.safe_off
    assert report is not None
    for lv in levels:  # the operator hears of a level that went wrong, whatever comes next
        if lv.note():
            print(f"navctl: warning: level {lv.intensity_w_mm2:g} W/mm²: {lv.note()}"
                  f"{'' if lv.usable else ' (not used in the fit)'}", file=sys.stderr)
    fit = fit_levels(levels)  # CalibrationError (exit 1) with too few usable levels
    out = write_propulsion(fit, out, rig="simulated" if config.all_simulated_devices else
                           "rig", dwell_s=args.dwell)
    summary: dict[str, Any] = {
        "threshold_w_mm2": fit.threshold_w_mm2, "threshold_se_w_mm2": fit.threshold_se_w_mm2,
        "slope_um_s_per_w_mm2": fit.slope_um_s_per_w_mm2,
        "slope_se_um_s_per_w_mm2": fit.slope_se_um_s_per_w_mm2,
        "max_intensity_w_mm2": fit.max_intensity_w_mm2, "file": str(out),
        "rests_on": {"levels": sum(lv.usable for lv in levels), "of_levels": len(levels),
                     "steps": sum(lv.steps for lv in levels if lv.usable),
                     "at_least": {"levels": MIN_LEVELS, "steps_a_level": MIN_STEPS}},
        "record_dir": str(recorder.path) if recorder is not None else None,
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
        rests = summary["rests_on"]
        print(f"threshold {fit.threshold_w_mm2:.4f} ± {fit.threshold_se_w_mm2:.4f} W/mm², "
              f"slope {fit.slope_um_s_per_w_mm2:.4f} ± {fit.slope_se_um_s_per_w_mm2:.4f} "
              f"µm/s per W/mm² (± SE; from {rests['levels']} of {rests['of_levels']} levels, "
              f"{rests['steps']} steps); written to {out}")
        for lv in levels:
            print(f"  I {lv.intensity_w_mm2:.3f} W/mm²: v {lv.speed_um_s:.4f} ± "
                  f"{lv.speed_se_um_s:.4f} µm/s (± SE; {lv.found}/{lv.frames} frames"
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
    for warning in result["warnings"]:  # what the calibration could not say, and why
        print(f"navctl: warning: {warning}", file=sys.stderr)
    out = write_orientation(result, Path(args.out), rig="unknown", source=str(path))
    summary: dict[str, Any] = {
        "in_plane_p_px": result["in_plane_p_px"],
        "speed_vs_p": {k: result["speed_vs_p"][k] for k in ("slope_um_s", "intercept_um_s")},
        "angle_median_abs_deg": result["angle_median_abs_deg"],
        "rests_on": result["rests_on"], "warnings": result["warnings"], "file": str(out)}
    if args.json:
        print_json(summary)
    else:
        rests = result["rests_on"]
        print(f"in-plane |p| {result['in_plane_p_px']:.3f} px (loop.in_plane_p_px), from "
              f"{rests['found_frames']} frames with the particle; written to {out}")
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


def aod(args: argparse.Namespace) -> int:
    """``navctl calibrate aod``: the beam spot imaged at a grid of frequencies, the affine
    frequency -> px map fitted, ``aod-calibration.json`` written."""
    config = resolve(args)
    out = Path(args.out)  # checked before any device is opened
    check_output_file(out, "--out", is_calibration_file, "navctl calibration file",
                      args.force)
    ranges = [_frequency_range(args.fx, "--fx"), _frequency_range(args.fy, "--fy")]
    power_w = args.power_w
    if power_w > config.laser.max_power_w:
        raise UsageError(f"--power-w {power_w:g}: more than laser.max_power_w "
                         f"({config.laser.max_power_w:g} W)")
    intensity = config.optics.intensity_w_mm2(power_w)  # what the Illumination sets it by
    if intensity > config.calibration.max_intensity_w_mm2:
        raise UsageError(f"--power-w {power_w:g}: gives {intensity:.3f} W/mm² over the field, "
                         f"more than calibration.max_intensity_w_mm2 "
                         f"({config.calibration.max_intensity_w_mm2:g}); a lower power will do")
    grid = aod_grid(ranges[0], ranges[1], args.grid)
    points, report = run_aod_calibration(config, grid, power_w, args.settle,
                                         getattr(args, "guard", None))
    missed = [p for p in points if not p.found]
    if missed:
        print(f"navctl: warning: no spot found at {len(missed)} of {len(points)} grid points "
              f"(first at f_x {missed[0].f_x_mhz:g}, f_y {missed[0].f_y_mhz:g} MHz); they are "
              "not used", file=sys.stderr)
    fit = fit_aod_map(points)  # CalibrationError (exit 1) with too few
    rig = "simulated" if config.all_simulated_devices else "rig"
    grid_info = {"f_x_mhz": list(ranges[0]), "f_y_mhz": list(ranges[1]), "points_per_axis":
                 args.grid, "settle_s": args.settle}
    out = write_aod(fit, out, rig, power_w, grid_info)
    cal = fit.calibration
    summary: dict[str, Any] = {
        "x_px": list(cal.x_px), "y_px": list(cal.y_px), "residual_px": cal.residual_px,
        "file": str(out), "rig": rig, "power_w": power_w,
        "rests_on": {"points": sum(fit.used), "of_points": len(points),
                     "found": len(points) - len(missed)},
        "safe_off": report.as_dict()}
    if args.json:
        print_json(summary)
    else:
        (a0, a1, a2), (b0, b1, b2) = cal.x_px, cal.y_px
        print(f"x = {a0:.2f} + {a1:.4f} f_x + {a2:.4f} f_y px, y = {b0:.2f} + {b1:.4f} f_x + "
              f"{b2:.4f} f_y px (f in MHz; channel 1 x, channel 2 y); residual "
              f"{cal.residual_px:.3f} px rms from {sum(fit.used)} of {len(points)} points; "
              f"written to {out}")
        print("laser and AOD off, read back" if report.confirmed else
              f"NOT CONFIRMED OFF: {'; '.join(report.errors)}")
    return EXIT_OK


def run_aod_calibration(config: RigConfig, grid: list[tuple[float, float]], power_w: float,
                        settle_s: float, guard: SignalGuard | None = None,
                        sim_aod: SimAOD | None = None,
                        prepare: Callable[[Rig], None] | None = None
                        ) -> tuple[list[GridPoint], SafeOffReport]:
    """The grid measured on the rig of ``config`` (the rig's one teardown switches the light
    off, whatever happens); the points and what the teardown read back. On the simulated rig
    the camera shows the beam spot where ``sim_aod`` (default :class:`SimAOD`) puts it.
    ``prepare`` sees the open rig first (tests: faults, signals)."""
    rig = open_rig(config, guard)
    try:
        with rig:
            assert rig.camera is not None and rig.illumination is not None
            assert rig.aod is not None
            if prepare is not None:
                prepare(rig)
            camera: Camera = rig.camera
            if rig.sim is not None and config.all_simulated_devices:
                camera = SpotCamera(rig.camera, rig.sim.laser, rig.sim.aod, sim_aod)
            points = measure_aod_grid(
                camera, rig.illumination, rig.aod, grid, config.optics.intensity_w_mm2(power_w),
                rig.clock, rig.wait, settle_s, config.camera.timeout_s,
                progress=Progress("calibrate aod: points"))
    except StartFailed as failed:  # every device opened was switched off and released
        raise failed.cause from None
    assert rig.safe_off is not None
    return points, rig.safe_off


def _frequency_range(values: list[float], flag: str) -> tuple[float, float]:
    lo, hi = FREQUENCY_RANGE_MHZ
    if len(values) != 2 or not values[0] < values[1]:
        raise UsageError(f"{flag} {' '.join(f'{v:g}' for v in values)}: give two frequencies, "
                         "the low and the high end of the grid in MHz")
    if values[0] < lo or values[1] > hi:
        raise UsageError(f"{flag} {values[0]:g} {values[1]:g}: outside the AOD's range "
                         f"[{lo:g}, {hi:g}] MHz")
    return float(values[0]), float(values[1])
