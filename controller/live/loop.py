"""The closed loop: every period, frame -> detection -> strategy -> intensity -> light.

States::

    IDLE --start--> RUNNING --> REACHED | TIMEOUT | LOST | ABORTED | FAULT --teardown--> SAFE

Start: the particle is found (whole frame), r0 = its position, the target is r0 plus
``distance_um`` along ``direction_deg`` (or an absolute position, or waypoints; or, with
``pick_target``, what the live view picks while the run waits with the light off); optionally
the beam stays blanked until p points at the target. Then the light is armed and the ticks run
on a deadline schedule: tick k starts at t0 + k period on the injected clock (never
``sleep(period)``); a tick that ends after the next deadline is an overrun, and the missed
deadlines are skipped.

One tick: grab the newest frame (stale or out-of-order frames are counted and not used) ->
track -> pixels to µm -> strategy (or v = 0 when the particle is not seen, its orientation is
unknown, or it has arrived) -> calibration -> illumination -> publish the typed
:class:`~navctl.controller.live.steps.Step` to the subscribers (the recorder first) -> end
conditions: inside the target circle (REACHED), the time limit (TIMEOUT), unseen for
``lost_timeout_s`` (LOST). A particle not seen blanks the beam at once. Monotonic timestamps of
grab, analysis, decision and actuation (on the run's clock) are in every step, and beside them
``stage_ms``: the compute time each stage took, measured (perf_counter).

The loop borrows an open rig (:func:`navctl.controller.live.rig.open_rig`) and never switches a
device off or closes one: when :meth:`ControlLoop.run` returns, whatever the outcome, the rig's
teardown does (the caller's ``with`` block ends). Signals are polled at the loop's safe points
(every wait and every tick, :mod:`navctl.controller.signals`); a signal or a Stop from the view
ends the run as ABORTED.
"""

from __future__ import annotations

import logging
import math
import signal
import time
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from navctl.controller import signals
from navctl.controller.config import LoopConfig, TargetConfig
from navctl.controller.live.control import LiveControl
from navctl.controller.live.events import Hub, RunInfo, SubscriberFailed
from navctl.controller.live.steps import ParticleStep, Step
from navctl.controller.live.ticks import FreshFrames, Schedule
from navctl.controller.merit import MeritAccumulator, combined
from navctl.controller.signals import RunAborted
from navctl.hardware.calibration import PropulsionCalibration
from navctl.hardware.errors import ConfigError, HardwareError
from navctl.hardware.illumination import SafeOffReport
from navctl.hardware.protocols import Frame
from navctl.imaging import Detection, ImagingSettings, Tracker
from navctl.strategies import Strategy, StrategyParams
from navctl.strategies.policy import Policy

if TYPE_CHECKING:
    from navctl.controller.live.rig import Rig

log = logging.getLogger(__name__)


class RunState(StrEnum):
    IDLE = "idle"
    WAITING = "waiting"  # tracking, light off, until the live view sets the target
    RUNNING = "running"
    REACHED = "reached"
    TIMEOUT = "timeout"
    LOST = "lost"
    ABORTED = "aborted"
    FAULT = "fault"
    SAFE = "safe"


class EndOfRun(Exception):  # noqa: N818 (control flow: how a run ends, not an error)
    def __init__(self, state: RunState, reason: str) -> None:
        super().__init__(reason)
        self.state, self.reason = state, reason


@dataclass(frozen=True)
class Ending:
    """How a run ended: its state and reason; ``usage``: bad input found once the run began
    (exit 2); ``signum``: the signal (or the view's Stop, as SIGINT) that stopped it."""

    state: RunState
    reason: str
    usage: str | None = None
    signum: int | None = None


