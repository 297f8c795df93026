"""``navctl run`` (also ``navctl --strategy S``) and ``navctl config --show``."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from navctl.controller.commands.settings import resolve
from navctl.controller.config import RigConfig
from navctl.controller.live.control import LiveControl
from navctl.controller.live.events import Subscriber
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
