"""The closed loop for several particles: every period, one frame -> every particle with its id
-> a decision per particle -> one spot set.

States as the one-particle loop's (:mod:`navctl.controller.live.loop`)::

    IDLE --start--> RUNNING --> REACHED | TIMEOUT | LOST | ABORTED | FAULT --teardown--> SAFE

Start: every particle of the frame is found and given an id
(:class:`~navctl.imaging.multitracker.MultiTracker`); the loop steers the first
``[many] particles`` of them by id (``all``: every one found), and waits up to
``lost_timeout_s`` for as many. Each steered particle gets its own leg: a target from
``[target] per_particle_um`` (the i-th steered particle, the i-th point), or with
``pick_target`` from the live view (the run waits, dark, state ``waiting``, until every
steered particle has a target picked for it: each pick names its particle's id; re-picking
replaces), else from the :class:`LegPlanner`
(:func:`~navctl.controller.live.many.targets.next_target`: l ahead in the direction its p
points, or the nearest direction that keeps the leg in the field and clear of the other legs
and particles). Then the light is armed, in spot mode (one spot per steered
particle, :meth:`~navctl.hardware.illumination.Illumination.set_spots`), and the ticks run on
the deadline schedule the one-particle loop uses.

One tick: grab the newest frame -> link every particle -> for each steered particle with a leg
in progress, its own :class:`~navctl.controller.live.loop.Decider` (the same pure function as
the one-particle loop's: 0 when not seen, orientation unknown or arrived) -> the proximity
rule (:func:`~navctl.controller.live.many.proximity.blank_converging`) -> calibration -> one
spot set (a spot at each driven particle's position) -> the typed step, one
:class:`~navctl.controller.live.steps.ParticleStep` per steered particle, to the
subscribers.

A leg ends on its own: ``reached`` (inside its target circle), ``timeout`` (longer than
``loop.max_duration_s``) or ``lost`` (its particle not located for ``lost_timeout_s``:
touching another (MERGED) or cut by the edge counts as located, though it is not driven then;
the particle is then steered no more, and the others go on; in a campaign a particle found
that no one steers takes its place). After a leg ends the planner
may give the particle another (a campaign does, a run does not). The run ends when no leg is
in progress and the planner gives no more: REACHED when every leg arrived, else TIMEOUT or
LOST (the worst of them: lost > timeout). A particle not seen blanks its spot at once.

Energy: a leg's E is the time-integral of the intensity its particle got (the spot's time
average, as the spot plan delivered it) from the leg's start to its end.

The loop borrows an open rig and never switches a device off: the rig's teardown does, for
every exit path, in spot mode as in the homogeneous one. Signals are polled at the safe points.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from navctl.controller.config import LoopConfig, ManyConfig, TargetConfig
from navctl.controller.live.control import LiveControl, Offer
from navctl.controller.live.events import Hub, RunInfo
from navctl.controller.live.loop import (
    Decider,
    Ending,
    EndOfRun,
    LoopBase,
    RunResult,
    RunState,
    check_targets,
    ending_of,
    latency_summary,
)
from navctl.controller.live.many.proximity import blank_converging
from navctl.controller.live.many.targets import Segment, next_target
from navctl.controller.live.steps import ParticleStep, Step
from navctl.controller.live.ticks import FreshFrames, Schedule
from navctl.controller.merit import MeritAccumulator
from navctl.controller.signals import RunAborted
from navctl.hardware.calibration import PropulsionCalibration
from navctl.hardware.errors import ConfigError
from navctl.hardware.illumination import SpotTarget
from navctl.imaging import Detection, ImagingSettings, Status
from navctl.imaging.multitracker import MultiTracker
from navctl.strategies import Strategy, StrategyParams
from navctl.strategies.policy import Policy

if TYPE_CHECKING:
    from navctl.controller.live.rig import Rig

log = logging.getLogger(__name__)

#: How a leg ends (the outcomes of a leg and of a campaign's legs.jsonl).
LEG_OUTCOMES = ("reached", "timeout", "lost")


@dataclass
class Leg:
    """One leg of one particle: from r0 to its target (µm), started at ``started_s`` (run
    time); ``outcome`` None while in progress."""

    particle: int
    number: int  # the leg's number in the run (0, 1, ... in the order legs start)
    r0_um: np.ndarray
    target_um: np.ndarray
    started_s: float
    decider: Decider
    merit: MeritAccumulator
    energy_j_mm2: float = 0.0
    outcome: str | None = None
    ended_s: float | None = None
    reason: str = ""

    @property
    def segment(self) -> Segment:
        return self.r0_um, self.target_um

    def as_dict(self) -> dict[str, Any]:
        """The leg's figures: T (reached only), D (rms deviation from its line), E, S."""
        figures = self.merit.result()
        elapsed = None if self.ended_s is None else self.ended_s - self.started_s
        return {"leg": self.number, "outcome": self.outcome, "reason": self.reason,
                "r0_um": [float(v) for v in self.r0_um],
                "target_um": [float(v) for v in self.target_um],
                "started_s": self.started_s, "ended_s": self.ended_s,
                "T_s": elapsed if self.outcome == "reached" else None,
                "D_um": float(figures.deviation_um[0]), "E_J_mm2": self.energy_j_mm2,
                "S_um": float(figures.path_um[0])}


