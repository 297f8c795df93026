"""``navctl run`` (also ``navctl --strategy S``) and ``navctl campaign``.

``navctl campaign --strategy S --distance UM --runs R [--particles N|all] [--record DIR]
[--resume DIR] [--json]`` (:mod:`navctl.controller.campaign.runner`) exits as a run: 0 when
R legs are complete, 1 when the campaign stopped short (a fault, a session that completed no
leg), 2 bad input, 130 / 143 stopped by SIGINT / SIGTERM (resume it).
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

from numpy.typing import NDArray

from navctl.controller.campaign.runner import resume, run_campaign, start
from navctl.controller.commands.settings import FLAGS, resolve
from navctl.controller.config import RigConfig
from navctl.controller.live.control import LiveControl
from navctl.controller.live.events import RunInfo, Subscriber
from navctl.controller.live.loop import RunResult, RunState
from navctl.controller.live.recording import prepare_root
from navctl.controller.live.session import LiveRun
from navctl.controller.live.steps import Step
from navctl.controller.output import (
    EXIT_FAILED,
    EXIT_OK,
    EXIT_SIGINT,
    EXIT_SIGTERM,
    EXIT_USAGE,
    one_line,
    print_json,
)
from navctl.controller.policy_files import uses_alpha0
from navctl.controller.signals import RunAborted
from navctl.hardware.errors import ConfigError

log = logging.getLogger("navctl")


class StatusLine(Subscriber):
    """A live status line on stderr: a terminal gets it rewritten, a log one line a minute.
    Its first line says, per device, whether it is real (and who) or simulated."""

    name = "the status line"
    _said_devices = False

    def on_state(self, state: str, info: Any) -> None:
        if self._said_devices or not info.devices or state not in ("waiting", "running"):
            return  # said once the run goes (a start refused as bad input is one line)
        self._said_devices = True
        devices = list(info.devices)
        print("devices: " + "; ".join(f"{role} {describe_device(devices, role)}" for role in
                                      ("laser", "aod", "camera", "watchdog")),
              file=self.stream, flush=True)

    def __init__(self, stream: TextIO | None = None, clock: Any = time.monotonic) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        self.live = self.stream.isatty()
        self.interval_s = 0.25 if self.live else 60.0
        self._next = clock() + (0.0 if self.live else 5.0)

    def on_step(self, step: Step, image: Any) -> None:
        now = self.clock()
        if now < self._next:
            return
        self._next = now + self.interval_s
        if len(step.particles) > 1:  # several particles: how many, how many lit, how far
            lit = sum((p.intensity_w_mm2 or 0) > 0 for p in step.particles)
            far = [p.distance_um for p in step.particles if p.distance_um is not None]
            text = (f"{step.t_s:8.1f} s  {len(step.particles)} particles, {lit} lit, nearest "
                    f"target {min(far):.1f} µm  {step.compute_ms:.1f} ms" if far else
                    f"{step.t_s:8.1f} s  {len(step.particles)} particles, {lit} lit  "
                    f"{step.compute_ms:.1f} ms")
            print(("\r" + text.ljust(90)) if self.live else text, end="" if self.live else "\n",
                  file=self.stream, flush=True)
            return
        particle = step.particle
        distance = particle.distance_um
        text = (f"{step.t_s:8.1f} s  d {distance:6.1f} µm  " if distance is not None
                else f"{step.t_s:8.1f} s  d     -  µm  ")
        text += (f"v {particle.v_um_s:.3f} µm/s  I {step.intensity_w_mm2:.3f} W/mm²  "
                 f"{step.compute_ms:.1f} ms  {particle.note or 'running'}")
        print(("\r" + text.ljust(90)) if self.live else text, end="" if self.live else "\n",
              file=self.stream, flush=True)

    def on_end(self, summary: dict[str, Any]) -> None:
        if self.live:
            print(file=self.stream)


def describe_device(devices: list[dict[str, Any]], role: str) -> str:
    """One device in a few words: real or simulated, who it said it is, where."""
    found = next((d for d in devices if d.get("role") == role), None)
    if found is None:
        return "none (no [watchdog] port: nothing blanks the light if navctl dies)" \
            if role == "watchdog" else "-"
    who = ", ".join(str(v) for v in (found.get("identity") or {}).values()
                    if not isinstance(v, dict))
    if role == "watchdog":
        return f"{found.get('url')}, {who}" + (f"; {found['problem']}" if found.get("problem")
                                               else "")
    if not found.get("real"):
        return "simulated" + (f" ({who})" if who and role != "camera" else "")
    return f"real: {who + ' on ' if who else ''}{found.get('url')}"


def summary_table(result: RunResult, config: RigConfig) -> str:
    def num(value: float | None, digits: int, unit: str) -> str:
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return "-"
        return f"{value:.{digits}f} {unit}".rstrip()

    safe = result.safe_off
    rows = [
        ("strategy", config.strategy.name + (f" (alpha0 {config.strategy.alpha0_deg:g}°)"
                                             if uses_alpha0(config.strategy.name) else "")),
        ("outcome", one_line(f"{result.outcome.value}: {result.reason}")),
        *([("particles", _particles_line(result.particles))] if result.particles else []),
        ("time to target T", num(result.time_to_target_s, 1, "s")),
        ("path deviation D", num(result.deviation_um, 2, "µm")),
        ("propulsion energy E", num(result.energy_j_mm2, 1, "J/mm²")),
        ("path length S", num(result.path_um, 1, "µm")),
        ("steps / overruns / stale frames",
         f"{result.step_count} / {result.overruns} / {result.stale_frames}"),
        ("tick compute p50 / p99 / max", " / ".join(
            num(result.latency_ms.get(k), 2, "") for k in ("p50", "p99", "max")) + " ms"),
        ("laser and AOD", "off, read back" if safe and safe.confirmed else
         f"NOT CONFIRMED OFF ({'; '.join(safe.errors) if safe else 'safe-off did not run'})"),
        *[(role, describe_device(result.devices, role)) for role in ("laser", "aod", "camera")],
        ("watchdog", describe_device(result.devices, "watchdog")),
        *([("experiment", ", ".join(f"{k}: {v}" for k, v in result.experiment.items()))]
          if result.experiment else []),
        *([("note", result.note)] if result.note else []),
        ("recording", result.record_dir or (
            "none (--no-record)" if config.real_hardware else "none (add --record to keep "
            "one)")),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(width)}  {v}" for k, v in rows)


def _particles_line(particles: list[dict[str, Any]]) -> str:
    """Several particles in a few words: how many, and how their legs ended."""
    ended = [leg.get("outcome") or "in progress" for p in particles for leg in p["legs"]]
    counts = ", ".join(f"{ended.count(o)} {o}" for o in dict.fromkeys(ended))
    return f"{len(particles)} steered; legs: {counts or 'none'} (T: the mean of the legs)"


def main(args: argparse.Namespace) -> int:
    result, config = execute(args)
    if result.usage_error is not None:  # bad input found only once the run began: one line
        print(f"navctl: error: {one_line(result.usage_error)}", file=sys.stderr)
        if result.safe_off is not None and not result.safe_off.confirmed:
            print(f"navctl: the laser and the AOD are NOT CONFIRMED OFF "
                  f"({'; '.join(result.safe_off.errors)})", file=sys.stderr)
        return EXIT_USAGE
    print(summary_table(result, config), file=sys.stderr)
    if args.json:
        print_json(result.summary())
    return exit_code(result)


def record_root(args: argparse.Namespace, config: RigConfig) -> Path | None:
    """Where the run is recorded: ``--record DIR``; ``--record`` alone, or any real device,
    ``[record] root``; nowhere with ``--no-record`` (or with no real device and no flag)."""
    if getattr(args, "no_record", False):
        return None
    given = getattr(args, "record", None)
    if given is not None:
        return Path(given or config.record.root)
    return Path(config.record.root) if config.real_hardware else None


def execute(args: argparse.Namespace, subscribers: Sequence[Subscriber] = (),
            keep_steps: bool = False, status_line: bool = True,
            config: RigConfig | None = None) -> tuple[RunResult, RigConfig]:
    """The run the command line asks for (``navctl run``, and ``navctl.run()``): bad input
    raises (ConfigError, exit 2); every outcome is a result. ``config``: the configuration
    to start from instead of the defaults (``--config`` and the flags still apply)."""
    config = resolve(args, config)
    record = record_root(args, config)
    if record is not None:
        prepare_root(record)  # a path that cannot hold a recording: exit 2, nothing opened
    view_at = getattr(args, "view", None)
    if getattr(args, "pick_target", False) and view_at is None:
        raise ConfigError("--pick-target needs --view [HOST:]PORT: the target is picked there")
    if view_at is not None:  # someone watches: the run keeps real time
        config = config.model_copy(update={"realtime": True})
    live = Live(view_at, getattr(args, "pick_target", False)) if view_at is not None else None
    try:
        listeners: list[Subscriber] = [StatusLine()] if status_line else []
        if live is not None:
            listeners.append(live.server)
        note = getattr(args, "note", None) or ""
        run = LiveRun(config, guard=getattr(args, "guard", None), record_root=record,
                      subscribers=[*listeners, *subscribers],
                      control=live.control if live else None,
                      pick_target=live.pick_target if live else False,
                      console=getattr(args, "console", None), keep_steps=keep_steps,
                      header={"experiment": dict(config.experiment), "note": note})
        result = run.execute()
    finally:
        if live is not None:
            live.close()
    return result, config


class Live:
    """The live view of a run: its server (started at once, so the page can be opened while
    the devices come up; a subscriber of the run) and the control it hands the loop."""

    def __init__(self, address: str, pick_target: bool) -> None:
        from navctl.controller.view.server import ViewServer, is_loopback, parse_address

        host, port = parse_address(address)
        self.control = LiveControl()
        self.pick_target = pick_target
        self.server = ViewServer(host, port, self.control)
        self.server.start()
        if not is_loopback(host):
            print(f"navctl: warning: the live view listens on {host}, not only on this "
                  "machine; anyone who can reach it and has the URL's token can stop the run "
                  "or set its target", file=sys.stderr)
        print(f"view: {self.server.url}", file=sys.stderr, flush=True)

    def stop_poll(self) -> None:
        """A safe point for a procedure that is not the loop: the view's Stop ends it as
        SIGINT would."""
        why = self.control.stop_reason
        if why is not None:
            raise RunAborted(signal.SIGINT, why)

    def close(self) -> None:
        """Stop serving, after a moment in which the page fetches the final state (the run
        has ended: its summary and read-back were published)."""
        self.server.stop(linger_s=0.5 if self.server.finished else 0.0)


def exit_code(result: RunResult) -> int:
    """The contract's exit code for how a run ended."""
    if result.usage_error is not None:
        return EXIT_USAGE
    if result.signal is not None:
        return EXIT_SIGTERM if result.signal == signal.SIGTERM else EXIT_SIGINT
    return EXIT_OK if result.outcome in (RunState.REACHED, RunState.TIMEOUT) else EXIT_FAILED


# -- navctl campaign ------------------------------------------------------------------------

#: Flags a resumed campaign takes from its campaign.json (given with --resume: refused).
KEPT_ON_RESUME = ("--strategy", "--alpha0", "--distance", "--particles", "--seed",
                  "--max-duration", "--period", "--laser-port", "--aod-port", "--camera",
                  "--realtime")


def campaign_main(args: argparse.Namespace) -> int:
    """``navctl campaign`` (see the module docstring and docs/many.md)."""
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
    print(campaign_text(result, outcome.complete, runs), file=sys.stderr)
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


def campaign_text(result: dict[str, object], complete: bool, runs: int) -> str:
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
    arrived = round(float(str(result.get("runs") or 0))
                    * float(str(result.get("arrived_fraction") or 0)))
    if z and arrived < FEW_LEGS:
        lines.insert(4, f"                 (z from {arrived} legs is rough: T's spread is "
                        f"heavy-tailed; compare with {FEW_LEGS} or more)")
    return "\n".join(lines)


#: Fewer arrived legs than this, and the campaign's text says its z is rough.
FEW_LEGS = 40
