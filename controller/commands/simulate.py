"""``navctl simulate``: the ensemble study from the command line."""

from __future__ import annotations

import argparse
import itertools

from controller.output import EXIT_OK, UsageError, print_json
from controller.progress import Progress
from controller.studies.ensemble import Condition, ConditionResult, EnsembleSettings, simulate
from sim_camera.physics import DiffusionParams


def main(args: argparse.Namespace) -> int:
    try:
        settings = EnsembleSettings(
            runs=args.runs, dt_s=args.dt, max_duration_s=args.max_duration,
            diffusion=DiffusionParams(epsilon=args.epsilon),
        )
        conditions = [Condition(args.strategy, a, d)
                      for a, d in itertools.product(args.alpha0, args.distance)]
        results = simulate(conditions, settings, seed=args.seed,
                           progress=Progress("simulate: runs"))
    except ValueError as exc:
        raise UsageError(f"navctl simulate: {exc}") from None
    for result in results:
        if args.json:
            print_json(result.summary() | {"seed": args.seed})
    if not args.json:
        print(format_table(results))
    return EXIT_OK


def _cell(stat: dict[str, float | None], digits: int) -> str:
    mean, std = stat["mean"], stat["std"]
    if mean is None:
        return "-"
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if std is not None else f"{mean:.{digits}f}"


def format_table(results: list[ConditionResult]) -> str:
    """A plain-text table of the conditions' figures of merit (mean ± std over arrived runs)."""
    header = ("strategy", "alpha0", "l µm", "runs", "arrived", "T s", "D µm", "E J/mm²", "S µm")
    rows = [header]
    for r in results:
        s = r.summary()
        rows.append((
            s["strategy"], f"{s['alpha0_deg']:g}", f"{s['distance_um']:g}", str(s["runs"]),
            f"{100 * s['arrived_fraction']:.1f} %", _cell(s["T_s"], 0), _cell(s["D_um"], 2),
            _cell(s["E_J_mm2"], 1), _cell(s["S_um"], 0),
        ))
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = [
        "  ".join(c.rjust(w) if i else c.ljust(w)
                  for i, (c, w) in enumerate(zip(row, widths, strict=True)))
        for row in rows
    ]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)