@dataclass
class Steered:
    """A particle the loop steers: its track's id, its legs, and what it was last seen as."""

    id: int
    index: int  # its place among the steered (0 .. N-1, by id at the start)
    last_seen_s: float
    r_um: np.ndarray
    p: np.ndarray
    legs: list[Leg] = field(default_factory=list)
    dropped: bool = False  # lost, or no leg could start for too long: steered no more
    prev_r: np.ndarray | None = None
    #: since when (run time) it has been waiting for a leg that may start (None: not waiting)
    waiting_since_s: float | None = None

    @property
    def leg(self) -> Leg | None:
        """The leg in progress, if any."""
        return self.legs[-1] if self.legs and self.legs[-1].outcome is None else None


class LegPlanner:
    """Where each steered particle's legs go, and how many there are.

    ``legs_per_particle``: legs a particle gets (a run: 1; None: as many as fit, a campaign's);
    ``total_legs``: legs the run starts at most (a campaign's remaining legs; None: no bound);
    ``fixed_um``: the first leg's target of the i-th steered particle (``[target]
    per_particle_um``); ``on_leg_end``: called with each leg as it ends (a campaign's leg log).
    """

    def __init__(self, distance_um: float, many: ManyConfig, *,
                 legs_per_particle: int | None = 1, total_legs: int | None = None,
                 fixed_um: Sequence[tuple[float, float]] | None = None,
                 on_leg_end: Callable[[Steered, Leg], None] | None = None,
                 counted: tuple[int, int] | None = None) -> None:
        self.distance_um, self.many = distance_um, many
        self.legs_per_particle, self.total_legs = legs_per_particle, total_legs
        self.fixed_um = [np.array(t, dtype=float) for t in fixed_um or ()]
        self.on_leg_end = on_leg_end
        #: a campaign's (legs complete before this session, legs wanted): the view's count
        self.counted = counted
        self.started = 0

    def may_start(self, particle: Steered) -> bool:
        """Whether the particle may begin another leg."""
        if particle.dropped:
            return False
        if self.total_legs is not None and self.started >= self.total_legs:
            return False
        return self.legs_per_particle is None or len(particle.legs) < self.legs_per_particle

    def target(self, particle: Steered, field_um: tuple[float, float],
               legs: Sequence[Segment], others_um: Sequence[np.ndarray]) -> np.ndarray | None:
        """The particle's next target, or None when none fits now (it waits, blanked): a
        leg l ahead of it waits until the particle is in the plane (``start_in_plane``)."""
        if not particle.legs and particle.index < len(self.fixed_um):
            return self.fixed_um[particle.index]
        if float(np.hypot(*particle.p)) < self.many.start_in_plane:
            return None
        return next_target(particle.r_um, particle.p, self.distance_um, field_um,
                           self.many.margin_um, self.many.clearance_um, legs, others_um,
                           self.many.max_turn_deg)


