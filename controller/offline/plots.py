"""Figures (matplotlib) drawn from navctl's own outputs.

The ensemble plots take the rows that ``navctl simulate --json`` prints (dicts with
``alpha0_deg``, ``distance_um``, ``T_s`` {mean, std}, ...), so a saved sweep can be re-plotted
without re-running it. Every function writes its figure in the format its path names (``.png``,
``.pdf`` or ``.svg``: :data:`navctl.controller.output.FIGURE_FORMATS`) at ``dpi`` dots per
inch (default :data:`navctl.controller.output.DEFAULT_DPI`; in a PDF or SVG only the raster
parts, if any, depend on it) and returns its path. PDF and SVG keep their text as text (fonts
embedded as TrueType in a PDF, ``<text>`` in an SVG), and carry no creation date, so the same
data give the same file.

Every ± a figure shows says what it is: ± SE (the standard error of the mean over the runs
that arrived, or a fit's standard error) or ± SD (the standard deviation over the runs).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.collections import LineCollection
from matplotlib.patches import Circle

from navctl.controller.output import DEFAULT_DPI, FIGURE_FORMATS

Row = Mapping[str, Any]

#: Figure-of-merit keys of a simulate row, with axis labels.
FIGURES = {"T_s": "T (s)", "D_um": "D (µm)", "E_J_mm2": "E (J/mm²)", "S_um": "S (µm)"}
#: The axis label of the distance from the start to the target (the paper's l).
DISTANCE_LABEL = "distance l (µm)"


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
    arrived: bool = False,
    dpi: float = DEFAULT_DPI,
) -> Path:
    """One panel per figure of merit (two columns), one line per series, against ``x_key``;
    with ``arrived`` a last panel gives the fraction of runs that arrived.

    ``error`` is "sem" (error bars: ± SE, the standard error of the mean over the arrived
    runs) or "std" (a shaded band: ± SD, one standard deviation); the axis label says which.
    ``marks`` draws dashed vertical lines, e.g. {"paper": [63, 76]}.
    """
    keys = [*y_keys, "arrived_fraction"] if arrived else list(y_keys)
    cols = 1 if len(keys) == 1 else 2
    rows = -(-len(keys) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.6 * cols, 3.4 * rows + 0.4),
                             squeeze=False)
    spread = "± SE" if error == "sem" else "± SD (band)"
    for ax, key in zip(axes.flat, keys, strict=False):
        for label, rows_ in series.items():
            ordered = sorted(rows_, key=lambda r: r[x_key])
            x = [r[x_key] for r in ordered]
            if key == "arrived_fraction":
                frac = [100 * r["arrived_fraction"] for r in ordered]
                se = [100 * math.sqrt(max(f / 100 * (1 - f / 100), 0.0) / max(r["runs"], 1))
                      for f, r in zip(frac, ordered, strict=True)]
                ax.errorbar(x, frac, yerr=se, fmt="-o", ms=3, capsize=2, label=label)
                continue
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
        ax.set_ylabel("arrived (%, ± binomial SE)" if key == "arrived_fraction" else
                      f"{FIGURES.get(key, key)}, mean {spread}")
        if log_x:
            ax.set_xscale("log")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=min(len(labels), 4),
               frameon=False)
    n_runs = sorted({r["runs"] for rows_ in series.values() for r in rows_})
    fig.suptitle((title + "\n" if title else "") + f"N = {', '.join(map(str, n_runs))} runs "
                 "per point; figures over the runs that arrived", fontsize=10)
    fig.tight_layout(rect=(0, 0.06 + 0.02 * (len(labels) > 4), 1, 1))
    return save_figure(fig, path, dpi)


def fingerprint(rows: Sequence[Row], labels: Sequence[str], path: Path, title: str, *,
                dpi: float = DEFAULT_DPI) -> Path:
    """Grouped bars of T, D, E, S, each divided by its mean over the strategies of the same
    distance (the paper's fingerprint figures): one panel per distance."""
    keys = list(FIGURES)
    distances = sorted({r["distance_um"] for r in rows})
    fig, axes = plt.subplots(1, len(distances), figsize=(6.2 * len(distances), 4.2),
                             squeeze=False)
    for ax, distance in zip(axes[0], distances, strict=True):
        group = [(r, lab) for r, lab in zip(rows, labels, strict=True)
                 if r["distance_um"] == distance]
        means = {k: [_stat(r, k)[0] for r, _ in group] for k in keys}
        width = 0.8 / len(group)
        for j, (_, label) in enumerate(group):
            values = [means[k][j] / (sum(means[k]) / len(means[k])) for k in keys]
            ax.bar([i + (j - (len(group) - 1) / 2) * width for i in range(len(keys))], values,
                   width, label=label)
        ax.axhline(1.0, color="0.3", lw=1)
        ax.set_xticks(range(len(keys)), ["T (time)", "D (deviation)", "E (energy)",
                                         "S (path)"])
        ax.set_ylabel("value / mean over the strategies at this l")
        ax.set_title(f"l = {distance:g} µm")
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12),
                  ncol=min(len(group), 3), frameon=False)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{title} (below 1 is better)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi)


