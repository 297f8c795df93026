"""``navctl replay PATH`` (re-detect a recording, rebuild its trajectory and figures of
merit) and ``navctl export RUN_DIR --to ome-tiff|ome-zarr OUT`` (a run's frames in the lab's
formats)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from navctl.controller.commands.analyze import imaging_overrides, settings_from
from navctl.controller.config import load_config
from navctl.controller.inputs import read_json_object
from navctl.controller.live.recording import prepare_root
from navctl.controller.offline.replay import is_run_dir, replay_file, replay_run
from navctl.controller.offline.replay_result import ReplayResult
from navctl.controller.output import EXIT_OK, print_json
from navctl.hardware.errors import InputFileError
from navctl.hardware.files import recording_info
from navctl.imaging import ImagingSettings


def main(args: argparse.Namespace) -> int:
    result = replayed(args)
    if args.json:
        print_json(result.summary())
    else:
        print(_report(result))
    if result.damage and not is_run_dir(Path(args.path)):  # what was good is written
        raise InputFileError(result.damage[0])
    return EXIT_OK


def replayed(args: argparse.Namespace) -> ReplayResult:
    """The replay ``navctl replay`` asks for (its files written)."""
    path = Path(args.path)
    if not path.exists():
        raise InputFileError(f"{path}: no such file or folder")
    if is_run_dir(path):
        out = Path(args.out) if args.out else _fresh(path / "replay")
        prepare_root(out, "--out")
        changed = imaging_overrides(args)
        recorded = None
        if changed:
            try:
                recorded = ImagingSettings.model_validate(
                    read_json_object(path / "run.json").get("imaging"))
            except ValueError as exc:  # a ValidationError: the header is not navctl's
                raise InputFileError(f"{path / 'run.json'}: no imaging settings to change "
                                     f"({str(exc).splitlines()[0]})") from None
        result = replay_run(path, settings_from(args, recorded, "replay") if changed else None,
                            out)
    else:
        config = load_config(Path(args.config) if args.config else None)
        ome_pixel = recording_info(path).pixel_size_um
        pixel = args.pixel_size_um or ome_pixel or config.camera.pixel_size_um
        pixel_from = ("--pixel-size-um" if args.pixel_size_um else
                      "the OME metadata (PhysicalSizeX)" if ome_pixel else
                      "camera.pixel_size_um of the config")
        base = config.imaging_settings()
        if "particle_diameter_px" not in config.imaging.model_fields_set:  # follow the pixels
            base = base.model_copy(update={"particle_diameter_px":
                                           config.sim.diameter_um / pixel})
        out = Path(args.out) if args.out else _fresh(Path.cwd() / f"{path.stem}-replay")
        prepare_root(out, "--out")
        result = replay_file(path, settings_from(args, base, "replay"), pixel, args.period, out,
                             pixel_from)
    return result


def _fresh(out: Path) -> Path:
    """``out``, or ``out-2``, ``out-3``, ... when it already holds a replay: a default folder
    is never overwritten (``--out`` is, when given)."""
    candidate, n = out, 1
    while candidate.exists() and any(candidate.iterdir()):
        n += 1
        candidate = out.with_name(f"{out.name}-{n}")
    return candidate


def _report(result: ReplayResult) -> str:
    def num(v: float | None, unit: str, digits: int = 2) -> str:
        return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f} {unit}"

    figures = [f"frames {result.frames}, particle found in {result.found}",
               f"S {num(result.path_um, 'µm', 1)}, D {num(result.deviation_um, 'µm')}, "
               f"T {num(result.time_to_target_s, 's', 1)}, "
               f"E {num(result.energy_j_mm2, 'J/mm²', 1)}"]
    if result.particles is not None:  # several particles: legs' figures are the recording's
        figures = [f"frames {result.frames}, {result.particles} particles found "
                   f"{result.found} times", f"S {num(result.path_um, 'µm', 1)} (every "
                   "particle's path); each leg's T, D, E are in the run's summary.json"]
    lines = ([", ".join(f"{k}: {v}" for k, v in result.notes.items())] if result.notes
             else []) + figures + [f"wrote {result.trajectory} and summary.json beside it"]
    if result.compared is not None:
        lines.append(f"decisions: {result.compared} compared, {len(result.mismatches)} differ"
                     + (f", {result.approximate} approximate (whole-frame analysis, ROI crop "
                        "recorded)" if result.approximate else "")
                     + (f", {result.missing_frames} frames missing" if result.missing_frames
                        else "")
                     + (f", {result.damaged_frames} frames damaged" if result.damaged_frames
                        else "")
                     + (f", {len(result.bad_step_lines)} damaged lines in steps.jsonl skipped"
                        if result.bad_step_lines else ""))
        for m in result.mismatches[:10]:
            lines.append(f"  tick {m.tick}: recorded v {m.recorded_v_um_s:.4f} ({m.recorded}), "
                         f"replayed v {m.replayed_v_um_s:.4f} ({m.replayed})")
        if len(result.mismatches) > 10:
            lines.append(f"  ... and {len(result.mismatches) - 10} more (see --json)")
    return "\n".join(lines)


def export(args: argparse.Namespace) -> int:
    """``navctl export``: see :mod:`navctl.controller.offline.export`."""
    from navctl.controller.offline.export import export as run_export

    path = Path(args.path)
    if not is_run_dir(path):
        raise InputFileError(f"{path}: not a navctl run directory (run.json and steps.jsonl)")
    done = run_export(path, args.to, Path(args.out))
    if args.json:
        print_json(done.summary())
    else:
        print(f"wrote {done.frames} frames to {done.path}"
              + (f" ({done.missing} not recorded, {done.damaged} damaged: left out)"
                 if done.missing or done.damaged else ""))
    return EXIT_OK