class ManyLoop(LoopBase):
    """One run steering several particles on an open rig in spot mode; see the module
    docstring. Call :meth:`run` once."""

    def __init__(self, rig: Rig, strategy: Strategy | Policy, params: StrategyParams,
                 calibration: PropulsionCalibration, imaging: ImagingSettings,
                 loop: LoopConfig, target: TargetConfig, many: ManyConfig,
                 planner: LegPlanner, hub: Hub | None = None,
                 control: LiveControl | None = None, spot_limit: int | None = None,
                 pick_target: bool = False,
                 perf_counter: Callable[[], float] = time.perf_counter) -> None:
        assert rig.camera is not None and rig.illumination is not None, "an open rig"
        self.rig = rig
        self.camera, self.illumination = rig.camera, rig.illumination
        self.clock, self.wait = rig.clock, rig.wait
        self.pixel_size_um = rig.pixel_size_um
        self.strategy, self.params, self.calibration = strategy, params, calibration
        self.config, self.target_config, self.many = loop, target, many
        self.planner = planner
        #: the most spots one cycle holds (the AOD's hops): the most particles steered
        self.spot_limit = spot_limit
        self.hub = hub if hub is not None else Hub()
        self.control = control
        assert control is not None or not pick_target, "picks come through a LiveControl"
        self.pick_target = pick_target
        self.perf = perf_counter
        self.devices = rig.device_list()
        self.notes: dict[str, str] = {}
        # a track is kept as long as its particle may be unseen before its leg is lost
        keep = max(1, math.ceil(loop.lost_timeout_s / loop.period_s) + 1)
        self.tracker = MultiTracker(imaging, keep_frames=keep)
        self.steered: list[Steered] = []
        self.state = RunState.IDLE
        self.steps = 0
        self.frame_shape: tuple[int, int] | None = None
        self.latencies_ms: list[float] = []
        self.schedule = Schedule(self.clock, self.wait, loop.period_s, self._check_stop)
        self.frames = FreshFrames(self.camera, self.clock, loop.period_s,
                                  rig.config.camera.timeout_s)
        self._prev: tuple[float, dict[int, float]] | None = None  # grab time, intensity by id
        self._t0 = 0.0
        self._elapsed = 0.0
        self.blanked_by_rule = 0  # particle-ticks the proximity rule blanked
        self.scaled_ticks = 0  # ticks whose spot set did not fit and was scaled down

    # -- the run -----------------------------------------------------------------------------

    def run(self) -> RunResult:
        """Run to an outcome and return it (the rig's teardown switches the light off)."""
        ending = Ending(RunState.FAULT, "not started")  # the ticks end only by raising
        self.frames = FreshFrames(self.camera, self.clock, self.config.period_s,
                                  self.rig.config.camera.timeout_s)  # the camera as it is now
        try:
            self._acquire()
            if self.pick_target:
                self._wait_for_picks()
            self._begin()
            self.illumination.arm()
            self._set_state(RunState.RUNNING)
            log.info("running: %s, %d particles: %s", self.strategy.name, len(self.steered),
                     ", ".join(f"{s.id}: {leg.r0_um.round(1).tolist()} -> "
                               f"{leg.target_um.round(1).tolist()} µm"
                               for s in self.steered if (leg := s.leg) is not None))
            self._run_ticks()
        except (Exception, RunAborted, KeyboardInterrupt) as exc:
            ending = ending_of(exc)
        self._set_state(ending.state)
        return self._result(ending.state, ending.reason, ending.usage, ending.signum)

    def info(self) -> RunInfo:
        """What the view shows beside the frame (no single start: the particles' legs are in
        the steps)."""
        return RunInfo(
            strategy=self.strategy.name if not isinstance(self.strategy, Policy)
            else f"policy {self.strategy.table.name}",
            alpha0_deg=math.degrees(float(self.params.alpha0_rad))
            if self.strategy.uses_alpha0 else None,
            pixel_size_um=self.pixel_size_um,
            target_diameter_um=self.target_config.diameter_um,
            field_um=self.field_um() if self.frame_shape is not None else None,
            frame_shape=self.frame_shape, devices=tuple(self.devices),
            notes=dict(self.notes) | self._count())

    def _count(self) -> dict[str, str]:
        """The legs so far, for the panel: this run's, or a campaign's."""
        planner = self.planner
        ended = sum(1 for s in self.steered for leg in s.legs if leg.outcome is not None)
        if planner.counted is not None:
            before, wanted = planner.counted
            return {"legs": f"{before + ended} of {wanted} complete"}
        return {"legs": f"{ended} of {sum(len(s.legs) for s in self.steered)} ended"}

    def particles_summary(self) -> list[dict[str, Any]]:
        """Per steered particle: its id, how its last leg ended, and every leg's figures."""
        out = []
        for s in self.steered:
            legs = [leg.as_dict() for leg in s.legs]
            last = s.legs[-1].outcome if s.legs else None
            out.append({"id": s.id, "outcome": last or "no leg", "legs": legs})
        return out

    def _result(self, outcome: RunState, reason: str, usage: str | None,
                aborted: int | None) -> RunResult:
        particles = self.particles_summary()
        legs = [leg for p in particles for leg in p["legs"]]  # each leg's figures, once
        done = [leg for leg in legs if leg["outcome"] is not None]
        arrived = [leg["T_s"] for leg in done if leg["outcome"] == "reached"]

        def mean(values: list[Any]) -> float:
            return float(np.mean(values)) if values else math.nan

        return RunResult(
            outcome, reason, step_count=self.steps, overruns=self.schedule.overruns,
            stale_frames=self.frames.stale, dropped_frames=self.camera.dropped_frames,
            elapsed_s=self._elapsed,
            time_to_target_s=mean(arrived) if arrived and len(arrived) == len(legs) else None,
            deviation_um=mean([leg["D_um"] for leg in done]),
            energy_j_mm2=float(sum(leg["E_J_mm2"] for leg in legs)),
            path_um=float(sum(leg["S_um"] for leg in legs)),
            latency_ms=latency_summary(self.latencies_ms),
            usage_error=usage, signal=aborted, devices=self.devices, particles=particles)

    # -- start ---------------------------------------------------------------------------------

    def _acquire(self) -> None:
        """Find the particles (as many as asked, or every one with ``all``, within
        ``lost_timeout_s``) and start each one's first leg."""
        wanted = self.many.particles
        limit = self.spot_limit
        if limit is not None and wanted != "all" and int(wanted) > limit:
            raise ConfigError(f"many.particles = {wanted}: a spot cycle of "
                              f"{self.rig.config.spots.cycle_s:g} s holds at most {limit} "
                              "spots (the AOD's hops); steer fewer, or lengthen spots.cycle_s")
        deadline = self.clock() + self.config.lost_timeout_s
        found: list[tuple[int, Detection]] = []
        while True:
            self._check_stop()
            frame = self.frames.grab()
            if frame is not None:
                self.frame_shape = frame.image.shape[:2]
                tracked = self.tracker.update(frame.image)
                found = [(t.id, t.detection) for t in tracked if t.detection.found]
                if found and (wanted == "all" or len(found) >= wanted):
                    break
            if self.clock() >= deadline:
                if found:
                    log.warning("%d of %s particles found at the start; steering those",
                                len(found), wanted)
                    break
                raise EndOfRun(RunState.LOST, "no particle at the start within "
                                          f"{self.config.lost_timeout_s:g} s")
            self.wait(self.config.period_s, self._check_stop)
        chosen = sorted(found)[: None if wanted == "all" else int(wanted)]
        if limit is not None and len(chosen) > limit:
            log.warning("%d particles found; a spot cycle holds %d: steering the first %d",
                        len(chosen), limit, limit)
            chosen = chosen[:limit]
        now = self.clock()
        for index, (track_id, d) in enumerate(chosen):
            r, p = self._position(d)
            self.steered.append(Steered(track_id, index, now, r, p))

    def _begin(self) -> None:
        """Start every steered particle's first leg (its fixed target: configured or picked;
        else the planner's)."""
        fixed = self.planner.fixed_um
        if fixed and not self.pick_target:  # picks were checked as they came
            if len(fixed) < len(self.steered):
                raise ConfigError(f"target.per_particle_um gives {len(fixed)} targets for "
                                  f"{len(self.steered)} particles; give one each")
            for s in self.steered:
                check_targets([fixed[s.index]], s.r_um, self.field_um(),
                              self.target_config.diameter_um / 2)
        for s in self.steered:
            self._start_leg(s, 0.0)
        if not any(s.leg for s in self.steered) and not any(
                float(np.hypot(*s.p)) < self.many.start_in_plane for s in self.steered):
            raise EndOfRun(RunState.TIMEOUT, "no leg fits in the field for any particle "
                                         f"(distance {self.planner.distance_um:g} µm)")

    def _wait_for_picks(self) -> None:
        """Track every particle with the light off until the live view has picked a target
        for each steered one (each offer checked here and answered: accepted, or refused with
        the reason); the picks become the first legs' targets."""
        assert self.control is not None
        self._set_state(RunState.WAITING)
        self.control.set_waiting(True)
        picked: dict[int, np.ndarray] = {}
        start = self.clock()
        k = 0

        def missing() -> list[int]:
            return [s.id for s in self.steered if not s.dropped and s.id not in picked]

        while missing():
            self._check_stop()
            if (offer := self.control.take_offer()) is not None:
                try:
                    particle, target = self._checked_pick(offer, picked)
                except ConfigError as exc:
                    log.warning("target refused: %s", exc)
                    self.control.answer(str(exc))
                    continue
                picked[particle] = target
                log.info("particle %d: target (%.1f, %.1f) µm picked", particle, *target)
                self.control.answer(None, done=not missing())
                continue
            if self.clock() - start >= self.config.max_duration_s:
                raise EndOfRun(RunState.TIMEOUT, "no target was picked for particle(s) "
                               f"{', '.join(map(str, missing()))} within "
                               f"{self.config.max_duration_s:g} s")
            self._publish_waiting(k, picked)
            self._drop_unseen()
            k += 1
            self.wait(self.config.period_s, self._check_stop)
        self.control.set_waiting(False)  # the last one picked, or the last unpicked one lost
        self.planner.fixed_um = [picked.get(s.id, s.r_um) for s in self.steered]

    def _drop_unseen(self) -> None:
        """While the run waits: a steered particle not located for ``lost_timeout_s`` is lost
        before its leg (steered no more, its pick refused); when every one is, the run ends
        lost, and the light was never armed."""
        now = self.clock()
        for s in self.steered:
            if not s.dropped and now - s.last_seen_s >= self.config.lost_timeout_s:
                s.dropped = True
                log.warning("particle %d lost while the run waited for targets (not seen for "
                            "%.1f s): steered no more", s.id, now - s.last_seen_s)
        if all(s.dropped for s in self.steered):
            raise EndOfRun(RunState.LOST, "every particle was lost while the run waited for "
                           f"targets (not seen for {self.config.lost_timeout_s:g} s)")

    def _checked_pick(self, offer: Offer, picked: dict[int, np.ndarray]
                      ) -> tuple[int, np.ndarray]:
        """The particle and target of a pick, or ConfigError saying why not."""
        ids = [s.id for s in self.steered]
        steered = ", ".join(map(str, ids))
        particle = offer.particle
        if particle is None:
            if len(ids) > 1:
                raise ConfigError(f"name the particle: this run steers {len(ids)} (ids "
                                  f"{steered}); a pick is {{\"particle\": ID, \"x_um\": X, "
                                  "\"y_um\": Y}")
            particle = ids[0]
        if particle not in ids:
            raise ConfigError(f"particle {particle} is not steered in this run (ids {steered})")
        s = self.steered[ids.index(particle)]
        if s.dropped:
            raise ConfigError(f"particle {particle} was lost while the run waited (not seen "
                              f"for {self.config.lost_timeout_s:g} s): it is steered no more")
        if len(offer.points_um) != 1:
            raise ConfigError(f"particle {particle}: one target per particle (waypoints steer "
                              "a run of one particle)")
        target = np.array(offer.points_um[0], dtype=float)
        width, height = self.field_um()
        if not (0 <= target[0] <= width and 0 <= target[1] <= height):
            raise ConfigError(f"particle {particle}: the target at ({target[0]:.1f}, "
                              f"{target[1]:.1f}) µm is outside the camera's field (0..{width:.0f}"
                              f" x 0..{height:.0f} µm)")
        radius = self.target_config.diameter_um / 2
        try:
            check_targets([target], s.r_um, self.field_um(), radius)
        except ConfigError as exc:
            raise ConfigError(f"particle {particle}: {exc}") from None
        for other, there in picked.items():
            if other != particle and float(np.hypot(*(target - there))) < 2 * radius:
                raise ConfigError(f"particle {particle}: the target overlaps particle "
                                  f"{other}'s (centres closer than "
                                  f"{self.target_config.diameter_um:g} µm)")
        return particle, target

    def _publish_waiting(self, k: int, picked: dict[int, np.ndarray]) -> None:
        """One frame to the view while the run waits: every steered particle where it is now,
        with the target picked for it so far (the light is off)."""
        frame = self.frames.grab()
        seen = {t.id: t.detection for t in self.tracker.update(frame.image)} \
            if frame is not None else {}
        particles = []
        now = self.clock()
        for s in self.steered:
            d = seen.get(s.id)
            target = picked.get(s.id)
            if d is not None and _located(d):
                s.last_seen_s = now
            if d is not None and d.found:
                s.r_um, s.p = self._position(d)
            # where it is (or, unseen, was last seen: x_um without x_px), and its pick
            where: dict[str, Any] = {"x_um": float(s.r_um[0]), "y_um": float(s.r_um[1]),
                                     "p_x": float(s.p[0]), "p_y": float(s.p[1])}
            if d is not None and d.found:
                where |= {"x_px": d.x_px, "y_px": d.y_px, "px_px": d.px_px, "py_px": d.py_px}
            if target is not None:
                where |= {"target_um": (float(target[0]), float(target[1])),
                          "r0_um": (float(s.r_um[0]), float(s.r_um[1]))}
            note = "lost while waiting" if s.dropped else \
                "target picked" if target is not None else "waiting for a target"
            particles.append(ParticleStep(
                id=s.id, status=d.status.value if d is not None else "no_frame", note=note,
                **where))
        self.hub.step(Step(tick=k, t_s=0.0, particles=tuple(particles),
                           light=self.illumination.light()),
                      frame.image if frame is not None else None)

    def _position(self, d: Detection) -> tuple[np.ndarray, np.ndarray]:
        r = np.array([d.x_px, d.y_px]) * self.pixel_size_um
        p = np.array([d.px_px, d.py_px]) / self.config.in_plane_p_px
        return r, p

    def _start_leg(self, s: Steered, now_s: float) -> None:
        """Give ``s`` its next leg if the planner has one that fits."""
        if not self.planner.may_start(s):
            return
        others = [o for o in self.steered if o is not s and not o.dropped]
        legs = [leg.segment for o in others if (leg := o.leg) is not None]
        target = self.planner.target(s, self.field_um(), legs, [o.r_um for o in others])
        if target is None:
            return
        r0 = s.r_um.copy()
        decider = Decider(self.strategy, self.params, r0, target, self.pixel_size_um,
                          self.config.in_plane_p_px, self.config.orientation_min_fraction,
                          self.target_config.diameter_um)
        number = self.planner.started
        self.planner.started += 1
        s.legs.append(Leg(s.id, number, r0, np.asarray(target, float), now_s, decider,
                          MeritAccumulator(r0, target, self.config.period_s)))
        s.prev_r = r0

    def _end_leg(self, s: Steered, outcome: str, now_s: float, reason: str) -> None:
        leg = s.leg
        assert leg is not None
        leg.outcome, leg.ended_s, leg.reason = outcome, now_s, reason
        log.info("particle %d, leg %d: %s (%s)", s.id, leg.number, outcome, reason)
        if outcome == "lost":
            s.dropped = True
        if self.planner.on_leg_end is not None:
            self.planner.on_leg_end(s, leg)
        self.hub.state(self.state.value, self.info())  # the legs' count and the new leg

    # -- ticks ---------------------------------------------------------------------------------

    def _run_ticks(self) -> None:
        for k, deadline in self.schedule.ticks():
            self._t0 = self.schedule.t0
            ended = self._tick(k, deadline)
            if ended is not None:
                raise EndOfRun(*ended)

    def _tick(self, k: int, deadline: float) -> tuple[RunState, str] | None:
        start = self.perf()
        t_start = self.clock()
        frame = self.frames.grab()
        t_grab = self.clock()
        p_grab = self.perf()
        now_s = t_grab - self._t0
        if self._prev is not None:  # each particle's light of the last tick shone until now
            dt = t_grab - self._prev[0]
            for s in self.steered:
                if (leg := s.leg) is not None:
                    leg.energy_j_mm2 += self._prev[1].get(s.id, 0.0) * dt
        if frame is not None:
            seen = {t.id: t.detection for t in self.tracker.update(frame.image)}
        else:
            self.tracker.skip()
            seen = {}
        t_analysis = self.clock()
        p_analysis = self.perf()

        if self.planner.legs_per_particle is None:  # a campaign: a lost one's place is taken
            self._adopt(seen, t_grab)
        rows = [self._decide(s, seen.get(s.id), t_grab, now_s) for s in self.steered
                if not (s.dropped and s.leg is None)]  # lost earlier: no longer in the steps

        ids = [s.id for s, *_ in rows]
        speeds, blanked = blank_converging(
            ids, [s.r_um for s, *_ in rows], [s.p for s, *_ in rows],
            [speed for *_, speed, _ in rows], self.many.min_separation_um)
        self.blanked_by_rule += len(blanked)
        intensities = self.calibration.intensity_w_mm2(speeds)  # refuses NaN / negative
        spots = [SpotTarget(float(d.x_px), float(d.y_px), float(i))
                 for (s, d, *_), i in zip(rows, intensities, strict=True)
                 if d is not None and d.found and i > 0]
        at = [s.id for (s, d, *_), i in zip(rows, intensities, strict=True)
              if d is not None and d.found and i > 0]
        t_decision = self.clock()
        p_decision = self.perf()
        plan = self.illumination.set_spots(spots)
        self.illumination.check()
        t_actuation = self.clock()
        p_actuation = self.perf()
        if plan.scale < 1.0:
            self.scaled_ticks += 1
            log.warning("tick %d: the spot set did not fit; every spot scaled by %.3f", k,
                        plan.scale)
        got = dict(zip(at, (float(v) for v in plan.achieved_w_mm2), strict=True))
        self._prev = (t_grab, got)
        self.latencies_ms.append((p_actuation - start) * 1e3)
        self.steps += 1
        self._elapsed = now_s

        particles = tuple(
            _particle_step(s, d, float(v), note + (" (proximity rule)" if s.id in blanked
                                                    else ""), got.get(s.id, 0.0))
            for (s, d, _, note), v in zip(rows, speeds, strict=True))
        stage_ms = {name: round((b - a) * 1e3, 4) for name, a, b in (
            ("grab", start, p_grab), ("analysis", p_grab, p_analysis),
            ("decision", p_analysis, p_decision), ("actuation", p_decision, p_actuation))}
        step = Step(tick=k, t_s=now_s, particles=particles,
                    intensity_w_mm2=max(got.values(), default=0.0),
                    times={"t_deadline": deadline, "t_start": t_start, "t_grab": t_grab,
                           "t_analysis": t_analysis, "t_decision": t_decision,
                           "t_actuation": t_actuation},
                    frame_index=frame.index if frame is not None else None,
                    compute_ms=self.latencies_ms[-1], stage_ms=stage_ms,
                    overruns=self.schedule.overruns, light=self.illumination.light(),
                    spots=plan.as_dict())
        self.hub.step(step, frame.image if frame is not None else None)
        return self._ended()

    def _decide(self, s: Steered, d: Detection | None, t_grab: float,
                now_s: float) -> tuple[Steered, Detection | None, float, str]:
        """One steered particle's part of a tick: where it is, its leg's decision (speed,
        note), and the leg's end (reached, lost, timeout) or, between legs, the next leg."""
        leg = s.leg
        if d is not None and d.found:
            s.r_um, s.p = self._position(d)
        if d is not None and _located(d):  # touching or at the edge: there, not lost
            s.last_seen_s = t_grab
        if leg is None:  # between legs (a campaign's), or dropped, or done
            if not s.dropped and d is not None and d.found:
                self._start_leg(s, now_s)
            self._waited(s, now_s)
            return s, d, 0.0, "lost" if s.dropped else "no leg"
        decision = leg.decider.decide(d)
        note = decision.note
        if decision.found:
            assert decision.r_um is not None
            if s.prev_r is not None:
                leg.merit.add_step(s.prev_r, decision.r_um, 0.0)
            s.prev_r = decision.r_um
        speed = decision.speed_um_s
        if decision.reached:
            self._end_leg(s, "reached", now_s, "inside the target circle")
        elif t_grab - s.last_seen_s >= self.config.lost_timeout_s:
            self._end_leg(s, "lost", now_s, f"not seen for {t_grab - s.last_seen_s:.1f} s")
            speed, note = 0.0, "lost"
        elif now_s - leg.started_s >= self.config.max_duration_s:
            self._end_leg(s, "timeout", now_s, f"time limit of {self.config.max_duration_s:g} s")
            speed, note = 0.0, "timeout"
        return s, d, speed, note

    def _waited(self, s: Steered, now_s: float) -> None:
        """A particle that waits for a leg (not in the plane, no direction fits) longer than
        a leg's time limit is steered no more: a campaign must not wait all night for one
        particle stuck tilted on the glass."""
        if s.leg is not None or s.dropped or not self.planner.may_start(s):
            s.waiting_since_s = None
            return
        if s.waiting_since_s is None:
            s.waiting_since_s = now_s
        elif now_s - s.waiting_since_s >= self.config.max_duration_s:
            s.dropped = True
            log.warning("particle %d: no leg could start within %g s (not in the plane, or "
                        "no direction fits): steered no more", s.id, self.config.max_duration_s)

    def _adopt(self, seen: dict[int, Detection], now: float) -> None:
        """A campaign steers as many particles as it asked for: a particle found that no one
        steers (one that came back into the field, or a newcomer) takes a lost one's place."""
        steering = sum(not s.dropped for s in self.steered)
        wanted = self.many.particles
        room = (10**9 if wanted == "all" else int(wanted)) - steering
        if self.spot_limit is not None:
            room = min(room, self.spot_limit - steering)
        if room <= 0:
            return
        known = {s.id for s in self.steered}
        for track_id in sorted(seen):
            d = seen[track_id]
            if room <= 0:
                break
            if track_id in known or not d.found:
                continue
            r, p = self._position(d)
            self.steered.append(Steered(track_id, len(self.steered), now, r, p))
            log.info("particle %d is steered now (in a lost one's place)", track_id)
            room -= 1

    def _ended(self) -> tuple[RunState, str] | None:
        """How the run ends, once no leg is in progress and none can start."""
        if any(s.leg is not None for s in self.steered):
            return None
        if any(self.planner.may_start(s) for s in self.steered):
            return None  # a particle waits for a leg that fits
        outcomes = [leg.outcome for s in self.steered for leg in s.legs]
        n = len(outcomes)
        if not n:
            return RunState.TIMEOUT, ("no leg could start within "
                                      f"{self.config.max_duration_s:g} s (no particle in the "
                                      "plane, or no direction that fits)")
        if "lost" in outcomes:
            lost = outcomes.count("lost")
            return RunState.LOST, f"{lost} of {n} legs lost (particle not seen for " \
                                  f"{self.config.lost_timeout_s:g} s)"
        if "timeout" in outcomes:
            return RunState.TIMEOUT, f"{outcomes.count('timeout')} of {n} legs reached the " \
                                     f"time limit of {self.config.max_duration_s:g} s"
        return RunState.REACHED, f"all {n} legs inside their target circles"