def arrival(series: Mapping[str, Sequence[Row]], path: Path, *, title: str,
            dpi: float = DEFAULT_DPI) -> Path:
    """The fraction of runs that arrived against the distance l, ± its binomial standard
    error, and N."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, rows_ in series.items():
        ordered = sorted(rows_, key=lambda r: r["distance_um"])
        x = [r["distance_um"] for r in ordered]
        frac = [r["arrived_fraction"] for r in ordered]
        se = [100 * math.sqrt(max(f * (1 - f), 0.0) / max(r["runs"], 1))
              for f, r in zip(frac, ordered, strict=True)]
        ax.errorbar(x, [100 * f for f in frac], yerr=se, fmt="-o", ms=3, capsize=2,
                    label=label)
    n_runs = sorted({r["runs"] for rows_ in series.values() for r in rows_})
    ax.set_xlabel(DISTANCE_LABEL)
    ax.set_ylabel("arrived within the time limit (%, ± binomial SE)")
    ax.set_title(f"{title}\nN = {', '.join(map(str, n_runs))} runs per point", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi)


def _num(value: Any) -> float:
    """A JSON number (null, as navctl writes NaN, becomes NaN)."""
    return math.nan if value is None else float(value)


def save_figure(fig: Any, path: Path, dpi: float) -> Path:
    """Write ``fig`` in the format of ``path``'s suffix (see the module docstring); close it."""
    fmt = path.suffix.lstrip(".").lower()
    try:
        if fmt not in FIGURE_FORMATS:
            raise ValueError(f"{path}: a figure is written as "
                             f"{', '.join('.' + f for f in FIGURE_FORMATS)}, not {path.suffix!r}")
        path.parent.mkdir(parents=True, exist_ok=True)
        # text stays text (editable, searchable); no date: the same figure, the same file
        with matplotlib.rc_context({"svg.fonttype": "none", "pdf.fonttype": 42,
                                    "svg.hashsalt": "navctl"}):
            fig.savefig(path, format=fmt, dpi=dpi,
                        metadata={"png": None, "pdf": {"CreationDate": None},
                                  "svg": {"Date": None}}[fmt])
    finally:
        plt.close(fig)
    return path


