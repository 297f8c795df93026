"""``navctl campaign``: legs at one distance until R are complete, beside the prediction.

``navctl campaign --strategy S --distance UM --runs R [--particles N|all] [--record DIR]
[--resume DIR] [--json]`` (see :mod:`navctl.controller.campaign.runner`). Exit codes as a
run's: 0 when R legs are complete, 1 when the campaign stopped short (a fault, a session
that completed no leg), 2 bad input, 130 / 143 stopped by SIGINT / SIGTERM (resume it).
"""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from numpy.typing import NDArray

from navctl.controller.campaign.runner import resume, run_campaign, start
from navctl.controller.commands.run import Live, StatusLine, exit_code, record_root
from navctl.controller.commands.settings import FLAGS, resolve
from navctl.controller.live.events import RunInfo, Subscriber
from navctl.controller.live.recording import prepare_root
from navctl.controller.live.steps import Step
from navctl.controller.output import EXIT_FAILED, EXIT_OK, EXIT_USAGE, one_line, print_json
from navctl.hardware.errors import ConfigError

#: Flags a resumed campaign takes from its campaign.json (given with --resume: refused).
KEPT_ON_RESUME = ("--strategy", "--alpha0", "--distance", "--particles", "--seed",
                  "--max-duration", "--period", "--laser-port", "--aod-port", "--camera",
                  "--realtime")


def main(args: argparse.Namespace) -> int:
    if args.resume is not None:
        given = [name for name in KEPT_ON_RESUME
                 if getattr(args, FLAGS[name].dest, None) not in (None, False)]
        given += [name for name, dest in (("--config", "config"), ("--runs", "runs"),
                                          ("--record", "record"))
                  if getattr(args, dest, None) is not None]
        if given:
            raise ConfigError(f"--resume continues the campaign as it was started; drop "
                              f"{', '.join(given)}")
        directory = Path(args.resume)
        config, runs = resume(directory)
    else:
        if args.runs is None:
            raise ConfigError("--runs R: how many legs the campaign collects")
        config = resolve(args)
        runs = args.runs
        root = record_root(args, config) or Path(config.record.root)
        prepare_root(root)
        stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        directory = root / f"campaign-{stamp}-{config.strategy.name.replace(':', '-')}"
        if args.record:  # --record DIR: the campaign is DIR itself when it is new or empty
            asked = Path(args.record)
            if (asked / "campaign.json").exists():
                raise ConfigError(f"{asked} holds a campaign already; continue it with "
                                  f"--resume {asked}")
            if not asked.exists() or (asked.is_dir() and not any(asked.iterdir())):
                directory = asked
        start(directory, config, runs)
    live = Live(args.view, False) if args.view is not None else None
    if live is not None:  # someone watches: the sessions keep real time
        config = config.model_copy(update={"realtime": True})
    try:
        subscribers: list[Subscriber] = [StatusLine()]
        if live is not None:
            subscribers.append(SessionsView(live.server))
        outcome = run_campaign(directory, config, runs, guard=getattr(args, "guard", None),
                               subscribers=subscribers,
                               console=getattr(args, "console", None),
                               control=live.control if live is not None else None,
                               header={"experiment": dict(config.experiment),
                                       "note": getattr(args, "note", None) or ""})
        if live is not None:  # the campaign's end is the page's end
            summary = dict(outcome.last_run.summary()) if outcome.last_run else {}
            live.server.on_end(summary | {
                "reason": f"{outcome.result.get('runs')} of {runs} legs" + (
                    "" if outcome.complete else " (not complete: --resume to go on)")})
    finally:
        if live is not None:
            live.close()
    last = outcome.last_run
    if last is not None and last.usage_error is not None:
        print(f"navctl: error: {one_line(last.usage_error)}", file=sys.stderr)
        return EXIT_USAGE
    result = outcome.result
    print(summary_text(result, outcome.complete, runs), file=sys.stderr)
    if args.json:
        print_json(result)
    if last is not None and last.signal is not None:
        return exit_code(last)
    return EXIT_OK if outcome.complete else EXIT_FAILED


class SessionsView(Subscriber):
    """The live view of a campaign: every session's states and steps, and one end, the
    campaign's (a session's end is not the page's)."""

    name = "the live view"

    def __init__(self, server: Subscriber) -> None:
        self.server = server

    def on_state(self, state: str, info: RunInfo) -> None:
        self.server.on_state(state, info)

    def on_step(self, step: Step, image: NDArray[Any] | None) -> None:
        self.server.on_step(step, image)


def summary_text(result: dict[str, object], complete: bool, runs: int) -> str:
    """The operator's few lines: legs, T and D beside the prediction, throughput, where."""
    def stat(row: object, key: str, digits: int) -> str:
        value = row.get(key) if isinstance(row, dict) else None
        if not isinstance(value, dict) or value.get("mean") is None:
            return "-"
        std = value.get("std")
        return f"{value['mean']:.{digits}f}" + (f" (SD {std:.{digits}f})" if std else "")

    predicted = result.get("predicted")
    z = predicted.get("z", {}) if isinstance(predicted, dict) else {}
    hours = result.get("rig_hours")
    rate = result.get("legs_per_rig_hour")
    lines = [
        f"legs             {result.get('runs')} of {runs}"
        + ("" if complete else " (not complete: --resume to go on)"),
        f"arrived          {100 * float(str(result.get('arrived_fraction') or 0)):.1f} %",
        f"T (s)            {stat(result, 'T_s', 1)}; predicted {stat(predicted, 'T_s', 1)}"
        + (f"; z {z['T_s']:+.2f}" if isinstance(z, dict) and z.get("T_s") is not None else ""),
        f"D (µm)           {stat(result, 'D_um', 2)}; predicted {stat(predicted, 'D_um', 2)}"
        + (f"; z {z['D_um']:+.2f}" if isinstance(z, dict) and z.get("D_um") is not None
           else ""),
        f"rig time         {float(str(hours or 0)):.2f} h"
        + (f", {float(str(rate)):.1f} legs per rig hour" if rate else ""),
        f"recording        {result.get('record_dir')}",
    ]
    return "\n".join(lines)
