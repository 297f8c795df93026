"""One run, whole: the rig, the loop on it, the recording and every subscriber, in order.

:class:`LiveRun` is what ``navctl run`` and ``navctl.run()`` do (and the tests, with a
``prepare`` hook to reach into the loop before it starts)::

    log records kept in memory from the first line (the devices' "connected" lines among them)
    with open_rig(config) as rig:              # devices up (or StartFailed)
        recording: run.json, then navctl.log (the kept records first)
        loop = ControlLoop(rig, ..., hub)      # the recorder first, then the subscribers
        result = loop.run()                    # an outcome, the light as it was
    # the rig's teardown: AOD RF off, laser off, read back, camera and devices closed
    result gets the safe-off read-back and the devices; the hub is told 'safe', then the end
    (the recorder writes summary.json, the view keeps the final state)

A start that fails is a result too (a fault or aborted, with what the release of the devices
read back, recorded when recording), except bad input, which is raised (exit 2, nothing
recorded).
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from navctl.controller import logs
from navctl.controller.config import RigConfig
from navctl.controller.live.control import LiveControl
from navctl.controller.live.events import Hub, RunInfo, StepCallback, Subscriber
from navctl.controller.live.loop import ControlLoop, RunResult, RunState
from navctl.controller.live.many.loop import LegPlanner, ManyLoop
from navctl.controller.live.recording import Recorder
from navctl.controller.live.rig import Rig, StartFailed, open_rig
from navctl.controller.live.steps import Step
from navctl.controller.policy_files import resolve_strategy
from navctl.controller.signals import RunAborted, SignalGuard
from navctl.hardware.errors import ConfigError, InputFileError, PortError
from navctl.hardware.illumination import max_spots
from navctl.strategies import StrategyParams
from navctl.strategies.policy import Policy

log = logging.getLogger(__name__)

#: Causes of a failed start that are bad input (exit 2), not a fault.
USAGE_ERRORS = (ConfigError, InputFileError, PortError)


class LiveRun:
    """One run of ``config`` (see the module docstring)."""

    def __init__(self, config: RigConfig, *, guard: SignalGuard | None = None,
                 record_root: Path | None = None, subscribers: Sequence[Subscriber] = (),
                 control: LiveControl | None = None, pick_target: bool = False,
                 console: logs.Console | None = None, keep_steps: bool = False,
                 header: dict[str, Any] | None = None, planner: LegPlanner | None = None,
                 folder: str | None = None) -> None:
        self.config = config
        self.guard = guard
        self.record_root = record_root
        self.subscribers = list(subscribers)
        self.control, self.pick_target = control, pick_target
        self.console = console
        self.keep_steps = keep_steps
        self.extra_header = header or {}
        #: several particles (``[many] particles`` > 1, or a campaign's planner): ManyLoop
        self.many = planner is not None or config.many.particles != 1
        self.planner = planner
        self.folder = folder
        self.rig: Rig = open_rig(config, guard)
        self.loop: ControlLoop | ManyLoop | None = None
        self.recorder: Recorder | None = None
        self.steps: list[Step] = []

    def execute(self, prepare: Callable[[Any, Rig], None] | None = None) -> RunResult:
        """Run it (``prepare`` sees the loop and the open rig before the loop starts)."""
        kept = logs.keep_records()
        run_log: logging.Handler | None = None
        hub = Hub()
        try:
            try:
                with self.rig as rig:
                    self.recorder = self._recorder(rig)
                    if self.recorder is not None:
                        run_log = logs.run_log(self.recorder.path / "navctl.log",
                                               self.console, kept)
                        hub.add(self.recorder)
                    for subscriber in self.subscribers:
                        hub.add(subscriber)
                    if self.keep_steps:
                        hub.add(StepCallback(self.steps.append, "the result's steps"))
                    self.loop = self._loop(rig, hub)
                    if prepare is not None:
                        prepare(self.loop, rig)
                    result = self.loop.run()
            except StartFailed as failed:
                if isinstance(failed.cause, USAGE_ERRORS):
                    raise failed.cause from None  # nothing switched on; nothing recorded
                result = self._failed_start(failed)
                if self.recorder is None and self.record_root is not None:
                    recorder = self._recorder(self.rig)  # the failed start, recorded
                    assert recorder is not None
                    run_log = logs.run_log(recorder.path / "navctl.log", self.console, kept)
                    hub.add(recorder)
                    self.recorder = recorder
                for subscriber in self.subscribers:
                    if subscriber not in hub.subscribers:
                        hub.add(subscriber)
            result.safe_off = self.rig.safe_off
            result.devices = self.rig.device_list()
            result.experiment = dict(self.extra_header.get("experiment") or {})
            result.note = str(self.extra_header.get("note") or "")
            result.record_dir = str(self.recorder.path) if self.recorder is not None else None
            result.steps = self.steps
            info = self.loop.info() if self.loop is not None else RunInfo(
                devices=tuple(result.devices))
            with contextlib.suppress(Exception):  # the hub isolates; a recorder's is logged
                hub.state(RunState.SAFE.value, info)
            hub.end(result.summary())
            return result
        finally:
            if run_log is not None:
                logs.close_run_log(run_log, self.console)
            kept.close()

    # -- the pieces ----------------------------------------------------------------------------

    def _loop(self, rig: Rig, hub: Hub) -> ControlLoop | ManyLoop:
        config = self.config
        strategy = resolve_strategy(config.strategy.name)
        params = StrategyParams(config.strategy.v_max_um_s,
                                math.radians(config.strategy.alpha0_deg),
                                config.target.diameter_um)
        loop: ControlLoop | ManyLoop
        if self.many:
            scanner = rig.spot_mode()
            spot_limit = max_spots(hop_s=scanner.hop_s, cycle_s=config.spots.cycle_s,
                                   confirm_s=scanner.confirm_s)
            planner = self.planner or LegPlanner(
                config.target.distance_um, config.many, legs_per_particle=1,
                fixed_um=config.target.per_particle_um)
            loop = ManyLoop(rig, strategy, params, config.calibration,
                            config.imaging_settings(), config.loop, config.target, config.many,
                            planner, hub=hub, control=self.control, spot_limit=spot_limit,
                            pick_target=self.pick_target)
        else:
            loop = ControlLoop(rig, strategy, params, config.calibration,
                               config.imaging_settings(), config.loop, config.target, hub=hub,
                               control=self.control, pick_target=self.pick_target)
        note = str(self.extra_header.get("note") or "")
        loop.notes = dict(self.extra_header.get("experiment") or {}) | (
            {"note": note} if note else {})
        return loop

    def _recorder(self, rig: Rig) -> Recorder | None:
        if self.record_root is None:
            return None
        config = self.config
        strategy = resolve_strategy(config.strategy.name)
        frames = config.recording.frames
        if self.many and frames == "roi":  # a crop around one particle would lose the others
            frames = "full"
        if self.many and frames == "full":
            sim = config.sim_settings()
            per_hour_gb = sim.width_px * sim.height_px * (sim.bit_depth // 8) * 3600 / (
                config.loop.period_s * 1e9) if config.simulated_camera else None
            log.warning("several particles: full frames are recorded%s; recording.frames = "
                        "\"none\" keeps only the steps",
                        f" (about {per_hour_gb:.0f} GB per rig hour)" if per_hour_gb else "")
        return Recorder(self.record_root, config.strategy.name, {
            "config": config.model_dump(mode="json"),
            "imaging": config.imaging_settings().model_dump(mode="json"),
            "calibration": config.calibration.model_dump(mode="json"),
            "calibration_files": calibration_files(config),
            "policy": strategy.table.to_mapping() if isinstance(strategy, Policy) else None,
            "pixel_size_um": rig.pixel_size_um, "pixel_size_from": rig.pixel_size_from,
            "period_s": config.loop.period_s,
            "simulated": {"camera": config.simulated_camera, "laser": not config.laser.port,
                          "aod": not config.aod.port},
            "devices": rig.device_list(),
        } | ({"many": config.many.model_dump(mode="json")} if self.many else {})
          | self.extra_header, frames, config.recording.roi_size_px, folder=self.folder)

    def _failed_start(self, failed: StartFailed) -> RunResult:
        cause = failed.cause
        if isinstance(cause, RunAborted):
            return RunResult(RunState.ABORTED, f"stopped by {cause} while starting",
                             signal=cause.signum)
        return RunResult(RunState.FAULT, f"device error at connect: {cause}")


def calibration_files(config: RigConfig) -> dict[str, Any]:
    """The calibration files a run uses, whole (with their dates, rig and versions)."""
    from navctl.controller.calibration_files import read_calibration

    files: dict[str, Any] = {}
    for kind in ("propulsion", "orientation"):
        path = getattr(config, f"{kind}_calibration")
        if path:
            files[kind] = {"path": str(Path(path).resolve())} | read_calibration(Path(path), kind)
    return files