def trajectory(
    x_um: Sequence[float], y_um: Sequence[float], path: Path, *,
    t_s: Sequence[float] | None = None,
    start_um: Sequence[float] | None = None, target_um: Sequence[float] | None = None,
    target_diameter_um: float = 4.2, title: str | None = None, caption: str | None = None,
    dpi: float = DEFAULT_DPI,
) -> Path:
    """The particle's path, coloured by time, with its start and end, and (when known) the
    direct path and the target circle to scale. Image axes: y grows downwards, as on the
    camera (said on the axis)."""
    fig, ax = plt.subplots(figsize=(7.0, 5.0))
    x, y = list(x_um), list(y_um)
    if x:
        times = list(t_s) if t_s is not None else list(range(len(x)))
        points = [((x[i], y[i]), (x[i + 1], y[i + 1])) for i in range(len(x) - 1)]
        lines = LineCollection(points, cmap="viridis", linewidths=1.2)
        lines.set_array(times[1:] if len(times) == len(x) else list(range(len(points))))
        ax.add_collection(lines)
        bar = fig.colorbar(lines, ax=ax, pad=0.02)
        bar.set_label("time t (s)" if t_s is not None else "frame")
        ax.plot(x[-1], y[-1], "s", color="k", ms=6, label="end")
    if start_um is not None:
        ax.plot(*start_um, "o", color="tab:green", ms=7, label="start r0")
    if target_um is not None:
        if start_um is not None:
            ax.plot([start_um[0], target_um[0]], [start_um[1], target_um[1]], "--", color="0.3",
                    lw=1.0, label="direct path r0 → r_T")
        ax.add_patch(Circle((float(target_um[0]), float(target_um[1])), target_diameter_um / 2,
                            color="tab:red", alpha=0.5,
                            label=f"target (diameter {target_diameter_um:g} µm)"))
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    ax.set_xlabel("x (µm, image columns)")
    ax.set_ylabel("y (µm, image rows: y points down)")
    if title:
        ax.set_title(title, fontsize=10)
    if caption:
        fig.text(0.01, 0.01, caption, fontsize=8, va="bottom")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout(rect=(0, 0.05 if caption else 0, 1, 1))
    return save_figure(fig, path, dpi)


def decisions(t_s: Sequence[float], distance_um: Sequence[float], angle_deg: Sequence[float],
              light_on: Sequence[bool], path: Path, *, alpha0_deg: float | None,
              window_s: float = 60.0, title: str | None = None,
              dpi: float = DEFAULT_DPI) -> Path:
    """What explains a run's decisions: the distance to the target, the angle between p and
    the direction to the target (with alpha0), and the duty cycle of the light over a sliding
    window. NaN where the particle was not seen."""
    fig, (a, b, c) = plt.subplots(3, 1, figsize=(7.5, 6.4), sharex=True)
    a.plot(t_s, distance_um, lw=1.0)
    a.set_ylabel("distance to\nthe target (µm)")
    b.plot(t_s, angle_deg, ".", ms=1.5, color="tab:purple")
    if alpha0_deg is not None:
        b.axhline(alpha0_deg, color="tab:red", ls="--", lw=1, label=f"alpha0 = {alpha0_deg:g}°")
        b.legend(fontsize=8, loc="upper right")
    b.set_ylim(0, 180)
    b.set_ylabel("angle between p and\nthe target (°)")
    duty = _sliding_mean(t_s, [1.0 if on else 0.0 for on in light_on], window_s)
    c.plot(t_s, [100 * d for d in duty], lw=1.0, color="tab:orange")
    c.set_ylim(-2, 102)
    c.set_ylabel(f"light on (%,\n{window_s:g} s window)")
    c.set_xlabel("t (s)")
    for ax in (a, b, c):
        ax.grid(alpha=0.3)
    if title:
        a.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi)


def _sliding_mean(t_s: Sequence[float], values: Sequence[float], window_s: float
                  ) -> list[float]:
    """The mean of ``values`` over the ``window_s`` before each time (a trailing window)."""
    out, total, first = [], 0.0, 0
    times = list(t_s)
    for i, value in enumerate(values):
        total += value
        while times[i] - times[first] > window_s:
            total -= values[first]
            first += 1
        out.append(total / (i - first + 1))
    return out


