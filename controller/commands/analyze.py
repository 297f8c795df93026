"""``navctl analyze PATH``: the particle in every frame of an image, TIFF, folder or video;
with ``--particles all|N`` every particle, each with an id (:class:`MultiTracker`)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from numpy.typing import NDArray
from pydantic import ValidationError

from navctl.controller import signals
from navctl.controller.commands.settings import IMAGING, keyed
from navctl.controller.config import describe
from navctl.controller.live.frames import FrameFiles, FrameRef
from navctl.controller.live.recording import read_steps
from navctl.controller.offline.replay import is_run_dir
from navctl.controller.output import EXIT_OK, UsageError, print_json
from navctl.hardware.files import iter_frames, recording_info
from navctl.imaging import Detection, ImagingSettings, Tracker, analyze

#: ImagingSettings' field -> the flag that sets it (the flags' own table)
_FLAGS = {key.removeprefix("imaging."): flag for key, flag in keyed(IMAGING).items()}


def imaging_overrides(args: argparse.Namespace) -> dict[str, object]:
    """The imaging settings the flags --threshold, --fixed-threshold, --diameter-px set."""
    overrides: dict[str, object] = {}
    if args.threshold is not None:
        overrides["relative_threshold"] = args.threshold
    if args.fixed_threshold is not None:
        overrides |= {"threshold_mode": "fixed", "fixed_threshold": args.fixed_threshold}
    if args.diameter_px is not None:
        overrides["particle_diameter_px"] = args.diameter_px
    return overrides


def settings_from(args: argparse.Namespace, base: ImagingSettings | None = None,
                  command: str = "analyze") -> ImagingSettings:
    """``base`` (default: the defaults) with the command line's imaging flags applied."""
    base = base or ImagingSettings()
    try:
        return ImagingSettings.model_validate(base.model_dump() | imaging_overrides(args))
    except ValidationError as exc:
        raise UsageError(describe(exc, f"navctl {command}", _FLAGS)) from None


def main(args: argparse.Namespace) -> int:
    if getattr(args, "particles", None) is not None:
        return _main_many(args)
    for index, (detection, row) in enumerate(detections(args, say=True)):
        if args.json:
            print_json(row)
            continue
        if index == 0:
            print(f"{'frame':>6} {'status':>10} {'x_px':>9} {'y_px':>9} {'|p| px':>7} "
                  f"{'phi deg':>8}")
        print(_line(index, detection))
    return EXIT_OK


def _main_many(args: argparse.Namespace) -> int:
    for index, (detection, row) in enumerate(particle_rows(args, say=True)):
        if args.json:
            print_json(row)
            continue
        if index == 0:
            print(f"{'frame':>6} {'id':>5} {'status':>10} {'x_px':>9} {'y_px':>9} "
                  f"{'|p| px':>7} {'phi deg':>8}")
        print(_line(row["frame"], detection, row["id"]))
    return EXIT_OK


def rows(args: argparse.Namespace) -> Iterator[dict[str, Any]]:
    """The ``--json`` rows the command line prints: per frame, or with ``--particles`` per
    particle per frame (the Python API's :func:`navctl.analyze`)."""
    if getattr(args, "particles", None) is not None:
        return (row for _, row in particle_rows(args))
    return (row for _, row in detections(args))


def detections(args: argparse.Namespace, say: bool = False
               ) -> Iterator[tuple[Detection, dict[str, Any]]]:
    """Each frame's detection and its ``--json`` row (``say``: name on stderr what the file's
    metadata told). Positions are in the full frame: a recording of crops (a navctl run
    directory, its ``frames/`` folder, or an OME-TIFF whose planes give their offsets) has each
    crop's offset added, and the tracker follows the particle across the crops."""
    settings = settings_from(args)
    tracker = Tracker(settings) if args.track else None
    frames, said = _frames_of(Path(args.path))
    if said and say:  # say what the file told, once
        print(f"navctl: {'; '.join(said)}", file=sys.stderr)
    last: tuple[float, float] | None = None  # the tracked position, in the full frame
    for index, (frame, (x0, y0), t_s) in enumerate(frames):
        signals.check()  # a safe point: a long video stops at once on Ctrl-C
        if tracker is not None:
            if last is not None:
                tracker.follow(last[0] - x0, last[1] - y0)
            detection = tracker.update(frame)
        else:
            detection = analyze(frame, settings)
        if (x0 or y0) and detection.found:
            detection = replace(detection, x_px=detection.x_px + x0,
                                y_px=detection.y_px + y0)
        if detection.found:
            last = (detection.x_px, detection.y_px)
        row = {"frame": index} | detection.as_dict()
        if t_s is not None:
            row["t_s"] = t_s
        yield detection, row