def ending_of(exc: BaseException) -> Ending:
    """How ``exc``, raised while a loop ran, ends the run (the one reading of every loop's
    exceptions); a device error, a failed recording or a bug is logged here."""
    if isinstance(exc, EndOfRun):
        return Ending(exc.state, exc.reason)
    if isinstance(exc, RunAborted):
        return Ending(RunState.ABORTED, f"stopped by {exc}", signum=exc.signum)
    if isinstance(exc, KeyboardInterrupt):  # no guard installed (a library call off the main
        return Ending(RunState.ABORTED, "stopped by SIGINT", signum=signal.SIGINT)  # thread)
    if isinstance(exc, ConfigError):
        return Ending(RunState.FAULT, str(exc), usage=str(exc))
    if isinstance(exc, HardwareError):
        log.error("device error: %s", exc)
        return Ending(RunState.FAULT, f"device error: {exc}")
    if isinstance(exc, SubscriberFailed):
        log.error("the recording failed: %s", exc, exc_info=exc.__cause__)
        return Ending(RunState.FAULT, f"recording failed: {exc}")
    log.error("the run failed: %s: %s", type(exc).__name__, exc, exc_info=exc)
    return Ending(RunState.FAULT, f"{type(exc).__name__}: {exc}")


def latency_summary(latencies_ms: list[float]) -> dict[str, float]:
    """The ticks' compute times (ms) as the summary's ``latency_ms``: p50, p99 and max (0 when
    no tick ran)."""
    lat = np.asarray(latencies_ms) if latencies_ms else np.zeros(1)
    return {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
            "max": float(lat.max())}


class LoopBase:
    """What every loop on an open rig shares: its state published to the hub, the safe point
    (a signal, or the view's Stop), and the camera's field. A loop sets ``hub``, ``control``,
    ``pixel_size_um`` and ``frame_shape`` and says what it shows (:meth:`info`)."""

    hub: Hub
    control: LiveControl | None
    pixel_size_um: float
    frame_shape: tuple[int, int] | None
    state: RunState = RunState.IDLE

    def info(self) -> RunInfo:
        raise NotImplementedError

    def _set_state(self, state: RunState) -> None:
        self.state = state
        try:
            self.hub.state(state.value, self.info())
        except SubscriberFailed as exc:  # a failing recorder: the run ends as a fault
            if state is RunState.RUNNING:
                raise
            log.error("the recording failed: %s", exc, exc_info=exc.__cause__)

    def _check_stop(self) -> None:
        """A safe point: a signal, or a stop asked for by the live view, ends the run."""
        signals.check()
        if self.control is not None and (why := self.control.stop_reason) is not None:
            raise RunAborted(signal.SIGINT, why)

    def field_um(self) -> tuple[float, float]:
        """The camera's field: the largest x and y (µm) a target may have."""
        assert self.frame_shape is not None
        height, width = self.frame_shape
        return (width - 1) * self.pixel_size_um, (height - 1) * self.pixel_size_um


@dataclass(frozen=True)
class Decider:
    """What the loop does with a detection, as one pure function of it (so replay can redo
    exactly the loop's decisions from the recorded frames)."""

    strategy: Strategy | Policy
    params: StrategyParams
    r0: np.ndarray
    r_t: np.ndarray
    pixel_size_um: float
    in_plane_p_px: float
    orientation_min_fraction: float
    target_diameter_um: float

    def decide(self, d: Detection | None) -> Decision:
        """Speed (µm/s) and why: 0 when not found, arrived, or orientation unknown."""
        if d is None or not d.found:
            return Decision(False, None, None, 0.0, d.status.value if d else "no fresh frame")
        r = np.array([d.x_px, d.y_px]) * self.pixel_size_um
        p = np.array([d.px_px, d.py_px]) / self.in_plane_p_px
        if np.hypot(*(r - self.r_t)) <= self.target_diameter_um / 2:
            return Decision(True, r, p, 0.0, "reached", reached=True)
        if float(np.hypot(*p)) < self.orientation_min_fraction:
            return Decision(True, r, p, 0.0, "orientation unknown")
        return Decision(True, r, p,
                        self.strategy.speed_one(r, p, self.r0, self.r_t, self.params), "")


@dataclass(frozen=True)
class Decision:
    found: bool
    r_um: np.ndarray | None
    p: np.ndarray | None
    speed_um_s: float
    note: str
    reached: bool = False


