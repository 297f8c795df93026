"""``navctl analyze PATH``: the particle in every frame of an image, TIFF, folder or video."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from typing import Any

from pydantic import ValidationError

from navctl.controller import signals
from navctl.controller.commands.settings import IMAGING, keyed
from navctl.controller.config import describe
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
    for index, (detection, row) in enumerate(detections(args, say=True)):
        if args.json:
            print_json(row)
            continue
        if index == 0:
            print(f"{'frame':>6} {'status':>10} {'x_px':>9} {'y_px':>9} {'|p| px':>7} "
                  f"{'phi deg':>8}")
        print(_line(index, detection))
    return EXIT_OK


def detections(args: argparse.Namespace, say: bool = False
               ) -> Iterator[tuple[Detection, dict[str, Any]]]:
    """Each frame's detection and its ``--json`` row (``say``: name on stderr what the file's
    metadata told)."""
    settings = settings_from(args)
    tracker = Tracker(settings) if args.track else None
    info = recording_info(args.path)
    said = []
    if info.times_s or info.interval_s:
        said.append("frame times from the OME metadata ("
                    f"{'plane DeltaT' if info.times_s else 'TimeIncrement'})")
    if info.pixel_size_um:
        said.append(f"pixel size {info.pixel_size_um:g} µm in the OME metadata")
    if said and say:  # say what the file told, once
        print(f"navctl: {'; '.join(said)}", file=sys.stderr)
    for index, frame in enumerate(iter_frames(args.path)):
        signals.check()  # a safe point: a long video stops at once on Ctrl-C
        detection = tracker.update(frame) if tracker else analyze(frame, settings)
        row = {"frame": index} | detection.as_dict()
        if info.times_s is not None and index < len(info.times_s):
            row["t_s"] = info.times_s[index] - info.times_s[0]
        elif info.interval_s is not None:
            row["t_s"] = index * info.interval_s
        yield detection, row


def _line(index: int, d: Detection) -> str:
    def num(value: float, digits: int) -> str:
        return f"{value:.{digits}f}" if math.isfinite(value) else "-"

    return (f"{index:6d} {d.status.value:>10} {num(d.x_px, 2):>9} {num(d.y_px, 2):>9} "
            f"{num(d.p_len_px, 2):>7} {num(d.phi_deg, 1):>8}")
