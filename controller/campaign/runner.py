"""A campaign: legs at one distance, each particle's next target after each arrival or leg
timeout, session after session, until R legs are complete; and the legs set beside the
ensemble's prediction for the same physics.

A session is one run of the many-particle loop (:class:`~navctl.controller.live.many.loop.
ManyLoop`, with a :class:`~navctl.controller.live.many.loop.LegPlanner` that gives each
particle leg after leg), recorded as ``session-NNN/`` in the campaign directory
(:mod:`navctl.controller.campaign.record`). Every leg is appended to legs.jsonl the moment it
ends. A session ends when the legs still wanted are complete, or when none of its particles
can go on (each lost: on the simulated rig the next session places new ones, at the rig the
operator brings new ones into the field); a session that completes no leg ends the campaign
(it cannot get on). A signal, the view's Stop or a device fault ends the session (safe-off as
every run) and the campaign with it: ``--resume DIR`` later runs new sessions until R legs are
complete, and counts each leg once.

Frames: a session records its steps (every particle, every tick), and its full frames only
when ``recording.frames = "full"`` is set (:func:`recording_of`).

Session k runs with seed ``seed + k``: a resumed campaign's new sessions are new particles,
not a replay of the first.

The prediction: the ensemble (``navctl simulate --particles N``) for the campaign's strategy,
alpha0, distance and physics ([sim], the calibration, v_max, the target, dt = the period, the
leg time limit = loop.max_duration_s; N particles with the same hard core in the simulated
rig's field), deciding on the p the simulated camera reports (its observation model: the
live loop decides from the image, which shows a tilted particle's orientation poorly; with
the exact p the prediction was 20-25 % faster than every campaign), ``PREDICTION_LEGS`` legs
(or as many as the campaign's, if more), and for T and D the difference in standard errors,
z. Two differences remain, both small where particles
rarely meet: an ensemble's particle that has arrived waits, dark, while a campaign's starts
its next leg at once; and an ensemble's leg starts in the plane, pointing at its target,
while a campaign's starts where its particle points, at whatever tilt it has then, which
makes a leg a little slower on average (a tilted particle swims less in the plane).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navctl.controller.campaign.record import (
    CampaignLock,
    Leg,
    LegLog,
    figures,
    next_session,
    read_header,
    read_legs,
    rig_seconds,
    sessions,
    write_header,
    z_score,
)
from navctl.controller.config import RigConfig
from navctl.controller.live.control import LiveControl
from navctl.controller.live.events import Subscriber
from navctl.controller.live.loop import RunResult, RunState
from navctl.controller.live.many.loop import Leg as LoopLeg
from navctl.controller.live.many.loop import LegPlanner, Steered
from navctl.controller.live.recording import write_atomic
from navctl.controller.live.session import LiveRun
from navctl.controller.output import json_safe
from navctl.controller.signals import SignalGuard
from navctl.hardware.errors import ConfigError

log = logging.getLogger(__name__)

#: The ensemble's legs for the prediction (more when the campaign has more).
PREDICTION_LEGS = 400


@dataclass
class CampaignOutcome:
    """What :func:`run_campaign` did: the result object (``campaign --json``), the last
    session's run result (how it ended: its signal, its safe-off), and whether R legs are
    complete."""

    result: dict[str, Any]
    last_run: RunResult | None
    complete: bool


def start(directory: Path, config: RigConfig, runs: int) -> None:
    """A new campaign in ``directory`` (created; ConfigError if it holds one already)."""
    if (directory / "campaign.json").exists():
        raise ConfigError(f"{directory} holds a campaign already; continue it with --resume "
                          f"{directory}")
    if runs < 1:
        raise ConfigError(f"--runs {runs}: a campaign needs at least 1 leg")
    _check_fits(config)
    directory.mkdir(parents=True, exist_ok=True)
    write_header(directory, {
        "strategy": config.strategy.name, "alpha0_deg": config.strategy.alpha0_deg,
        "distance_um": config.target.distance_um, "runs": runs,
        "particles": config.many.particles, "seed": config.seed,
        "config": config.model_dump(mode="json")})


def _check_fits(config: RigConfig) -> None:
    """ConfigError (before anything is written) when legs of the campaign's distance cannot
    fit the simulated rig's field with their targets ``[many] margin_um`` inside it, or its
    prediction could not place them (a real camera's field is known only once it is open)."""
    if not config.simulated_camera:
        return
    from navctl.controller.studies.ensemble import Condition, EnsembleSettings, placements

    width, height = config.sim_settings().field_um
    margin = config.many.margin_um
    reach = math.hypot(max(width - 2 * margin, 0.0), max(height - 2 * margin, 0.0))
    distance = config.target.distance_um
    if distance > reach:
        raise ConfigError(f"--distance {distance:g}: legs of {distance:g} µm do not fit the "
                          f"{width:.0f} x {height:.0f} µm field with their targets "
                          f"{margin:g} µm inside it (at most {reach:.0f} µm)")
    try:
        settings = EnsembleSettings.from_config(config, 1, config.steered_particles or 1)
        if settings.particles > 1:
            placements(Condition(config.strategy.name, config.strategy.alpha0_deg, distance),
                       settings, config.seed)
    except ValueError as exc:
        raise ConfigError(f"--distance {distance:g}: {exc}") from None


def resume(directory: Path) -> tuple[RigConfig, int]:
    """The configuration and the legs R of the campaign in ``directory`` (InputFileError or
    ConfigError naming what is wrong: exit 2)."""
    header = read_header(directory)
    try:
        config = RigConfig.model_validate(header.get("config"))
        runs = int(header["runs"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{directory / 'campaign.json'}: not a campaign's header "
                          f"({str(exc).splitlines()[0]})") from None
    return config, runs


def run_campaign(directory: Path, config: RigConfig, runs: int, *,
                 guard: SignalGuard | None = None, subscribers: Sequence[Subscriber] = (),
                 console: Any = None, header: dict[str, Any] | None = None,
                 control: LiveControl | None = None) -> CampaignOutcome:
    """Run sessions until ``runs`` legs are in ``directory``'s legs.jsonl (or a session ends
    the campaign: a signal, a fault, no leg completed), then write result.json. One process
    at a time: ConfigError (exit 2) when another runs this campaign."""
    with CampaignLock(directory):
        return _run_campaign(directory, config, runs, guard=guard, subscribers=subscribers,
                             console=console, header=header, control=control)


def _run_campaign(directory: Path, config: RigConfig, runs: int, *,
                  guard: SignalGuard | None, subscribers: Sequence[Subscriber],
                  console: Any, header: dict[str, Any] | None,
                  control: LiveControl | None) -> CampaignOutcome:
    last: RunResult | None = None
    _say_damaged(directory)
    while (done := len(legs_so_far := read_legs(directory))) < runs:
        index = next_session(directory, legs_so_far)
        session_config = config.model_copy(update={"seed": config.seed + index,
                                                   "recording": recording_of(config)})
        leg_log = LegLog(directory)
        completed = [0]

        def ended(particle: Steered, leg: LoopLeg, session: int = index,
                  log_: LegLog = leg_log, count: list[int] = completed) -> None:
            figures_ = leg.as_dict()
            log_.append(Leg(session, leg.number, particle.id, str(leg.outcome),
                            float(leg.started_s), float(leg.ended_s or 0.0),
                            (float(leg.r0_um[0]), float(leg.r0_um[1])),
                            (float(leg.target_um[0]), float(leg.target_um[1])),
                            figures_["T_s"], figures_["D_um"], figures_["E_J_mm2"],
                            figures_["S_um"]))
            count[0] += 1

        planner = LegPlanner(config.target.distance_um, config.many, legs_per_particle=None,
                             total_legs=runs - done, on_leg_end=ended,
                             counted=(done, runs))
        log.info("campaign %s: session %d, %d of %d legs complete", directory, index, done,
                 runs)
        try:
            last = LiveRun(session_config, guard=guard, record_root=directory,
                           subscribers=subscribers, console=console, planner=planner,
                           control=control,
                           folder=f"session-{index:03d}",
                           header=(header or {}) | {"campaign": str(directory),
                                                    "session": index}).execute()
        finally:
            leg_log.close()
        if last.usage_error is not None or last.signal is not None or \
                last.outcome is RunState.FAULT:
            break
        if completed[0] == 0:
            log.warning("session %d completed no leg: the campaign stops", index)
            break
    legs = counted(read_legs(directory), runs)
    stopped = last is not None and last.signal is not None  # Ctrl-C: say where it is, now
    result = campaign_result(directory, config, legs, predict=not stopped)
    complete = len(legs) >= runs
    if complete:
        write_atomic(directory / "result.json", _dumps(result))
    return CampaignOutcome(result, last, complete)


def counted(legs: Sequence[Leg], runs: int) -> list[Leg]:
    """The campaign's legs: the first ``runs`` in the order they were started (session, then
    leg); more are there only if legs.jsonl was joined from elsewhere, and they are left out
    (the log says so)."""
    if len(legs) > runs:
        log.warning("legs.jsonl holds %d legs for a campaign of %d: the first %d are counted",
                    len(legs), runs, runs)
    return list(legs[:runs])


def _say_damaged(directory: Path) -> None:
    """A line of legs.jsonl that is not a leg, other than a torn last line (a crash's), is
    said in the log with its number: it is skipped, never counted."""
    bad: list[int] = []
    read_legs(directory, bad)
    path = directory / "legs.jsonl"
    if bad and path.is_file():
        data = path.read_bytes()
        lines = data.count(b"\n") + (not data.endswith(b"\n"))
        inner = [n for n in bad if n < lines]
        if inner:
            log.warning("%s: line(s) %s are not legs and are skipped", path,
                        ", ".join(map(str, inner[:20])) + (" ..." if len(inner) > 20 else ""))


def recording_of(config: RigConfig) -> Any:
    """A campaign's sessions record their steps and no frames unless ``recording.frames`` is
    set: several particles need full frames (about 9 GB a rig hour at 1280 x 1024 px), too
    much for a night's campaign by default; ``frames = "full"`` keeps them (replayable)."""
    if "frames" in config.recording.model_fields_set:
        return config.recording
    return config.recording.model_copy(update={"frames": "none"})


def campaign_result(directory: Path, config: RigConfig, legs: Sequence[Leg],
                    predict: bool = True) -> dict[str, Any]:
    """The contract's campaign object: a ``simulate --json`` row over the legs, the particles,
    rig time, legs per rig hour, and the prediction with z (None when not ``predict``: a
    campaign stopped by a signal says at once where it is)."""
    row = figures(legs)
    hours = rig_seconds(directory) / 3600.0
    base = {"strategy": config.strategy.name, "alpha0_deg": config.strategy.alpha0_deg,
            "distance_um": config.target.distance_um} | row | {
        "particles": config.many.particles, "sessions": len(sessions(directory)),
        "rig_hours": hours,
        "legs_per_rig_hour": len(legs) / hours if hours > 0 else None,
        "record_dir": str(directory)}
    if not predict:
        return base | {"predicted": None}
    predicted = prediction(config, max(PREDICTION_LEGS, len(legs)))
    ours_n = sum(leg.outcome == "reached" for leg in legs)
    theirs_n = round(predicted["arrived_fraction"] * predicted["legs"])
    z = {key: z_score(row[key], ours_n, predicted[key], theirs_n) for key in ("T_s", "D_um")}
    return base | {
        "predicted": {k: predicted[k] for k in ("runs", "particles", "legs",
                                                "arrived_fraction", "T_s", "D_um", "E_J_mm2",
                                                "S_um", "decides_on")} | {"z": z}}


def prediction(config: RigConfig, legs: int) -> dict[str, Any]:
    """The ensemble's row for the campaign's condition and physics (seeded by the config):
    with N particles, runs of N interacting particles, about ``legs`` legs in all. On the
    simulated camera its strategy decides on the p that camera reports (the observation model
    measured on it, :mod:`navctl.controller.studies.observation`), as the live loop does; a
    real camera's is not modelled (``decides_on``: the exact p)."""
    from navctl.controller.policy_files import table_of
    from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate

    particles = config.steered_particles or 1  # "all": as many as the rig shows, one here
    observed = config.simulated_camera
    settings = EnsembleSettings.from_config(config, math.ceil(legs / particles), particles,
                                            observed=observed)
    condition = Condition(config.strategy.name, config.strategy.alpha0_deg,
                          config.target.distance_um, policy=table_of(config.strategy.name))
    row = simulate([condition], settings, seed=config.seed)[0].summary()
    return row | {
        "decides_on": "observed p (the simulated camera)" if observed else "the exact p",
        "observation": settings.observation.as_dict() if settings.observation else None}


def _dumps(result: dict[str, Any]) -> str:
    import json

    return json.dumps(json_safe(result), indent=1)