def check_targets(targets: list[np.ndarray], start_um: np.ndarray,
                  field_um: tuple[float, float], radius_um: float) -> None:
    """ConfigError (naming the target and what is allowed) unless every target is inside the
    camera's field and away from where the particle will be when it starts for it (the start,
    then the waypoint before). The live view's pick is checked with this too."""
    x_max, y_max = field_um
    previous = start_um
    for k, target in enumerate(targets):
        if not (np.all(np.isfinite(target)) and 0 <= target[0] <= x_max
                and 0 <= target[1] <= y_max):
            raise ConfigError(
                f"the target at ({target[0]:.1f}, {target[1]:.1f}) µm is outside the "
                f"camera's field (0..{x_max:.0f} x 0..{y_max:.0f} µm) for a start at "
                f"({start_um[0]:.1f}, {start_um[1]:.1f}) µm; choose a shorter distance or "
                "another direction")
        if np.hypot(*(target - previous)) <= radius_um:
            raise ConfigError(f"target {k + 1} is where the particle already is (within "
                              f"{radius_um:g} µm of the point before it)" if k else
                              "the target is where the particle already is (within "
                              f"{radius_um:g} µm)")
        previous = target


@dataclass
class RunResult:
    """How a run ended, with its figures of merit (the contract's ``--json`` object)."""

    outcome: RunState
    reason: str
    step_count: int = 0
    overruns: int = 0
    stale_frames: int = 0
    dropped_frames: int = 0
    elapsed_s: float = 0.0
    time_to_target_s: float | None = None
    deviation_um: float = math.nan
    energy_j_mm2: float = 0.0
    path_um: float = 0.0
    latency_ms: dict[str, float] = field(default_factory=lambda: dict.fromkeys(
        ("p50", "p99", "max"), math.nan))  # NaN (null in JSON): no tick ran
    safe_off: SafeOffReport | None = None
    record_dir: str | None = None
    start_um: tuple[float, float] | None = None
    target_um: tuple[float, float] | None = None
    usage_error: str | None = None
    signal: int | None = None
    legs: list[dict[str, Any]] | None = None
    devices: list[dict[str, Any]] = field(default_factory=list)
    #: the typed steps of the run (kept when asked for: the Python API keeps them)
    steps: list[Step] = field(default_factory=list)
    experiment: dict[str, str] = field(default_factory=dict)
    note: str = ""
    #: several particles: one object per steered particle (id, outcome, legs)
    particles: list[dict[str, Any]] | None = None

    def summary(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome.value, "reason": self.reason,
            "T_s": self.time_to_target_s, "D_um": self.deviation_um,
            "E_J_mm2": self.energy_j_mm2, "S_um": self.path_um, "steps": self.step_count,
            "overruns": self.overruns, "stale_frames": self.stale_frames,
            "dropped_frames": self.dropped_frames, "elapsed_s": self.elapsed_s,
            "latency_ms": self.latency_ms, "record_dir": self.record_dir,
            "start_um": self.start_um, "target_um": self.target_um,
            "safe_off": self.safe_off.as_dict() if self.safe_off else None,
            "devices": self.devices,
        } | ({"legs": self.legs} if self.legs is not None else {}) | (
            {"experiment": self.experiment} if self.experiment else {}) | (
            {"note": self.note} if self.note else {}) | (
            {"particles": self.particles} if self.particles is not None else {})


