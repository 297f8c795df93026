"""What a replay reads of a run (:class:`RecordedRun`: its header, configuration, imaging,
pixel size and the strategy it decided with), what it found (:class:`ReplayResult`, each
:class:`Mismatch`) and how that is written (trajectory.csv, summary.json): shared by the
one-particle replay (:mod:`.replay`) and the many-particle one (:mod:`.replay_many`)."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navctl.controller.config import RigConfig
from navctl.controller.output import json_safe
from navctl.controller.policy_files import resolve_strategy
from navctl.hardware.errors import InputFileError
from navctl.imaging import ImagingSettings
from navctl.strategies import Strategy, StrategyParams
from navctl.strategies.policy import Policy


def not_a_header(run_dir: Path, exc: Exception) -> InputFileError:
    """The one-line error for a run.json that is not a navctl run's header."""
    return InputFileError(f"{run_dir / 'run.json'}: not a navctl run header "
                          f"({type(exc).__name__}: {str(exc).splitlines()[0]})")


@dataclass(frozen=True)
class RecordedRun:
    """A run directory's run.json, read for a replay: the header, the resolved
    configuration, the recorded imaging settings, the pixel size, and the strategy and its
    parameters the loop decided with."""

    header: dict[str, Any]
    config: RigConfig
    imaging: ImagingSettings
    pixel_size_um: float
    strategy: Strategy | Policy
    params: StrategyParams

    @classmethod
    def of(cls, run_dir: Path, header: dict[str, Any]) -> RecordedRun:
        """From ``header`` (run_dir's run.json, read); InputFileError naming what is wrong."""
        try:
            config = RigConfig.model_validate(header["config"])
            imaging = ImagingSettings.model_validate(header["imaging"])
            pixel = float(header["pixel_size_um"])
        except (KeyError, TypeError, ValueError) as exc:  # ValidationError is a ValueError
            raise not_a_header(run_dir, exc) from None
        strategy = resolve_strategy(config.strategy.name, header.get("policy"))
        params = StrategyParams(config.strategy.v_max_um_s,
                                math.radians(config.strategy.alpha0_deg),
                                config.target.diameter_um)
        return cls(header, config, imaging, pixel, strategy, params)


@dataclass
class Mismatch:
    tick: int
    recorded_v_um_s: float
    replayed_v_um_s: float
    recorded: str
    replayed: str

    def as_dict(self) -> dict[str, Any]:
        return self.__dict__.copy()


@dataclass
class ReplayResult:
    frames: int = 0
    found: int = 0
    path_um: float = 0.0
    deviation_um: float = math.nan
    time_to_target_s: float | None = None
    energy_j_mm2: float | None = None
    trajectory: Path | None = None
    compared: int | None = None
    mismatches: list[Mismatch] = field(default_factory=list)
    approximate: int = 0
    missing_frames: int = 0
    damaged_frames: int = 0
    bad_step_lines: list[int] = field(default_factory=list)
    damage: list[str] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)
    start_um: list[float] | None = None
    target_um: list[float] | None = None
    target_diameter_um: float | None = None
    procedure: str | None = None
    #: the run's labels: its [experiment] table and note
    notes: dict[str, str] = field(default_factory=dict)
    #: a many-particle run's particles (None: a one-particle run)
    particles: int | None = None

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "frames": self.frames, "found": self.found, "S_um": self.path_um,
            "D_um": self.deviation_um, "T_s": self.time_to_target_s,
            "E_J_mm2": self.energy_j_mm2,
            "trajectory": str(self.trajectory) if self.trajectory else None,
        }
        if self.procedure is not None:
            out["procedure"] = self.procedure
        if self.notes:
            out["notes"] = dict(self.notes)
        if self.compared is not None:
            out["decisions"] = {"compared": self.compared, "mismatched": len(self.mismatches),
                                "approximate": self.approximate,
                                "missing_frames": self.missing_frames,
                                "damaged_frames": self.damaged_frames,
                                "differences": [m.as_dict() for m in self.mismatches[:20]]}
            out["bad_step_lines"] = len(self.bad_step_lines)
        if self.damage:
            out["damage"] = list(self.damage)
        if self.settings:
            out["settings"] = self.settings
        if self.start_um is not None:
            out |= {"start_um": self.start_um, "target_um": self.target_um,
                    "target_diameter_um": self.target_diameter_um}
        return out


def write_trajectory(path: Path, rows: list[dict[str, Any]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fields: list[str] = ["frame", *(["id"] if rows and "id" in rows[0] else []), "t_s",
                         "found", "status", "x_px", "y_px", "x_um", "y_um", "px_px", "py_px",
                         "p_len_px", "phi_deg"]
    extra: list[str] = [k for k in ("v_recorded_um_s", "v_replayed_um_s", "intensity_w_mm2")
                        if rows and k in rows[0]]
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields + extra, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
                             for k, v in row.items()})
    return path



def write_summary(out_dir: Path, result: ReplayResult) -> None:
    """summary.json beside trajectory.csv, which it names relative to itself (no absolute
    path: the folder may be moved or shared)."""
    summary = result.summary() | {"trajectory": "trajectory.csv"}
    (out_dir / "summary.json").write_text(json.dumps(json_safe(summary), indent=2))



def phi_deg(px: Any, py: Any) -> float | None:
    if isinstance(px, float) and isinstance(py, float) and math.isfinite(px + py):
        return math.degrees(math.atan2(py, px))
    return None



def describe(status: Any, x: Any, y: Any, phi: float | None, note: Any) -> str:
    """How a tick looked: status, position (px), orientation (deg), the loop's note."""
    where = f" at ({x:.2f}, {y:.2f}) px" if isinstance(x, float) and isinstance(y, float) \
        and math.isfinite(x) and math.isfinite(y) else ""
    heading = f", phi {phi:.1f}°" if phi is not None else ""
    return f"{status}{where}{heading}{f' ({note})' if note else ''}"


