"""Figures (matplotlib, PNG) drawn from navctl's own outputs.

The ensemble plots take the rows that ``navctl simulate --json`` prints (dicts with
``alpha0_deg``, ``distance_um``, ``T_s`` {mean, std}, ...), so a saved sweep can be re-plotted
without re-running it. Every function writes one PNG and returns its path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Circle

Row = Mapping[str, Any]

#: Figure-of-merit keys of a simulate row, with axis labels.
FIGURES = {"T_s": "T (s)", "D_um": "D (µm)", "E_J_mm2": "E (J/mm²)", "S_um": "S (µm)"}


def _stat(row: Row, key: str) -> tuple[float, float]:
    stat = row.get(key) or {}
    mean, std = stat.get("mean"), stat.get("std")
    return (math.nan if mean is None else mean, math.nan if std is None else std)


def standard_error(row: Row, key: str) -> float:
    """Standard error of the mean of ``key`` over the arrived runs of a row."""
    _, std = _stat(row, key)
    arrived = max(1.0, row["runs"] * row["arrived_fraction"])
    return std / math.sqrt(arrived)


def merit_curves(
    series: Mapping[str, Sequence[Row]],
    x_key: str,
    y_keys: Sequence[str],
    path: Path,
    *,
    x_label: str,
    error: str = "sem",
    marks: Mapping[str, Sequence[float]] | None = None,
    log_x: bool = False,
    title: str | None = None,
) -> Path:
    """One panel per figure of merit, one line per series, against ``x_key``.

    ``error`` is "sem" (standard error bars) or "std" (a shaded standard deviation band).
    ``marks`` draws dashed vertical lines, e.g. {"paper": [63, 76]}.
    """
    fig, axes = plt.subplots(1, len(y_keys), figsize=(4.6 * len(y_keys), 3.6), squeeze=False)
    for ax, key in zip(axes[0], y_keys, strict=True):
        for label, rows in series.items():
            ordered = sorted(rows, key=lambda r: r[x_key])
            x = [r[x_key] for r in ordered]
            mean = [_stat(r, key)[0] for r in ordered]
            if error == "std":
                std = [_stat(r, key)[1] for r in ordered]
                (line,) = ax.plot(x, mean, "-o", ms=3, label=label)
                ax.fill_between(x, [m - s for m, s in zip(mean, std, strict=True)],
                                [m + s for m, s in zip(mean, std, strict=True)],
                                color=line.get_color(), alpha=0.2)
            else:
                ax.errorbar(x, mean, yerr=[standard_error(r, key) for r in ordered], fmt="-o",
                            ms=3, capsize=2, label=label)
        for (name, values), style in zip((marks or {}).items(), ("--", ":", "-."), strict=False):
            for value in values:
                ax.axvline(value, ls=style, color="0.4", lw=1)
            ax.plot([], [], ls=style, color="0.4", label=name)
        ax.set_xlabel(x_label)
        ax.set_ylabel(FIGURES.get(key, key))
        if log_x:
            ax.set_xscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def fingerprint(rows: Sequence[Row], labels: Sequence[str], path: Path, title: str) -> Path:
    """Grouped bars of T, D, E, S, each divided by its mean over the strategies (the paper's
    fingerprint figures)."""
    keys = list(FIGURES)
    means = {k: [_stat(r, k)[0] for r in rows] for k in keys}
    norm = {k: [v / (sum(vals) / len(vals)) for v in vals] for k, vals in means.items()}
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    width = 0.8 / len(rows)
    for j, label in enumerate(labels):
        ax.bar([i + (j - (len(rows) - 1) / 2) * width for i in range(len(keys))],
               [norm[k][j] for k in keys], width, label=label)
    ax.axhline(1.0, color="0.3", lw=1)
    ax.set_xticks(range(len(keys)), [FIGURES[k].split(" ")[0] for k in keys])
    ax.set_ylabel("value / mean over strategies")
    ax.set_title(title)
    ax.legend(fontsize=8, ncol=min(len(rows), 3))
    fig.tight_layout()
    return _save(fig, path)


def xy_lines(
    series: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    path: Path,
    *,
    x_label: str,
    y_label: str,
    title: str | None = None,
    log_y: bool = False,
) -> Path:
    """Plain lines, one per series: {label: (x, y)}."""
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for label, (x, y) in series.items():
        ax.plot(x, y, "-o", ms=3, label=label)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    if log_y:
        ax.set_yscale("log")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def _num(value: Any) -> float:
    """A JSON number (null, as navctl writes NaN, becomes NaN)."""
    return math.nan if value is None else float(value)


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def trajectory(
    x_um: Sequence[float], y_um: Sequence[float], path: Path, *,
    start_um: Sequence[float] | None = None, target_um: Sequence[float] | None = None,
    target_diameter_um: float = 4.2, title: str | None = None,
) -> Path:
    """The particle's path with the start, the direct path and the target circle to scale
    (image axes: y grows downwards, as on the camera)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(x_um, y_um, "-", lw=0.8, color="tab:blue", label="trajectory")
    if start_um is not None:
        ax.plot(*start_um, "o", color="tab:green", label="start")
    if target_um is not None:
        if start_um is not None:
            ax.plot([start_um[0], target_um[0]], [start_um[1], target_um[1]], "-", color="0.3",
                    lw=1.2, label="direct path")
        ax.add_patch(Circle((float(target_um[0]), float(target_um[1])), target_diameter_um / 2,
                            color="tab:red", alpha=0.6, label="target"))
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    ax.set_xlabel("x (µm)")
    ax.set_ylabel("y (µm)")
    if title:
        ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def speed_and_intensity(t_s: Sequence[float], v_um_s: Sequence[float],
                        intensity_w_mm2: Sequence[float], path: Path,
                        title: str | None = None) -> Path:
    """Commanded speed and intensity over time."""
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 4.2), sharex=True)
    a.step(t_s, v_um_s, where="post", lw=0.8)
    a.set_ylabel("v (µm/s)")
    b.step(t_s, intensity_w_mm2, where="post", lw=0.8, color="tab:orange")
    b.set_ylabel("I (W/mm²)")
    b.set_xlabel("t (s)")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    if title:
        a.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def propulsion_fit(data: Mapping[str, Any], path: Path) -> Path:
    """Speed against intensity with the fitted v = k (I - I_th) (the paper's Fig. 1b)."""
    levels = data["levels"]
    x = [_num(lv["intensity_w_mm2"]) for lv in levels]
    y = [_num(lv["speed_um_s"]) for lv in levels]
    err = [_num(lv["speed_se_um_s"]) for lv in levels]
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.errorbar(x, y, yerr=err, fmt="o", ms=4, capsize=2, label="measured (± SE)")
    threshold, slope = data["threshold_w_mm2"], data["slope_um_s_per_w_mm2"]
    grid = [min(x), threshold, max(x)]
    ax.plot(grid, [max(g - threshold, 0.0) * slope for g in grid], "-",
            label=f"v = {slope:.3f} (I - {threshold:.3f})")
    ax.set_xlabel("I (W/mm²)")
    ax.set_ylabel("v (µm/s)")
    ax.set_title(f"propulsion calibration, {data.get('created_utc', '')[:10]}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def orientation_figures(data: Mapping[str, Any], speed_path: Path,
                        angle_path: Path) -> list[Path]:
    """Speed along p against |p| (Fig. 2d) and the angle between p and the motion (Fig. 2c)."""
    sv = data["speed_vs_p"]
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.errorbar(sv["p"], [_num(v) for v in sv["speed_um_s"]],
                yerr=[_num(v) for v in sv["se_um_s"]], fmt="o", ms=4, capsize=2)
    if sv.get("slope_um_s") is not None and sv["p"]:
        grid = [0.0, max(sv["p"])]
        ax.plot(grid, [sv["intercept_um_s"] + sv["slope_um_s"] * g for g in grid], "-",
                label="linear fit")
        ax.legend(fontsize=8)
    ax.set_xlabel(f"|p| / in-plane |p| ({data['in_plane_p_px']:.2f} px)")
    ax.set_ylabel("speed along p (µm/s)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    first = _save(fig, speed_path)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    bins = list(range(-180, 181, 15))
    for kind, values in data["angles_deg"].items():
        if values:
            ax.hist(values, bins, density=True, alpha=0.6, label=f"{kind} ({len(values)})")
    ax.set_xlabel(f"angle between p and the displacement over {data['lag_s']:g} s (°)")
    ax.set_ylabel("probability density")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return [first, _save(fig, angle_path)]