class ControlLoop(LoopBase):
    """One run of the closed loop on an open rig; see the module docstring. Call
    :meth:`run` once."""

    def __init__(
        self,
        rig: Rig,
        strategy: Strategy | Policy,
        params: StrategyParams,
        calibration: PropulsionCalibration,
        imaging: ImagingSettings,
        loop: LoopConfig,
        target: TargetConfig,
        hub: Hub | None = None,
        control: LiveControl | None = None,
        pick_target: bool = False,
        perf_counter: Any = time.perf_counter,
    ) -> None:
        assert rig.camera is not None and rig.illumination is not None, "an open rig"
        self.camera, self.illumination = rig.camera, rig.illumination
        self.clock, self.wait = rig.clock, rig.wait
        self.pixel_size_um = rig.pixel_size_um
        self.camera_timeout_s = rig.config.camera.timeout_s
        self.strategy, self.params, self.calibration = strategy, params, calibration
        self.config, self.target_config = loop, target
        self.perf = perf_counter
        self.hub = hub if hub is not None else Hub()
        #: the live view: its requests (stop; the targets while the run waits for them)
        self.control, self.pick_target = control, pick_target
        self.devices = rig.device_list()
        #: what the run is labelled with (the [experiment] table, the note): shown beside it
        self.notes: dict[str, str] = {}
        #: the targets of the run, in order (one, or the waypoints of a path)
        self.targets: list[np.ndarray] = []
        self.legs: list[dict[str, Any]] = []  # one per target reached or being steered to
        self._leg_merits: list[MeritAccumulator] = []
        self.frame_shape: tuple[int, int] | None = None
        self.tracker = Tracker(imaging)
        self.state = RunState.IDLE
        self.r0: np.ndarray | None = None
        self.r_t: np.ndarray | None = None
        self.merit: MeritAccumulator | None = None
        self.steps = 0
        self.energy_j_mm2 = 0.0
        self.latencies_ms: list[float] = []
        self.schedule = Schedule(self.clock, self.wait, loop.period_s, self._check_stop)
        self.frames = FreshFrames(self.camera, self.clock, loop.period_s, self.camera_timeout_s)
        self._last_seen_t = -math.inf
        self._prev_r: np.ndarray | None = None
        self._prev: tuple[float, float] | None = None  # (grab time, intensity) of the last tick
        self._decided_in_leg = 0
        self._t0 = 0.0
        self._tracker_start: tuple[float, float] | None = None

    # -- the run -----------------------------------------------------------------------------

    def run(self) -> RunResult:
        """Run to an outcome and return it. The devices stay as they are: the rig's teardown
        switches them off when the caller's ``with open_rig(...)`` block ends."""
        ending = Ending(RunState.FAULT, "not started")  # the ticks end only by raising
        self.frames = FreshFrames(self.camera, self.clock, self.config.period_s,
                                  self.camera_timeout_s)
        try:
            self._acquire()
            if self.pick_target:
                self._wait_for_targets()
            self._start_leg(0, self.r0)  # type: ignore[arg-type]
            if self.target_config.wait_for_alignment:
                self._align()
            self.illumination.arm()
            self._set_state(RunState.RUNNING)
            log.info("running: %s from %s µm to %s µm", self.strategy.name, self.r0, self.r_t)
            self._run_ticks()
        except (Exception, RunAborted, KeyboardInterrupt) as exc:
            ending = ending_of(exc)
        self._set_state(ending.state)
        return self._result(ending.state, ending.reason, ending.usage, ending.signum)

    def info(self) -> RunInfo:
        """What the live view shows beside the frame."""
        strategy = self.strategy.name
        if isinstance(self.strategy, Policy):  # the table's own name, not a long path
            strategy = f"policy {self.strategy.table.name}"
        return RunInfo(
            strategy=strategy,
            alpha0_deg=math.degrees(float(self.params.alpha0_rad))
            if self.strategy.uses_alpha0 else None,
            pixel_size_um=self.pixel_size_um,
            r0_um=(float(self.r0[0]), float(self.r0[1])) if self.r0 is not None else None,
            waypoints_um=tuple((float(t[0]), float(t[1])) for t in self.targets),
            leg=max(len(self.legs) - 1, 0), target_diameter_um=self.target_config.diameter_um,
            field_um=self.field_um() if self.frame_shape is not None else None,
            frame_shape=self.frame_shape, tracker_start_px=self._tracker_start,
            legs=tuple({k: leg[k] for k in ("r0_um", "target_um", "first_tick")}
                       for leg in self.legs),
            devices=tuple(self.devices), notes=dict(self.notes))

    def _legs_summary(self) -> list[dict[str, Any]]:
        """Per-leg T, D, E, S (T None for a leg not finished)."""
        out = []
        for k, (leg, merit) in enumerate(zip(self.legs, self._leg_merits, strict=True)):
            figures = merit.result()
            following = self.legs[k + 1]["energy_at_start"] if k + 1 < len(self.legs) \
                else self.energy_j_mm2
            out.append({"target_um": leg["target_um"], "r0_um": leg["r0_um"],
                        "T_s": leg.get("T_s"), "D_um": float(figures.deviation_um[0]),
                        "E_J_mm2": following - leg["energy_at_start"],
                        "S_um": float(figures.path_um[0])})
        return out

    def _result(self, outcome: RunState, reason: str, usage: str | None,
                aborted: int | None) -> RunResult:
        merit = combined(self._leg_merits) if self._leg_merits else None
        elapsed = (self._prev[0] - self._t0) if self._prev is not None else 0.0
        return RunResult(
            outcome, reason, step_count=self.steps, overruns=self.schedule.overruns,
            stale_frames=self.frames.stale, dropped_frames=self.camera.dropped_frames,
            elapsed_s=elapsed,
            time_to_target_s=elapsed if outcome is RunState.REACHED else None,
            deviation_um=float(merit.deviation_um[0]) if merit is not None else math.nan,
            energy_j_mm2=self.energy_j_mm2,
            path_um=float(merit.path_um[0]) if merit is not None else 0.0,
            latency_ms=latency_summary(self.latencies_ms),
            start_um=(float(self.r0[0]), float(self.r0[1])) if self.r0 is not None else None,
            target_um=(float(self.r_t[0]), float(self.r_t[1])) if self.r_t is not None
            else None,
            usage_error=usage, signal=aborted,
            legs=self._legs_summary() if len(self.targets) > 1 else None,
            devices=self.devices,
        )

    # -- start ---------------------------------------------------------------------------------

    def _pause(self, seconds: float) -> None:
        """Wait on the run's clock, stopping at once for a signal or a Stop."""
        self.wait(seconds, self._check_stop)

    def _acquire(self) -> None:
        """Find the particle; r0 is where it is, the targets follow from the config (or, with
        ``pick_target``, come from the live view)."""
        deadline = self.clock() + self.config.lost_timeout_s
        while True:
            self._check_stop()
            frame = self._fresh_frame()
            detection = self.tracker.update(frame.image) if frame is not None else None
            if detection is not None and detection.found:
                break
            if self.clock() >= deadline:
                what = detection.status.value if detection is not None else "no frames"
                raise EndOfRun(RunState.LOST, f"no particle at the start ({what}) within "
                                          f"{self.config.lost_timeout_s:g} s")
            self._pause(self.config.period_s)
        assert frame is not None
        self.r0 = np.array([detection.x_px, detection.y_px]) * self.pixel_size_um
        self.frame_shape = frame.image.shape
        self._last_seen_t = self.clock()
        if not self.pick_target:
            self._set_targets(self._configured_targets())

    def _configured_targets(self) -> list[np.ndarray]:
        assert self.r0 is not None
        tc = self.target_config
        if tc.waypoints_um:
            return [np.array(w, dtype=float) for w in tc.waypoints_um]
        if tc.position_um is not None:
            return [np.array(tc.position_um, dtype=float)]
        theta = math.radians(tc.direction_deg)
        return [self.r0 + tc.distance_um * np.array([math.cos(theta), math.sin(theta)])]

    def _set_targets(self, targets: list[np.ndarray], start: np.ndarray | None = None) -> None:
        """Check the targets (:func:`check_targets`) and keep them; ConfigError (bad input)
        otherwise. ``start``: where the particle is now (default r0)."""
        assert self.r0 is not None
        check_targets(targets, self.r0 if start is None else start, self.field_um(),
                      self.target_config.diameter_um / 2)
        self.targets = targets
        self.r_t = targets[0]

    def _wait_for_targets(self) -> None:
        """Track the particle with the light off until the live view sets the target(s): each
        offer is checked here, by the loop, and the view's request is answered with the
        verdict (accepted, or refused with the reason)."""
        assert self.control is not None
        self._set_state(RunState.WAITING)
        self.control.set_waiting(True)
        start = self.clock()
        k = 0
        where = self.r0
        assert where is not None
        while True:
            self._check_stop()
            offered = self.control.take_offer()
            if offered is not None:
                points = [np.array(t, dtype=float) for t in offered.points_um]
                try:
                    if offered.particle is not None:
                        raise ConfigError(f"particle {offered.particle}: this run steers one "
                                          "particle; its pick names none")
                    self._set_targets(points, start=where)
                except ConfigError as exc:  # refused: the request is answered with why
                    log.warning("target refused: %s", exc)
                    self.control.answer(str(exc))
                    continue
                self.r0 = where  # the run starts where the particle is now
                self.control.answer(None)
                return
            if self.clock() - start >= self.config.max_duration_s:
                raise EndOfRun(RunState.TIMEOUT, "no target was chosen within "
                                f"{self.config.max_duration_s:g} s")
            frame = self._fresh_frame()
            detection = self.tracker.update(frame.image) if frame is not None else None
            particle = ParticleStep(status=detection.status.value if detection else "no_frame",
                                    note="waiting for a target")
            if detection is not None and detection.found:
                where = np.array([detection.x_px, detection.y_px]) * self.pixel_size_um
                particle = ParticleStep(status="found", x_px=detection.x_px,
                                        y_px=detection.y_px, px_px=detection.px_px,
                                        py_px=detection.py_px, note="waiting for a target")
            self.hub.step(Step(tick=k, t_s=0.0, particles=(particle,),
                               light=self.illumination.light()),
                          frame.image if frame is not None else None)
            k += 1
            self._pause(self.config.period_s)

    def _start_leg(self, index: int, r0: np.ndarray) -> None:
        """Steer from ``r0`` (where the particle is) to target ``index``."""
        r_t = self.targets[index]
        self.r_t = r_t
        self.merit = MeritAccumulator(r0, r_t, self.config.period_s)
        self._leg_merits.append(self.merit)
        self.decider = Decider(self.strategy, self.params, r0, r_t, self.pixel_size_um,
                               self.config.in_plane_p_px, self.config.orientation_min_fraction,
                               self.target_config.diameter_um)
        self.legs.append({"r0_um": r0.tolist(), "target_um": r_t.tolist(),
                          "first_tick": self.steps, "start_t": None,
                          "energy_at_start": self.energy_j_mm2})
        self.hub.state(self.state.value, self.info())

    def _align(self) -> None:
        """Keep the beam blanked until p points at the target (the paper's start)."""
        assert self.r_t is not None
        tolerance = math.radians(self.target_config.alignment_tolerance_deg)
        deadline = self.clock() + self.target_config.alignment_timeout_s
        while self.clock() < deadline:
            self._check_stop()
            frame = self._fresh_frame()
            if frame is not None:
                d = self.tracker.update(frame.image)
                if d.found:
                    to_target = self.r_t - np.array([d.x_px, d.y_px]) * self.pixel_size_um
                    angle = math.atan2(abs(np.cross([d.px_px, d.py_px], to_target)),
                                       float(np.dot([d.px_px, d.py_px], to_target)))
                    if angle <= tolerance:
                        return
            self._pause(self.config.period_s)
        raise EndOfRun(RunState.TIMEOUT, "p did not point at the target within "
                                     f"{self.target_config.alignment_timeout_s:g} s")

    # -- ticks ---------------------------------------------------------------------------------

    def _run_ticks(self) -> None:
        last = self.tracker.last  # where the window is as the ticks begin: replay starts there
        self._tracker_start = (float(last[0]), float(last[1])) if last else None
        self.hub.state(self.state.value, self.info())
        for k, deadline in self.schedule.ticks():
            self._t0 = self.schedule.t0
            ended = self._tick(k, deadline)
            if ended is not None:
                # raised here, not kept in a variable: an exception held by a frame on its
                # own traceback is a reference cycle that keeps the whole run in memory
                raise EndOfRun(*ended)

    def _fresh_frame(self) -> Frame | None:
        return self.frames.grab()

    def _tick(self, k: int, deadline: float) -> tuple[RunState, str] | None:
        """One tick; how the run ends, if it ends with this tick."""
        assert self.r0 is not None and self.r_t is not None and self.merit is not None
        start = self.perf()
        t_start = self.clock()
        frame = self._fresh_frame()
        t_grab = self.clock()
        p_grab = self.perf()
        if self._prev is not None:  # the light of the last tick shone until now
            self.energy_j_mm2 += self._prev[1] * (t_grab - self._prev[0])
        detection = self.tracker.update(frame.image) if frame is not None else None
        window = self.tracker.window if frame is not None else None
        t_analysis = self.clock()
        p_analysis = self.perf()
        decision = self.decider.decide(detection)
        self._decided_in_leg = len(self.legs) - 1  # recorded: replay decides with that leg's
        r_t, merit = self.r_t, self.merit  # the leg decided in (a waypoint moves them on)
        r, speed, note = decision.r_um, decision.speed_um_s, decision.note
        end: tuple[RunState, str] | None = None
        if decision.found:
            assert r is not None
            self._last_seen_t = t_grab
            if self._prev_r is not None:
                self.merit.add_step(self._prev_r, r, 0.0)
            self._prev_r = r
            if decision.reached:
                leg = len(self.legs) - 1
                self.legs[leg]["T_s"] = t_grab - self._t0 - (self.legs[leg]["start_t"] or 0.0)
                if leg + 1 < len(self.targets):  # a waypoint: on to the next
                    self._start_leg(leg + 1, r)
                    self.legs[-1]["start_t"] = t_grab - self._t0
                    note = f"waypoint {leg + 1} reached"
                else:
                    end = (RunState.REACHED, "inside the target circle" if leg == 0 else
                           f"the last of {leg + 1} waypoints reached")
        elif t_grab - self._last_seen_t >= self.config.lost_timeout_s:
            end = (RunState.LOST, f"particle not seen for "
                                  f"{t_grab - self._last_seen_t:.1f} s ({note})")
        intensity = float(self.calibration.intensity_w_mm2(speed))  # refuses NaN/negative
        t_decision = self.clock()
        p_decision = self.perf()
        commanded = self.illumination.set_intensity_w_mm2(intensity)
        self.illumination.check()
        t_actuation = self.clock()
        p_actuation = self.perf()
        self.latencies_ms.append((p_actuation - start) * 1e3)
        stage_ms = {name: round((b - a) * 1e3, 4) for name, a, b in (
            ("grab", start, p_grab), ("analysis", p_grab, p_analysis),
            ("decision", p_analysis, p_decision), ("actuation", p_decision, p_actuation))}
        self._prev = (t_grab, commanded)
        self.steps += 1
        elapsed = t_grab - self._t0
        if end is None and elapsed >= self.config.max_duration_s:
            end = (RunState.TIMEOUT, f"time limit of {self.config.max_duration_s:g} s")
        particle = _particle_step(detection, window, decision, speed, note,
                                  self._decided_in_leg, r_t, merit)
        step = Step(tick=k, t_s=elapsed, particles=(particle,), intensity_w_mm2=commanded,
                    times={"t_deadline": deadline, "t_start": t_start, "t_grab": t_grab,
                           "t_analysis": t_analysis, "t_decision": t_decision,
                           "t_actuation": t_actuation},
                    frame_index=frame.index if frame is not None else None,
                    compute_ms=self.latencies_ms[-1], stage_ms=stage_ms,
                    overruns=self.schedule.overruns, light=self.illumination.light())
        self.hub.step(step, frame.image if frame is not None else None)
        return end


def _particle_step(d: Detection | None, window: tuple[int, int, int, int] | None,
                   decision: Decision, speed: float, note: str, leg: int, r_t: np.ndarray,
                   merit: MeritAccumulator) -> ParticleStep:
    """The particle's part of a tick's step."""
    seen: dict[str, Any] = {}
    if decision.r_um is not None and decision.p is not None:
        r, p = decision.r_um, decision.p
        seen = {"target_um": (float(r_t[0]), float(r_t[1])), "x_um": float(r[0]),
                "y_um": float(r[1]), "p_x": float(p[0]), "p_y": float(p[1]),
                "distance_um": float(np.hypot(*(r - r_t))),
                "deviation_um": float(merit.deviation_um(r))}
    return ParticleStep(
        status=d.status.value if d is not None else "no_frame",
        x_px=d.x_px if d is not None else None, y_px=d.y_px if d is not None else None,
        px_px=d.px_px if d is not None else None, py_px=d.py_px if d is not None else None,
        window=window, v_um_s=speed, note=note, leg=leg, **seen)