def particle_rows(args: argparse.Namespace, say: bool = False
                  ) -> Iterator[tuple[Detection, dict[str, Any]]]:
    """Every particle of every frame, each with its id (``--particles``): the detection and
    its ``--json`` row (the per-frame row's keys plus ``id``), one per live track per frame
    in the order of the ids, positions in the full frame (crops placed by their offsets).

    ``--particles all``: every track, as the frames are read. ``--particles N``: the N tracks
    detected in the most frames (ties: the first seen, i.e. the smaller id), with their own
    ids; the input is read twice, first to rank the tracks (the tracking is deterministic, so
    the second reading gives the same ids), then to print them.
    """
    chosen: set[int] | None = None
    if args.particles != "all":
        seen: dict[int, int] = {}
        for _, row in _tracked(args, say):
            if row["status"] != "not_found":
                seen[row["id"]] = seen.get(row["id"], 0) + 1
        ranked = sorted(seen, key=lambda i: (-seen[i], i))
        chosen = set(ranked[:args.particles])
        say = False  # said once
    for detection, row in _tracked(args, say):
        if chosen is None or row["id"] in chosen:
            yield detection, row


def _tracked(args: argparse.Namespace, say: bool) -> Iterator[tuple[Detection, dict[str, Any]]]:
    from navctl.imaging.multitracker import MultiTracker  # scipy: only when it is needed

    tracker = MultiTracker(settings_from(args))
    frames, said = _frames_of(Path(args.path))
    if said and say:
        print(f"navctl: {'; '.join(said)}", file=sys.stderr)
    for index, (frame, origin, t_s) in enumerate(frames):
        signals.check()  # a safe point: a long video stops at once on Ctrl-C
        for item in tracker.update(frame, origin):
            row = {"frame": index, "id": item.id} | item.detection.as_dict()
            if t_s is not None:
                row["t_s"] = t_s
            yield item.detection, row


Frames = Iterator[tuple[NDArray[Any], tuple[int, int], float | None]]


def _frames_of(path: Path) -> tuple[Frames, list[str]]:
    """(image, crop offset, time) of every frame, and what the source said of itself."""
    run = path if is_run_dir(path) else path.parent if (
        path.name == "frames" and is_run_dir(path.parent)) else None
    if run is not None:
        return _run_frames(run), [f"{run.name}: a navctl run, crops placed by their offsets"]
    info = recording_info(path)
    said = []
    if info.times_s or info.interval_s:
        said.append("frame times from the OME metadata ("
                    f"{'plane DeltaT' if info.times_s else 'TimeIncrement'})")
    if info.pixel_size_um:
        said.append(f"pixel size {info.pixel_size_um:g} µm in the OME metadata")
    if info.origins_px and any(info.origins_px):
        said.append("crop offsets from the OME planes' PositionX/Y")

    def frames() -> Frames:
        for index, frame in enumerate(iter_frames(path)):
            origin = info.origins_px[index] if info.origins_px and index < len(
                info.origins_px) else (0, 0)
            t_s: float | None = None
            if info.times_s is not None and index < len(info.times_s):
                t_s = info.times_s[index] - info.times_s[0]
            elif info.interval_s is not None:
                t_s = index * info.interval_s
            yield frame, origin, t_s

    return frames(), said


def _run_frames(run_dir: Path) -> Frames:
    """The recorded frames of a run directory (either format), with their offsets."""
    files = FrameFiles(run_dir)
    try:
        for step in read_steps(run_dir):
            try:
                image = files.read(step.tick, FrameRef(*step.frame_ref) if step.frame_ref
                                   else None)
            except FileNotFoundError:
                continue  # not recorded (no fresh frame that tick), or lost
            yield image, step.frame_origin_px or (0, 0), step.t_s
    finally:
        files.close()


def _line(index: int, d: Detection, particle: int | None = None) -> str:
    def num(value: float, digits: int) -> str:
        return f"{value:.{digits}f}" if math.isfinite(value) else "-"

    ident = f" {particle:5d}" if particle is not None else ""
    return (f"{index:6d}{ident} {d.status.value:>10} {num(d.x_px, 2):>9} {num(d.y_px, 2):>9} "
            f"{num(d.p_len_px, 2):>7} {num(d.phi_deg, 1):>8}")
