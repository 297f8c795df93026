"""Replay: re-detect every frame of a recording, rebuild the trajectory and its figures of merit,
and, for a navctl run directory, redo every decision and compare it with the recorded one.

Run directories: each recorded frame (an ROI crop, or the full frame) is put back on a canvas
of the original frame size, at its recorded origin, and given to a :class:`~navctl.imaging.Tracker`
in the order the loop saw them; the tracker's window lies inside the crop whenever the loop
analysed a window, so that detection is exactly the loop's. The decision is then made by the
same :class:`~navctl.controller.live.loop.Decider` the loop used, from the recorded start,
target, strategy and settings. With unchanged settings every decision matches; with other
imaging settings (``--threshold`` ...) the report lists the ticks whose decision changed, and
how. Ticks on which the loop analysed the whole frame while only a crop was recorded cannot be
reproduced exactly (the canvas around the crop is filled with its border's median); they are
counted as ``approximate``, and so are ticks whose window reaches beyond the crop (navctl's
config keeps recorded crops larger than the window, so that does not happen with its own
recordings).

Other recordings (TIFF, folder, video): the particle is tracked through the frames; pixel size
and frame interval come from the flags (or the config); D is measured against the line from the
first to the last detected position, as there is no target; T and E are not known.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navctl.controller import signals
from navctl.controller.inputs import read_json_object
from navctl.controller.live.frames import FrameFiles, FrameRef
from navctl.controller.live.loop import Decider
from navctl.controller.live.recording import read_steps
from navctl.controller.merit import from_trajectory
from navctl.controller.offline.replay_result import (
    Mismatch,
    RecordedRun,
    ReplayResult,
    describe,
    not_a_header,
    phi_deg,
    write_summary,
    write_trajectory,
)
from navctl.hardware.errors import InputFileError
from navctl.hardware.files import iter_frames, recording_info, video_fps
from navctl.imaging import Detection, ImagingSettings, Tracker


def is_run_dir(path: Path) -> bool:
    return path.is_dir() and (path / "run.json").is_file() and (path / "steps.jsonl").is_file()


def _row(frame: int, t_s: float, d: Detection, pixel_size_um: float) -> dict[str, Any]:
    return {"frame": frame, "t_s": t_s, "found": d.found, "status": d.status.value,
            "x_px": d.x_px, "y_px": d.y_px, "x_um": d.x_px * pixel_size_um,
            "y_um": d.y_px * pixel_size_um, "px_px": d.px_px, "py_px": d.py_px,
            "p_len_px": d.p_len_px, "phi_deg": d.phi_deg}


def _figures(points_um: list[NDArray[np.float64]], r0: NDArray[np.float64],
             r_t: NDArray[np.float64], dt_s: float) -> tuple[float, float]:
    """(S, D) of the detected positions, with the loop's definitions."""
    if len(points_um) < 2 or np.allclose(r0, r_t):
        return 0.0, math.nan
    merit = from_trajectory(np.array(points_um), r0, r_t, dt_s)
    return float(merit.path_um[0]), float(merit.deviation_um[0])


