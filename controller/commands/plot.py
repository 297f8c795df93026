"""``navctl plot PATH [--out DIR] [--format png|pdf|svg] [--dpi N]``: figures of a run, a
replay's trajectory, a calibration file, or a ``navctl simulate --json`` sweep, in the chosen
format (default PNG at :data:`navctl.controller.output.DEFAULT_DPI` dots per inch)."""

from __future__ import annotations

import argparse
import csv
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navctl.controller.inputs import read_json_object
from navctl.controller.live.recording import prepare_root, read_steps
from navctl.controller.live.steps import ParticleStep
from navctl.controller.offline import plots
from navctl.controller.offline.replay import is_run_dir
from navctl.controller.output import DEFAULT_DPI, EXIT_OK
from navctl.controller.policy_files import uses_alpha0
from navctl.hardware.errors import InputFileError
from navctl.strategies.laws import angle


@dataclass(frozen=True)
class Output:
    """Where the figures go, in which format and at which resolution."""

    folder: Path
    fmt: str = "png"
    dpi: int = DEFAULT_DPI

    def path(self, name: str) -> Path:
        """The file of the figure ``name`` (no suffix): ``folder/name.fmt``."""
        return self.folder / f"{name}.{self.fmt}"


def main(args: argparse.Namespace) -> int:
    path = Path(args.path)
    if not path.exists():
        raise InputFileError(f"{path}: no such file or folder")
    draw: Callable[[Path, Output], list[Path]]
    if is_run_dir(path):
        draw, default = _plot_run, path / "plots"
    elif path.is_file() and path.suffix == ".csv":
        draw, default = _plot_trajectory_csv, path.parent
    elif path.is_file() and _calibration_kind(path):
        draw, default = _plot_calibration, path.parent
    elif path.is_file():
        draw, default = _plot_rows, path.with_name(f"{path.stem}-plots")
    else:
        raise InputFileError(f"{path}: navctl plots a run directory, a replay's "
                             "trajectory.csv, or the JSON lines of navctl simulate")
    out = Path(args.out) if args.out else default
    prepare_root(out, "--out")
    try:
        written = draw(path, Output(out, args.format, args.dpi))
    except InputFileError:
        raise
    except (KeyError, TypeError, ValueError) as exc:  # a file of the right kind, wrong inside
        raise InputFileError(f"{path}: cannot be plotted, a value is missing or of the wrong "
                             f"kind ({type(exc).__name__}: {exc})") from None
    for p in written:
        print(p)
    return EXIT_OK


def _plot_run(run_dir: Path, out: Output) -> list[Path]:
    header = read_json_object(run_dir / "run.json")
    bad: list[int] = []
    steps = read_steps(run_dir, bad)
    if not steps:
        raise InputFileError(f"{run_dir}: the run has no readable steps ({len(bad)} damaged "
                             "line(s) in steps.jsonl)")
    seen = [s.particle for s in steps if s.particle.x_um is not None
            and s.particle.y_um is not None]
    seen_t = [s.t_s for s in steps if s.particle.x_um is not None
              and s.particle.y_um is not None]
    start: dict[str, Any] = header["start"] if isinstance(header.get("start"), dict) else {}
    try:
        name = str(header["config"]["strategy"]["name"])
        alpha0 = float(header["config"]["strategy"]["alpha0_deg"])
        diameter = float(header["config"]["target"]["diameter_um"])
    except (KeyError, TypeError, ValueError):
        raise InputFileError(f"{run_dir / 'run.json'}: not a navctl run header") from None
    strategy = f"{name} {alpha0:g}°" if uses_alpha0(name) else name
    target = start.get("target_um")
    summary = _summary_of(run_dir / "summary.json")
    caption = (f"{strategy}; {summary.get('outcome', 'no summary (the run did not end)')}: "
               + _figures_text(summary))
    return [
        plots.trajectory([p.x_um for p in seen], [p.y_um for p in seen],  # type: ignore[misc]
                         out.path("trajectory"), t_s=seen_t,
                         start_um=start.get("r0_um"), target_um=target,
                         target_diameter_um=diameter, title=f"{strategy}: {run_dir.name}",
                         caption=caption, dpi=out.dpi),
        plots.decisions([s.t_s for s in steps],
                        [s.particle.distance_um if s.particle.distance_um is not None
                         else math.nan for s in steps],
                        [_angle_to_target(s.particle, target) for s in steps],
                        [s.intensity_w_mm2 > 0 for s in steps], out.path("decisions"),
                        alpha0_deg=alpha0 if uses_alpha0(name) else None,
                        title=f"{strategy}: {run_dir.name}", dpi=out.dpi),
    ]


def _summary_of(path: Path) -> dict[str, Any]:
    try:
        return read_json_object(path)
    except InputFileError:
        return {}


