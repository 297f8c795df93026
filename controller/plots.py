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


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
