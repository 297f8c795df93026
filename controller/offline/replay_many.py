"""Replay of a many-particle run (``navctl run --particles N``, a campaign's session): every
recorded full frame re-detected and linked again, every particle's decision redone.

The loop's own parts do it again: a :class:`~navctl.imaging.multitracker.MultiTracker` with
the loop's settings over the recorded frames in order (a tick without a fresh frame skips, as
the loop's did), each particle's :class:`~navctl.controller.live.loop.Decider` from its leg's
recorded start and target, then the proximity rule
(:func:`~navctl.controller.live.many.proximity.blank_converging`). A replayed track is matched
to a recorded id once, at the first frame both see it, by position (within ``MATCH_PX``): the
tracker of the replay starts at the first tick, the loop's a few frames earlier, so their ids
may be numbered differently but follow the same particles. A leg's end by time (its time
limit, or lost: not seen for ``lost_timeout_s``) is the recording's, taken as recorded; with
unchanged settings every other decision matches.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from navctl.controller import signals
from navctl.controller.live.frames import FrameFiles, FrameRef
from navctl.controller.live.loop import Decider
from navctl.controller.live.many.proximity import blank_converging
from navctl.controller.live.recording import read_steps
from navctl.controller.offline.replay_result import (
    Mismatch,
    RecordedRun,
    ReplayResult,
    describe,
    phi_deg,
)
from navctl.hardware.errors import InputFileError
from navctl.imaging import Detection, ImagingSettings
from navctl.imaging.multitracker import MultiTracker

#: How close (px) a replayed track must be to a recorded particle to be matched to its id.
MATCH_PX = 2.0
#: Notes of the loop that end a leg by time, not by what was seen (replayed as recorded).
TIMED = ("lost", "timeout", "no leg")


def replay_many(run_dir: Path, recorded: RecordedRun, imaging: ImagingSettings | None
                ) -> tuple[ReplayResult, list[dict[str, Any]]]:
    """Replay the many-particle run in ``run_dir`` (its run.json, ``recorded``): the result
    (decisions compared) and one row per particle per replayed tick."""
    config, pixel = recorded.config, recorded.pixel_size_um
    settings = imaging or recorded.imaging
    strategy, params = recorded.strategy, recorded.params
    loop = config.loop
    tracker = MultiTracker(settings, keep_frames=max(
        1, math.ceil(loop.lost_timeout_s / loop.period_s) + 1))
    result = ReplayResult(compared=0, target_diameter_um=config.target.diameter_um, settings={
        "source": str(run_dir), "imaging": settings.model_dump(mode="json"),
        "imaging_changed": imaging is not None, "pixel_size_um": pixel,
        "period_s": loop.period_s, "particles": config.many.particles})
    steps = read_steps(run_dir, result.bad_step_lines)
    if not steps and not result.bad_step_lines:  # stopped before its first tick (waiting)
        raise InputFileError(f"{run_dir}: the run never started (no tick was recorded)")
    if not steps:
        raise InputFileError(f"{run_dir}: the run has no readable steps "
                             f"({len(result.bad_step_lines)} damaged line(s) in steps.jsonl)")
    recorded_of: dict[int, int] = {}  # replayed track id -> recorded particle id
    deciders: dict[tuple[int, int], Decider] = {}
    last: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # recorded id -> (r µm, p), last seen
    rows: list[dict[str, Any]] = []
    frames = FrameFiles(run_dir)
    prev: dict[int, np.ndarray] = {}
    for step in steps:
        signals.check()
        if step.frame_index is None:
            tracker.skip()
            continue
        try:
            image = frames.read(step.tick, FrameRef(*step.frame_ref) if step.frame_ref else None)
        except FileNotFoundError:
            result.missing_frames += 1
            tracker.skip()
            continue
        except InputFileError:
            result.damaged_frames += 1
            tracker.skip()
            continue
        tracked = tracker.update(image, step.frame_origin_px or (0, 0))
        result.frames += 1
        _match(recorded_of, tracked, step.particles)
        seen: dict[int, Detection] = {recorded_of[t.id]: t.detection for t in tracked
                                      if t.id in recorded_of}
        ids, positions, headings, speeds = [], [], [], []
        for particle in step.particles:
            d = seen.get(particle.id)
            if d is not None and d.found:
                result.found += 1
                r = np.array([d.x_px, d.y_px]) * pixel
                last[particle.id] = (r, np.array([d.px_px, d.py_px]) / loop.in_plane_p_px)
                if particle.id in prev:
                    result.path_um += float(np.hypot(*(r - prev[particle.id])))
                prev[particle.id] = r
            key = (particle.id, particle.leg)
            if particle.r0_um is not None and particle.target_um is not None:
                deciders.setdefault(key, Decider(
                    strategy, params, np.array(particle.r0_um), np.array(particle.target_um),
                    pixel, loop.in_plane_p_px, loop.orientation_min_fraction,
                    config.target.diameter_um))
            decider = deciders.get(key)
            timed = particle.note.split(" (")[0] in TIMED
            speed = 0.0 if timed or decider is None else decider.decide(d).speed_um_s
            r_p = last.get(particle.id, (np.zeros(2), np.zeros(2)))
            ids.append(particle.id)
            positions.append(r_p[0])
            headings.append(r_p[1])
            speeds.append(speed)
        replayed, _ = blank_converging(ids, positions, headings, speeds,
                                       config.many.min_separation_um)
        for particle, v in zip(step.particles, replayed, strict=True):
            d = seen.get(particle.id)
            result.compared = (result.compared or 0) + 1
            rows.append({"frame": step.tick, "t_s": step.t_s, "id": particle.id,
                         "found": bool(d is not None and d.found),
                         "x_px": d.x_px if d is not None else math.nan,
                         "y_px": d.y_px if d is not None else math.nan,
                         "v_recorded_um_s": particle.v_um_s, "v_replayed_um_s": float(v)})
            if float(v) != particle.v_um_s:
                result.mismatches.append(Mismatch(
                    step.tick, particle.v_um_s, float(v),
                    f"particle {particle.id}: " + describe(
                        particle.status, particle.x_px, particle.y_px,
                        phi_deg(particle.px_px, particle.py_px), particle.note),
                    f"particle {particle.id}: " + (describe(
                        d.status.value, d.x_px, d.y_px, phi_deg(d.px_px, d.py_px), "")
                        if d is not None else "not tracked")))
    frames.close()
    result.particles = len({particle.id for step in steps for particle in step.particles})
    return result, rows


def _match(recorded_of: dict[int, int], tracked: list[Any], particles: Any) -> None:
    """Match replayed tracks to recorded ids, once each, by position (:data:`MATCH_PX`)."""
    taken = set(recorded_of.values())
    for p in particles:
        if p.id in taken or not p.found:
            continue
        best, best_d = None, MATCH_PX
        for t in tracked:
            d = t.detection
            if t.id in recorded_of or not d.found:
                continue
            gap = math.hypot(d.x_px - p.x_px, d.y_px - p.y_px)
            if gap <= best_d:
                best, best_d = t.id, gap
        if best is not None:
            recorded_of[best] = p.id
            taken.add(p.id)