def propulsion_fit(data: Mapping[str, Any], path: Path, *,
                   dpi: float = DEFAULT_DPI) -> Path:
    """Speed against intensity with the fitted v = k (I - I_th) (the paper's Fig. 1b): the
    fit drawn over the usable levels only, levels not used marked, the fit's values with their
    standard errors in the legend."""
    levels = data["levels"]
    used = [lv for lv in levels if lv.get("usable", True)]
    unused = [lv for lv in levels if not lv.get("usable", True)]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for group, style, label in ((used, "o", "speed at a level (error bars: ± SE)"),
                                (unused, "x", "not used: particle lost or too few steps")):
        if group:
            ax.errorbar([_num(lv["intensity_w_mm2"]) for lv in group],
                        [_num(lv["speed_um_s"]) for lv in group],
                        yerr=[_num(lv["speed_se_um_s"]) for lv in group], fmt=style, ms=5,
                        capsize=2, color="tab:blue" if style == "o" else "tab:red",
                        label=label)
    cut = [lv for lv in used if lv.get("cut_short")]
    if cut:
        ax.plot([_num(lv["intensity_w_mm2"]) for lv in cut],
                [_num(lv["speed_um_s"]) for lv in cut], "s", mfc="none", ms=10,
                color="tab:orange", label="cut short at the field's edge")
    threshold, slope = data["threshold_w_mm2"], data["slope_um_s_per_w_mm2"]
    xs = [_num(lv["intensity_w_mm2"]) for lv in used] or [threshold]
    grid = sorted({min(xs), threshold, max(xs)} if min(xs) < threshold else {threshold, max(xs)})
    ax.plot(grid, [max(g - threshold, 0.0) * slope for g in grid], "-", color="0.2",
            label=f"fit (± SE): k = {slope:.3f} ± "
            f"{data.get('slope_se_um_s_per_w_mm2', math.nan):.3f} µm/s per W/mm²,\n"
            f"I_th = {threshold:.3f} ± "
            f"{data.get('threshold_se_w_mm2', math.nan):.3f} W/mm²")
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("intensity I (W/mm²)")
    ax.set_ylabel("speed along p, v (µm/s)")
    steps = sum(int(lv.get("steps", 0) or 0) for lv in used)
    for lv in levels:  # each level's sample count beside it
        ax.annotate(f"n={lv.get('steps', '?')}", (_num(lv["intensity_w_mm2"]),
                                                   _num(lv["speed_um_s"])),
                    textcoords="offset points", xytext=(4, -10), fontsize=7, color="0.4")
    ax.set_title(f"Propulsion calibration ({data.get('rig', '?')} rig, "
                 f"{data.get('created_utc', '')[:10]}, {data.get('dwell_s', 0) / 60:g} min a "
                 f"level): {len(used)} of {len(levels)} levels used, {steps} steps",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return save_figure(fig, path, dpi)


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def orientation_figures(data: Mapping[str, Any], speed_path: Path, angle_path: Path, *,
                        dpi: float = DEFAULT_DPI) -> list[Path]:
    """Speed along p against |p| (Fig. 2d) and the angle between p and the motion (Fig. 2c)."""
    sv = data["speed_vs_p"]
    rests = data.get("rests_on") or {}
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.errorbar(sv["p"], [_num(v) for v in sv["speed_um_s"]],
                yerr=[_num(v) for v in sv["se_um_s"]], fmt="o", ms=4, capsize=2,
                label="mean speed in a |p| bin (error bars: ± SE)")
    for x, y, n in zip(sv["p"], sv["speed_um_s"], sv.get("n") or [], strict=False):
        ax.annotate(f"n={n}", (x, _num(y)), textcoords="offset points", xytext=(4, 4),
                    fontsize=7, color="0.4")
    ax.set_title(f"Speed along p against |p|: {len(sv['p'])} bins, "
                 f"{rests.get('lit_steps', '?')} lit steps, "
                 f"{rests.get('found_frames', '?')} frames", fontsize=9)
    if _finite(sv.get("slope_um_s")) and sv["p"]:
        grid = [0.0, max(sv["p"])]
        ax.plot(grid, [sv["intercept_um_s"] + sv["slope_um_s"] * g for g in grid], "-",
                label="linear fit")
        ax.legend(fontsize=8)
    ax.set_xlabel(f"|p| / in-plane |p| ({data['in_plane_p_px']:.2f} px)")
    ax.set_ylabel("speed along p (µm/s)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    first = save_figure(fig, speed_path, dpi)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    bins = list(range(-180, 181, 15))
    for kind, values in data["angles_deg"].items():
        if values:
            ax.hist(values, bins, density=True, alpha=0.6, label=f"{kind} ({len(values)})")
    ax.set_xlabel(f"angle between p and the displacement over {data['lag_s']:g} s (°)")
    ax.set_ylabel("probability density")
    counts = {k: len(v) for k, v in data["angles_deg"].items()}
    ax.set_title("Angle between p and the motion: " + ", ".join(
        f"{n} {k}" for k, n in counts.items()) + " displacements", fontsize=9)
    if any(counts.values()):
        ax.legend(fontsize=8)
    fig.tight_layout()
    return [first, save_figure(fig, angle_path, dpi)]