def _located(d: Detection) -> bool:
    """The particle is there, if not cleanly seen: found, or one of a touching pair (MERGED),
    or cut by the frame's edge (EDGE): its leg is not lost, though it is not driven."""
    return d.status in (Status.FOUND, Status.MERGED, Status.EDGE) and math.isfinite(d.x_px)


def _particle_step(s: Steered, d: Detection | None, speed: float, note: str,
                   intensity: float) -> ParticleStep:
    """One steered particle's part of a tick's step."""
    leg = s.legs[-1] if s.legs else None
    seen: dict[str, Any] = {}
    if d is not None and d.found and leg is not None:
        r, p = s.r_um, s.p
        seen = {"target_um": (float(leg.target_um[0]), float(leg.target_um[1])),
                "r0_um": (float(leg.r0_um[0]), float(leg.r0_um[1])),
                "x_um": float(r[0]), "y_um": float(r[1]), "p_x": float(p[0]),
                "p_y": float(p[1]), "distance_um": float(np.hypot(*(r - leg.target_um))),
                "deviation_um": float(leg.merit.deviation_um(r))}
    return ParticleStep(
        id=s.id, status=d.status.value if d is not None else "no_frame",
        x_px=d.x_px if d is not None and d.found else None,
        y_px=d.y_px if d is not None and d.found else None,
        px_px=d.px_px if d is not None and d.found else None,
        py_px=d.py_px if d is not None and d.found else None,
        v_um_s=speed, note=note, leg=leg.number if leg is not None else 0,
        intensity_w_mm2=intensity, **seen)
