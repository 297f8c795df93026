"""A recorded run, tick by tick, for the offline live view (``navctl view RUN_DIR``).

Each tick's frame is put back on a canvas of the recorded frame size (an ROI crop at its
recorded origin, the rest filled with the crop's border), as replay does; the step is the
recorded one. Nothing here touches a device.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from numpy.typing import NDArray

from navctl.controller.live.recording import read_json_object, read_steps
from navctl.controller.offline.replay import canvas_of, is_run_dir, read_crop
from navctl.hardware.errors import InputFileError


class RecordedRun:
    """The steps, frames and summary of a run directory."""

    def __init__(self, run_dir: Path) -> None:
        if not is_run_dir(run_dir):
            raise InputFileError(f"{run_dir}: not a navctl run directory (run.json and "
                                 "steps.jsonl)")
        self.path = run_dir
        self.header = read_json_object(run_dir / "run.json")
        self.steps = read_steps(run_dir)
        if not self.steps:
            raise InputFileError(f"{run_dir}: the run has no readable steps")
        start = self.header.get("start") if isinstance(self.header.get("start"), dict) else {}
        self.start: dict[str, Any] = start or {}
        shape = self.start.get("frame_shape")
        self.shape = tuple(int(n) for n in shape) if shape else None
        summary = run_dir / "summary.json"
        self.summary = read_json_object(summary) if summary.is_file() else None
        config = self.header.get("config", {})
        self.strategy = str(config.get("strategy", {}).get("name", "?"))
        self.alpha0_deg = config.get("strategy", {}).get("alpha0_deg")
        self.pixel_size_um = float(self.header.get("pixel_size_um", 1.0))
        self.diameter_um = float(config.get("target", {}).get("diameter_um", 4.2))

    def __len__(self) -> int:
        return len(self.steps)

    def frame(self, k: int) -> NDArray[Any] | None:
        """The frame of step ``k`` on a canvas of the recorded size, or None (not recorded,
        damaged)."""
        step = self.steps[k]
        try:
            crop = read_crop(self.path, step)
            if self.shape is None:
                return crop
            return canvas_of(crop, self.shape, int(step.get("frame_x0_px", 0)),
                             int(step.get("frame_y0_px", 0)))
        except (FileNotFoundError, InputFileError, ValueError):  # ValueError: does not fit
            return None

    def info(self) -> dict[str, Any]:
        return {"strategy": self.strategy, "pixel_size_um": self.pixel_size_um,
                "alpha0_deg": self.alpha0_deg if self.strategy not in ("off", "always-on")
                else None, "r0_um": self.start.get("r0_um"),
                "waypoints_um": self.start.get("waypoints_um") or (
                    [self.start["target_um"]] if self.start.get("target_um") else []),
                "target_diameter_um": self.diameter_um, "recorded": str(self.path.name),
                "ticks": len(self.steps)}

    def trajectory_px(self, upto: int) -> list[tuple[float, float]]:
        return [(s["x_px"], s["y_px"]) for s in self.steps[:upto + 1]
                if s.get("status") == "found" and isinstance(s.get("x_px"), float | int)]

    def series(self, upto: int) -> list[tuple[float, Any, float, float]]:
        return [(s["t_s"], s.get("distance_um"), s["v_um_s"], s["intensity_w_mm2"])
                for s in self.steps[max(0, upto - 600):upto + 1]]
