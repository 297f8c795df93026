"""``navctl export RUN_DIR --to ome-tiff|ome-zarr OUT``: a run's frames in the format the lab's
tools open, from a run of any navctl (one TIFF a tick, or OME-TIFF files).

* ``ome-tiff``: OUT is a run directory like the ones navctl records today: run.json,
  steps.jsonl (each step naming its frame's file and plane), summary.json and navctl.log
  copied, the frames written as OME-TIFF files with the pixel size, each frame's time and each
  crop's offset (:mod:`navctl.controller.live.frames`).
* ``ome-zarr``: OUT is an OME-Zarr (NGFF 0.5) image, axes t, y, x, with the physical pixel size
  and the period as its scale; each frame's time, tick and crop offset (px) are in the image's
  attributes under ``navctl``, with the run's experiment metadata (NGFF has no per-plane
  position). Needs the ``ome-zarr`` library (``pip install 'navctl[zarr]'``).

Frames that were not recorded or are damaged are left out (and counted); the steps stay whole.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navctl.controller.inputs import read_json_object
from navctl.controller.live.frames import (
    FrameFiles,
    FrameLayout,
    FrameRef,
    OmeTiffFile,
    RunMetadata,
)
from navctl.controller.live.recording import dumps, read_steps
from navctl.hardware.errors import ConfigError, InputFileError

FORMATS = ("ome-tiff", "ome-zarr")
ZARR_HINT = "pip install 'navctl[zarr]' (ome-zarr)"


@dataclass
class Exported:
    path: Path
    frames: int
    missing: int
    damaged: int

    def summary(self) -> dict[str, Any]:
        return {"out": str(self.path), "frames": self.frames, "missing_frames": self.missing,
                "damaged_frames": self.damaged}


def export(run_dir: Path, to: str, out: Path) -> Exported:
    """Write the run's frames to ``out`` as ``to`` (see the module docstring)."""
    if to not in FORMATS:
        raise ConfigError(f"--to {to!r}: choose one of {', '.join(FORMATS)}")
    if out.exists():
        raise ConfigError(f"{out}: exists already; name a new folder")
    header = read_json_object(run_dir / "run.json")
    steps = read_steps(run_dir)
    if not steps:
        raise InputFileError(f"{run_dir}: the run has no readable steps")
    pixel = header.get("pixel_size_um")
    if isinstance(pixel, bool) or not isinstance(pixel, int | float) or not pixel > 0:
        raise InputFileError(f"{run_dir / 'run.json'}: pixel_size_um must be a number > 0, "
                             f"got {pixel!r}")
    experiment = header.get("experiment")
    experiment = experiment if isinstance(experiment, dict) else {}
    run = RunMetadata(run_dir.name, str(header.get("started_utc", "")), float(pixel),
                      {str(k): str(v) for k, v in experiment.items()},
                      str(header.get("note") or ""))
    if to == "ome-zarr":
        return _to_zarr(run_dir, steps, header, run, out)
    return _to_tiff(run_dir, steps, header, run, out)


def _frames(run_dir: Path, steps: list[Any], counts: dict[str, int]) -> Any:
    """(step, image) of every readable frame; ``counts`` gets the missing and the damaged."""
    files = FrameFiles(run_dir)
    counts |= {"missing": 0, "damaged": 0}
    try:
        for step in steps:
            if step.frame_index is None:
                continue
            try:
                image = files.read(step.tick, FrameRef(*step.frame_ref) if step.frame_ref
                                   else None)
            except FileNotFoundError:
                counts["missing"] += 1
                continue
            except InputFileError:
                counts["damaged"] += 1
                continue
            yield step, image
    finally:
        files.close()


def _to_tiff(run_dir: Path, steps: list[Any], header: dict[str, Any], run: RunMetadata,
             out: Path) -> Exported:
    out.mkdir(parents=True)
    for name in ("summary.json", "navctl.log"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, out / name)
    header = header | {"frames": {"format": "ome-tiff", "exported_from": run_dir.name}}
    (out / "run.json").write_text(json.dumps(header, indent=2))
    layout = FrameLayout()
    written: dict[int, Any] = {}
    current: OmeTiffFile | None = None
    t0: float | None = None
    counts: dict[str, int] = {}
    try:
        for step, image in _frames(run_dir, steps, counts):
            ref = layout.place(image.shape, image.dtype)
            if current is None or current.path.name != ref.file:
                if current is not None:
                    current.close()
                current = OmeTiffFile(out / ref.file, image.shape, image.dtype, run)
            t_grab = step.times.get("t_grab", step.t_s)
            t0 = t_grab if t0 is None else t0
            current.append(image, t_grab - t0, step.frame_origin_px or (0, 0))
            written[step.tick] = (ref.file, ref.plane)
    finally:
        if current is not None:
            current.close()
    with open(out / "steps.jsonl", "w") as fh:
        for step in steps:
            fh.write(dumps(step.with_origin(step.frame_origin_px,
                                            written.get(step.tick)).to_json()) + "\n")
    return Exported(out, len(written), counts.get("missing", 0), counts.get("damaged", 0))


def _to_zarr(run_dir: Path, steps: list[Any], header: dict[str, Any], run: RunMetadata,
             out: Path) -> Exported:
    try:
        import zarr
        from ome_zarr.writer import write_image
    except ImportError:
        raise ConfigError(f"--to ome-zarr needs the ome-zarr library: {ZARR_HINT}") from None
    images: list[Any] = []
    ticks: list[int] = []
    times: list[float] = []
    origins: list[list[int]] = []
    counts: dict[str, int] = {}
    for step, image in _frames(run_dir, steps, counts):
        if images and image.shape != images[0].shape:
            raise InputFileError(f"{run_dir}: frames of more than one size ({images[0].shape} "
                                 f"and {image.shape}): export them as ome-tiff")
        images.append(image)
        ticks.append(step.tick)
        times.append(step.times.get("t_grab", step.t_s))
        origins.append(list(step.frame_origin_px or (0, 0)))
    if not images:
        raise InputFileError(f"{run_dir}: no readable frames to export")
    period = float(header.get("period_s", 0.5) or 0.5)
    root = zarr.open_group(str(out), mode="w-")
    write_image(np.stack(images), root, axes="tyx", scale_factors=[],
                scale={"t": period, "y": run.pixel_size_um, "x": run.pixel_size_um},
                axes_units={"t": "second", "y": "micrometer", "x": "micrometer"},
                storage_options={"chunks": (min(len(images), 256), *images[0].shape)})
    root.attrs["navctl"] = {
        "run": run.name, "started_utc": run.started_utc, "ticks": ticks,
        "times_s": [t - times[0] for t in times], "frame_origins_px": origins,
        "experiment": dict(run.experiment), "note": run.note,
        "axes": "image axes: x = column, y = row (down), origin at the centre of pixel (0, 0)"}
    return Exported(out, len(images), counts.get("missing", 0), counts.get("damaged", 0))