def replay_run(run_dir: Path, imaging: ImagingSettings | None, out_dir: Path) -> ReplayResult:
    """Replay a navctl run directory (see the module docstring)."""
    header = read_json_object(run_dir / "run.json")
    recorded = RecordedRun.of(run_dir, header)
    if header.get("many"):  # several particles steered: their own replay
        from navctl.controller.offline.replay_many import replay_many

        many, per_particle = replay_many(run_dir, recorded, imaging)
        many.trajectory = write_trajectory(out_dir / "trajectory.csv", per_particle)
        write_summary(out_dir, many)
        return many
    if "start" not in header:
        raise InputFileError(f"{run_dir}: the run never started (no start in run.json)")
    try:
        start = header["start"]
        shape = frame_shape(start["frame_shape"], run_dir / "run.json")
        if shape is None:
            raise ValueError("start.frame_shape is empty")
        r0, r_t = np.array(start["r0_um"], float), np.array(start["target_um"], float)
    except (KeyError, TypeError, ValueError) as exc:
        raise not_a_header(run_dir, exc) from None
    config, pixel = recorded.config, recorded.pixel_size_um
    settings = imaging or recorded.imaging
    strategy, params = recorded.strategy, recorded.params
    legs = start.get("legs") or [{"r0_um": list(r0), "target_um": list(r_t)}]

    def decider_of(leg: int) -> Decider:
        """The loop's Decider for each leg of the path (one leg without waypoints)."""
        spec = legs[min(leg, len(legs) - 1)]
        return Decider(strategy, params, np.array(spec["r0_um"], float),
                       np.array(spec["target_um"], float), pixel, config.loop.in_plane_p_px,
                       config.loop.orientation_min_fraction, config.target.diameter_um)

    deciders: dict[int, Decider] = {}
    #: a recording of a procedure (navctl calibrate propulsion): its light was set by the
    #: procedure, level by level, not decided by a strategy from the detections
    procedure = header.get("procedure") if isinstance(header.get("procedure"), str) else None
    tracker = Tracker(settings)
    if start.get("tracker_px") is not None:  # where the loop's tracker was when ticks began
        tracker.follow(*start["tracker_px"])
    experiment = header.get("experiment")
    notes: dict[str, Any] = dict(experiment) if isinstance(experiment, dict) else {}
    if isinstance(header.get("note"), str) and header["note"]:
        notes = notes | {"note": header["note"]}
    result = ReplayResult(compared=0, start_um=list(r0), target_um=list(r_t), procedure=procedure,
                          notes={str(k): str(v) for k, v in notes.items()},
                          target_diameter_um=config.target.diameter_um, settings={
        "source": str(run_dir), "imaging": settings.model_dump(mode="json"),
        "imaging_changed": imaging is not None, "pixel_size_um": pixel,
        "period_s": config.loop.period_s})
    rows: list[dict[str, Any]] = []
    points: list[NDArray[np.float64]] = []
    steps = read_steps(run_dir, result.bad_step_lines)
    if not steps:
        raise InputFileError(f"{run_dir}: the run has no readable steps "
                             f"({len(result.bad_step_lines)} damaged line(s) in steps.jsonl)")
    prev_t: float | None = None
    prev_intensity = energy = 0.0
    frames = FrameFiles(run_dir)
    for step in steps:
        signals.check()  # a safe point: a long replay stops at once on Ctrl-C
        t_s = step.t_s
        if prev_t is not None:
            energy += prev_intensity * (t_s - prev_t)
        prev_t, prev_intensity = t_s, step.intensity_w_mm2
        if step.frame_index is None:
            continue  # no fresh frame that tick: nothing to redo
        try:
            crop = frames.read(step.tick, FrameRef(*step.frame_ref) if step.frame_ref else None)
        except FileNotFoundError:
            result.missing_frames += 1
            tracker.skip()  # the particle moved on meanwhile
            continue
        except InputFileError:
            result.damaged_frames += 1  # junk or cut short: like a missing frame
            tracker.skip()
            continue
        x0, y0 = step.frame_origin_px or (0, 0)
        try:
            canvas = canvas_of(crop, shape, x0, y0)
        except ValueError:  # a crop that does not fit the recorded frame: damaged
            result.damaged_frames += 1
            tracker.skip()
            continue
        particle = step.particle
        window = particle.window
        inside = window is not None and (x0 <= window[0] and y0 <= window[1]
                                         and window[2] <= x0 + crop.shape[1]
                                         and window[3] <= y0 + crop.shape[0])
        if crop.shape != shape and not inside and procedure is None:
            result.approximate += 1  # the loop looked at pixels that were not recorded
        detection = tracker.update(canvas)
        result.frames += 1
        if detection.found:
            result.found += 1
            points.append(np.array([detection.x_px, detection.y_px]) * pixel)
        if procedure is not None:  # a procedure set the light, not a strategy: nothing to redo
            rows.append(_row(step.tick, t_s, detection, pixel)
                        | {"intensity_w_mm2": step.intensity_w_mm2})
            continue
        decision = deciders.setdefault(particle.leg, decider_of(particle.leg)).decide(detection)
        result.compared = (result.compared or 0) + 1
        row = _row(step.tick, t_s, detection, pixel) | {
            "v_recorded_um_s": particle.v_um_s, "v_replayed_um_s": decision.speed_um_s,
            "intensity_w_mm2": step.intensity_w_mm2}
        rows.append(row)
        if decision.speed_um_s != particle.v_um_s:
            result.mismatches.append(Mismatch(
                step.tick, particle.v_um_s, decision.speed_um_s,
                describe(particle.status, particle.x_px, particle.y_px,
                         phi_deg(particle.px_px, particle.py_px), particle.note),
                describe(detection.status.value, detection.x_px, detection.y_px,
                         phi_deg(detection.px_px, detection.py_px), decision.note)))
    frames.close()
    result.path_um, result.deviation_um = _figures(points, r0, r_t, config.loop.period_s)
    result.energy_j_mm2 = energy
    summary_file = run_dir / "summary.json"
    if summary_file.is_file():
        try:
            ended = read_json_object(summary_file)
        except InputFileError as exc:
            result.damage.append(str(exc))  # the run's end is unknown; the rest stands
            ended = {}
        if ended.get("outcome") == "reached":
            result.time_to_target_s = ended.get("T_s")
    result.trajectory = write_trajectory(out_dir / "trajectory.csv", rows)
    write_summary(out_dir, result)
    return result