def _figures_text(summary: Mapping[str, Any]) -> str:
    def num(key: str, unit: str, digits: int) -> str:
        value = summary.get(key)
        return f"{value:.{digits}f} {unit}" if isinstance(value, float | int) else "-"

    return (f"T {num('T_s', 's', 0)}, D {num('D_um', 'µm', 2)}, E {num('E_J_mm2', 'J/mm²', 1)}, "
            f"S {num('S_um', 'µm', 1)}")


def _angle_to_target(particle: ParticleStep, target: Sequence[float] | None) -> float:
    """The angle (°) between p and the direction from the particle to the target, or NaN."""
    values = (particle.p_x, particle.p_y, particle.x_um, particle.y_um)
    if target is None or any(v is None for v in values):
        return math.nan
    px, py, x, y = (float(v) for v in values)  # type: ignore[arg-type]
    return math.degrees(float(angle(px, py, target[0] - x, target[1] - y)))  # the laws' own


def _plot_trajectory_csv(path: Path, out: Output) -> list[Path]:
    try:
        with open(path, encoding="utf-8") as fh:
            rows = [r for r in csv.DictReader(fh) if r.get("x_um") and r.get("y_um")]
        x, y = [float(r["x_um"]) for r in rows], [float(r["y_um"]) for r in rows]
    except (UnicodeDecodeError, ValueError, csv.Error) as exc:
        raise InputFileError(f"{path}: not a replay's trajectory.csv ({exc})") from None
    if not rows:
        raise InputFileError(f"{path}: no detected positions to plot")
    t = [float(r["t_s"]) if r.get("t_s") else math.nan for r in rows]
    summary = _summary_of(path.with_name("summary.json"))  # the replay's, beside it
    start, target = summary.get("start_um"), summary.get("target_um")
    return [plots.trajectory(x, y, out.path("trajectory"), t_s=t,
                             start_um=start if start is not None else (x[0], y[0]),
                             target_um=target,
                             target_diameter_um=float(summary.get("target_diameter_um", 4.2)),
                             title=f"replay: {path.parent.name}",
                             caption="replay: " + _figures_text(summary), dpi=out.dpi)]


def _calibration_kind(path: Path) -> str | None:
    try:
        data = read_json_object(path)
    except InputFileError:
        return None
    return data.get("kind") if isinstance(data, dict) and str(
        data.get("format", "")).startswith("navctl-calibration") else None


def _plot_calibration(path: Path, out: Output) -> list[Path]:
    data = read_json_object(path)
    if data["kind"] == "propulsion":  # the paper's Fig. 1b
        return [plots.propulsion_fit(data, out.path(path.stem), dpi=out.dpi)]
    return plots.orientation_figures(data, out.path(f"{path.stem}-speed_vs_p"),
                                     out.path(f"{path.stem}-angles"), dpi=out.dpi)


def _plot_rows(path: Path, out: Output) -> list[Path]:
    """The JSON lines of ``navctl simulate``: figure-of-merit curves, fingerprint bars."""
    expected = ("navctl plot reads a run directory, a replay's trajectory.csv, a calibration "
                "file, or the JSON lines that navctl simulate --json prints")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise InputFileError(f"{path}: not a text file; {expected}") from None
    except OSError as exc:
        raise InputFileError(f"{path}: cannot be read ({exc})") from None
    rows = []
    for number, line in enumerate(text.splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                raise InputFileError(f"{path}: line {number} is not a JSON object on one line; "
                                     f"{expected}") from None
    if not rows or not all(isinstance(r, dict) and "T_s" in r and "strategy" in r
                           for r in rows):
        raise InputFileError(f"{path}: not the output of navctl simulate --json; {expected}")
    written = []
    for key, label in (("alpha0_deg", "alpha0 (°)"), ("distance_um", plots.DISTANCE_LABEL)):
        if len({r[key] for r in rows}) > 1:
            series: dict[str, list[dict[str, Any]]] = {}
            other = "distance_um" if key == "alpha0_deg" else "alpha0_deg"
            for r in rows:
                fixed = (f"l = {r[other]:g} µm" if other == "distance_um"
                         else f"alpha0 = {r[other]:g}°")
                series.setdefault(f"{r['strategy']}, {fixed}", []).append(r)
            written.append(plots.merit_curves(series, key, list(plots.FIGURES),
                                              out.path(f"merit_vs_{key.split('_')[0]}"),
                                              x_label=label, arrived=True, dpi=out.dpi))
    if len(rows) > 1:
        labels = [f"{r['strategy']} {r['alpha0_deg']:g}°" for r in rows]
        written.append(plots.fingerprint(rows, labels, out.path("fingerprint"),
                                         "Figures of merit / their mean over the conditions",
                                         dpi=out.dpi))
    if not written:
        raise InputFileError(f"{path}: one condition only; nothing to compare")
    return written



