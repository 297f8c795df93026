"""A recorded run, tick by tick, for the offline live view (``navctl view RUN_DIR``).

Each tick's frame is put back on a canvas of the recorded frame size (an ROI crop at its
recorded origin, the rest filled with the crop's border), as replay does; the step is the
recorded one. Nothing here touches a device. A damaged run.json is one line naming the key
(exit 2); a damaged step is skipped, as replay skips it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from numpy.typing import NDArray

from navctl.controller.inputs import read_json_object
from navctl.controller.live.frames import FrameFiles, FrameRef
from navctl.controller.live.recording import read_steps
from navctl.controller.offline.replay import canvas_of, frame_shape, is_run_dir
from navctl.hardware.errors import InputFileError


class RecordedRun:
    """The steps, frames and summary of a run directory."""

    def __init__(self, run_dir: Path) -> None:
        if not is_run_dir(run_dir):
            raise InputFileError(f"{run_dir}: not a navctl run directory (run.json and "
                                 "steps.jsonl)")
        self.path = run_dir
        self.frames = FrameFiles(run_dir)  # kept open while the view serves the run
        where = run_dir / "run.json"
        self.header = read_json_object(where)
        self.steps = read_steps(run_dir)
        if not self.steps:
            raise InputFileError(f"{run_dir}: the run has no readable steps")
        start = _mapping(self.header.get("start"), where, "start")
        self.start: dict[str, Any] = dict(start)
        self.shape = frame_shape(self.start.get("frame_shape"), where)
        summary = run_dir / "summary.json"
        self.summary = read_json_object(summary) if summary.is_file() else None
        config = _mapping(self.header.get("config"), where, "config")
        strategy = _mapping(config.get("strategy"), where, "config.strategy")
        target = _mapping(config.get("target"), where, "config.target")
        self.strategy = str(strategy.get("name", "?"))
        self.alpha0_deg = _number(strategy.get("alpha0_deg", 63.0), where,
                                  "config.strategy.alpha0_deg")
        self.pixel_size_um = _number(self.header.get("pixel_size_um", 1.0), where,
                                     "pixel_size_um", positive=True)
        self.diameter_um = _number(target.get("diameter_um", 4.2), where,
                                   "config.target.diameter_um", positive=True)
        experiment = _mapping(self.header.get("experiment"), where, "experiment")
        note = self.header.get("note")
        self.notes = {str(k): str(v) for k, v in experiment.items()} | (
            {"note": note} if isinstance(note, str) and note else {})
        devices = self.header.get("devices")
        self.devices: list[dict[str, Any]] = [d for d in devices if isinstance(d, dict)] \
            if isinstance(devices, list) else []

    def __len__(self) -> int:
        return len(self.steps)

    def frame(self, k: int) -> NDArray[Any] | None:
        """The frame of step ``k`` on a canvas of the recorded size, or None (not recorded,
        damaged)."""
        step = self.steps[k]
        try:
            crop = self.frames.read(step.tick, FrameRef(*step.frame_ref) if step.frame_ref
                                    else None)
            if self.shape is None:
                return crop
            x0, y0 = step.frame_origin_px or (0, 0)
            return canvas_of(crop, self.shape, x0, y0)
        except (FileNotFoundError, InputFileError, ValueError):  # ValueError: does not fit
            return None

    def info(self) -> dict[str, Any]:
        waypoints = self.start.get("waypoints_um") or (
            [self.start["target_um"]] if self.start.get("target_um") else [])
        field = None
        if self.shape is not None:
            field = [(self.shape[1] - 1) * self.pixel_size_um,
                     (self.shape[0] - 1) * self.pixel_size_um]
        return {"strategy": self.strategy, "pixel_size_um": self.pixel_size_um,
                "alpha0_deg": self.alpha0_deg if self.strategy not in ("off", "always-on")
                else None, "r0_um": self.start.get("r0_um"),
                "waypoints_um": waypoints, "field_um": field,
                "target_diameter_um": self.diameter_um, "recorded": str(self.path.name),
                "ticks": len(self.steps), "notes": self.notes}

    def trajectory_px(self, upto: int) -> list[tuple[float, float]]:
        return [(s.particle.x_px, s.particle.y_px)  # type: ignore[misc]
                for s in self.steps[:upto + 1] if s.particle.found]

    def series(self, upto: int) -> list[tuple[float, Any, float, float]]:
        return [(s.t_s, s.particle.distance_um, s.particle.v_um_s, s.intensity_w_mm2)
                for s in self.steps[max(0, upto - 600):upto + 1]]


def _mapping(value: Any, where: Path, key: str) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise InputFileError(f"{where}: {key} must be an object, got {type(value).__name__}")
    return value


def _number(value: Any, where: Path, key: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
            value) or (positive and value <= 0):
        raise InputFileError(f"{where}: {key} must be a finite number"
                             f"{' > 0' if positive else ''}, got {value!r}")
    return float(value)