#: The largest frame a recording may say it had (pixels per side): a canvas is made of it.
MAX_FRAME_SIDE_PX = 16384


def frame_shape(value: Any, where: Path) -> tuple[int, int] | None:
    """A recorded ``frame_shape`` ([height, width]) checked, or None when it is empty;
    InputFileError naming the key otherwise (a canvas is made of it: no 9 GiB frames)."""
    if value is None or value == []:
        return None
    if not (isinstance(value, list) and len(value) == 2 and all(
            type(v) is int and 1 <= v <= MAX_FRAME_SIDE_PX for v in value)):
        raise InputFileError(f"{where}: start.frame_shape must be [height, width], each a "
                             f"whole number of pixels in 1..{MAX_FRAME_SIDE_PX}, got "
                             f"{str(value)[:80]}")
    return value[0], value[1]


def canvas_of(crop: NDArray[Any], shape: tuple[int, ...], x0: int, y0: int) -> NDArray[Any]:
    """A recorded crop put back at (x0, y0) on a frame of ``shape`` (the rest: the crop's
    border's median)."""
    if crop.shape == shape:
        return crop
    border = np.concatenate([crop[0], crop[-1], crop[:, 0], crop[:, -1]])
    canvas = np.full(shape, np.median(border), dtype=crop.dtype)
    canvas[y0:y0 + crop.shape[0], x0:x0 + crop.shape[1]] = crop
    return canvas


def frame_clock(path: Path, period_s: float | None
                ) -> tuple[float, tuple[float, ...] | None, str]:
    """(frame interval, each frame's time or None, where they came from): ``--period``, else
    the OME metadata's plane DeltaT or TimeIncrement, else a video's frame rate, else 0.5 s."""
    info = recording_info(path)
    if period_s:
        return period_s, None, "--period"
    if info.times_s is not None and len(info.times_s) >= 2:
        steps = np.diff(info.times_s)
        return float(np.median(steps)), info.times_s, "the OME metadata (plane DeltaT)"
    if info.interval_s is not None:
        return info.interval_s, None, "the OME metadata (TimeIncrement)"
    if (fps_period := _period_from(path)) is not None:
        return fps_period, None, "the video's frame rate"
    return 0.5, None, "the default (0.5 s)"


def replay_file(path: Path, imaging: ImagingSettings, pixel_size_um: float,
                period_s: float | None, out_dir: Path,
                pixel_size_from: str = "--pixel-size-um") -> ReplayResult:
    """Replay a foreign recording (image, TIFF, folder, video); see the module docstring."""
    dt, times, period_from = frame_clock(path, period_s)
    tracker = Tracker(imaging)
    rows: list[dict[str, Any]] = []
    points: list[NDArray[np.float64]] = []
    result = ReplayResult(settings={
        "source": str(path), "imaging": imaging.model_dump(mode="json"),
        "pixel_size_um": pixel_size_um, "pixel_size_from": pixel_size_from, "period_s": dt,
        "period_from": period_from})
    frames: Iterator[NDArray[Any]] = iter_frames(path, result.damage)
    for index, frame in enumerate(frames):
        detection = tracker.update(frame)
        result.frames += 1
        t_s = times[index] - times[0] if times is not None and index < len(times) \
            else index * dt
        rows.append(_row(index, t_s, detection, pixel_size_um))
        if detection.found:
            result.found += 1
            points.append(np.array([detection.x_px, detection.y_px]) * pixel_size_um)
    if len(points) >= 2 and not np.allclose(points[0], points[-1]):
        result.path_um, result.deviation_um = _figures(points, points[0], points[-1], dt)
    elif points:
        result.path_um, result.deviation_um = 0.0, 0.0
    result.trajectory = write_trajectory(out_dir / "trajectory.csv", rows)
    write_summary(out_dir, result)
    return result


def _period_from(path: Path) -> float | None:
    fps = video_fps(path)
    return 1.0 / fps if fps else None


