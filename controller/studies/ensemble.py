"""The ensemble: many independent runs of the paper's simulation (``navctl simulate``).

Each run starts at r0 = (0, 0) with p pointing at the target r_T = l (cos theta, sin theta)
(theta = ``target_direction_rad``, 0 = +x), in the plane (psi = 0). Every dt the strategy
decides v from the exact state (or, with ``EnsembleSettings.observation``, on the p a camera
would report: :mod:`navctl.controller.studies.observation`), the calibration turns v into
the intensity I that is charged to E, and the particle moves one Euler-Maruyama step
(:mod:`navctl.sim_camera.physics`). A run
arrives when its centre is inside the target circle, |r - r_T| <= sigma_T / 2, checked after
every step; runs that have not arrived by ``max_duration_s`` count as not arrived and are left
out of the statistics.

The runs execute in a compiled kernel (:mod:`navctl.controller.studies._kernel`) that calls the same
strategy, physics and merit functions as the rest of navctl. Seeding: the runs of a condition
are split into blocks of ``RUNS_PER_STREAM``, and each block gets its own random stream, seeded
from a child of SeedSequence(seed, condition). A condition's numbers therefore depend only on
the seed and the condition itself, not on the other conditions of a sweep or on the number of
cores.

**N interacting particles per run** (``particles`` > 1, ``navctl simulate --particles N``): a
run is N particles in the camera's field (``field_um``, W x H µm, the simulated rig's field:
its frame's width and height in px times the pixel size, 390.4 x 312.3 µm by default, the
paper's 390 x 310 µm), each with its own leg. They are placed by
:func:`navctl.sim_camera.physics.place` -- the function the simulated rig places its particles
with -- uniformly and without overlap, one particle diameter from every edge, each pointing in
a uniform random direction, with its target l ahead in that direction (inside the field too,
and no two targets closer than a diameter): as the paper's runs start, p towards the target.
Every particle is steered by the strategy to its own target, has the hard core of
:func:`navctl.sim_camera.physics.separate` against the others (the rig's physics: the very
compiled function :func:`navctl.sim_camera.physics.step` calls, after every particle's free
step) and is charged its own intensity (the light a particle receives is its own:
the AOD's spot mode; in the homogeneous mode every particle would have the same speed and could
not be steered apart). A particle that has arrived stays in the field, dark, diffusing, an
obstacle for the others; the run goes on until every leg has arrived or the time limit (a
campaign at the rig gives an arrived particle its next leg instead; in the paper's field the
particles rarely meet, and N = 10's T and D agree with N = 1's, a test). The field has no
walls (a particle may leave it, as on the rig); ``target_direction_rad`` is not used (each
target lies where its particle points). The statistics are over the *legs*: ``runs`` x N of
them per condition, each leg's T, D, E, S as a single run's, a leg that has not arrived by the
time limit left out as a run is; a row's ``runs`` is the number of runs, ``particles`` N and
``legs`` runs x N. With N = 1 a run is exactly the paper's run above (the single-particle
kernel, the numbers of before).

Placement is random too, from a stream of its own per block (a child of the block's seed), so
it is fixed by the seed and shared, like the noise, by every strategy at one distance.
"""

from __future__ import annotations

import math
import os
import threading
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from navctl.controller import signals
from navctl.controller.merit import FiguresOfMerit, figures_from_sums
from navctl.controller.studies import _kernel
from navctl.controller.studies.observation import EXACT, Observation, measure_observation
from navctl.hardware.calibration import PropulsionCalibration
from navctl.sim_camera.physics import (
    PARTICLE_DIAMETER_UM,
    DiffusionParams,
    place,
    placement_fits,
)
from navctl.sim_camera.settings import SimRigSettings
from navctl.strategies import Strategy, get_strategy
from navctl.strategies.policy import CompiledPolicy, Policy, PolicyTable

if TYPE_CHECKING:
    from navctl.controller.config import RigConfig

FloatArray = NDArray[np.float64]

#: Runs that share one random stream (see the module docstring).
RUNS_PER_STREAM = 16
#: Blocks per task (one kernel call; progress is reported between tasks, and a Dask cluster
#: spreads the tasks over its workers).
BLOCKS_PER_TASK = 16
#: The sane ranges of a study's settings (a value outside would run for ever or not fit).
MAX_RUNS = 10_000_000
MIN_DT_S, MAX_DT_S = 1e-3, 3600.0
MAX_DURATION_S = 1e7
MAX_STEPS = 1e9
#: Memory one leg takes through a study (inputs, outputs, the figures of merit), in bytes.
_BYTES_PER_RUN = 256
#: The most interacting particles of one run (the kernel's hard core is O(N^2) a step).
MAX_PARTICLES = 500
#: The simulated rig's default field, W x H in µm (1280 x 1024 px at 0.305 µm/px).
DEFAULT_FIELD_UM = SimRigSettings().field_um


@dataclass(frozen=True)
class Condition:
    """One cell of a study: a strategy, its alpha0 (degrees) and the target distance (µm)."""

    strategy: str
    alpha0_deg: float = 63.0
    distance_um: float = 30.0
    #: The table of a ``policy:`` strategy (loaded by the caller).
    policy: PolicyTable | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class EnsembleSettings:
    """What is common to every condition of a study (defaults: the paper's parameters)."""

    runs: int = 600
    dt_s: float = 0.5
    max_duration_s: float = 6 * 3600.0
    v_max_um_s: float = 0.2
    target_diameter_um: float = PARTICLE_DIAMETER_UM
    target_direction_rad: float = 0.0
    diffusion: DiffusionParams = field(default_factory=DiffusionParams)
    calibration: PropulsionCalibration = field(default_factory=PropulsionCalibration)
    #: Interacting particles per run (1: the paper's single-particle run; see the module
    #: docstring), their diameter (the hard core, µm) and the field they are placed in (W, H
    #: in µm). With one particle neither the field nor the core is used.
    particles: int = 1
    particle_diameter_um: float = PARTICLE_DIAMETER_UM
    field_um: tuple[float, float] = DEFAULT_FIELD_UM
    #: What the strategy decides on: None, the exact p (the paper's study); else the p a
    #: camera would report (:mod:`navctl.controller.studies.observation`), as a campaign's
    #: prediction of the live loop does.
    observation: Observation | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if not 1 <= self.runs <= MAX_RUNS:
            raise ValueError(f"runs must be a whole number in [1, {MAX_RUNS}], "
                             f"got {self.runs!r}")
        if not (math.isfinite(self.dt_s) and MIN_DT_S <= self.dt_s <= MAX_DT_S):
            raise ValueError(f"dt must be a number of seconds in [{MIN_DT_S:g}, {MAX_DT_S:g}], "
                             f"got {self.dt_s!r}")
        if not (math.isfinite(self.max_duration_s)
                and 0 < self.max_duration_s <= MAX_DURATION_S):
            raise ValueError(f"max duration must be seconds in (0, {MAX_DURATION_S:g}], got "
                             f"{self.max_duration_s!r}")
        if self.max_duration_s / self.dt_s > MAX_STEPS:
            raise ValueError(f"max duration / dt = {self.max_duration_s / self.dt_s:.3g} steps "
                             f"per run; at most {MAX_STEPS:g} (a longer dt or a shorter limit)")
        if self.v_max_um_s > self.calibration.max_speed_um_s * (1 + 1e-12):
            raise ValueError(
                f"v_max {self.v_max_um_s} µm/s exceeds what the calibration's maximum intensity "
                f"gives ({self.calibration.max_speed_um_s:.4g} µm/s)"
            )
        if not (isinstance(self.particles, int) and 1 <= self.particles <= MAX_PARTICLES):
            raise ValueError(f"particles must be a whole number in [1, {MAX_PARTICLES}], got "
                             f"{self.particles!r}")
        if not (math.isfinite(self.particle_diameter_um) and self.particle_diameter_um > 0):
            raise ValueError(f"the particle diameter must be > 0 µm, got "
                             f"{self.particle_diameter_um!r}")
        problem = placement_fits(self.particles, self.field_um, self.particle_diameter_um,
                                 self.margin_um)
        if problem is not None:
            raise ValueError(problem)

    @property
    def margin_um(self) -> float:
        """How far from the field's edges particles and targets are placed: one diameter."""
        return self.particle_diameter_um

    @classmethod
    def from_config(cls, config: RigConfig, runs: int, particles: int = 1,
                    observed: bool = False) -> EnsembleSettings:
        """A study with a rig's physics: [sim]'s diffusion and epsilon, its calibration,
        strategy.v_max_um_s, target.diameter_um and direction, loop.period_s as dt and
        loop.max_duration_s as the time limit (every one the paper's by default), and for
        ``particles`` > 1 the simulated rig's field and particle diameter ([sim] width_px and
        height_px times camera.pixel_size_um, [sim] diameter_um). ``observed``: decisions on
        the p the simulated camera reports, measured with the rig's [sim] and [imaging]
        settings and loop.in_plane_p_px (:func:`~navctl.controller.studies.observation.
        measure_observation`), as the live loop decides."""
        rig = config.sim_settings()
        observation = measure_observation(rig, config.imaging_settings(),
                                          config.loop.in_plane_p_px, seed=config.seed) \
            if observed else None
        return cls(
            runs=runs, dt_s=config.loop.period_s, max_duration_s=config.loop.max_duration_s,
            v_max_um_s=config.strategy.v_max_um_s, target_diameter_um=config.target.diameter_um,
            target_direction_rad=math.radians(config.target.direction_deg),
            diffusion=DiffusionParams(config.sim.d_t_um2_s, config.sim.d_r_1_s,
                                      config.sim.epsilon),
            calibration=config.calibration, particles=particles,
            particle_diameter_um=rig.diameter_um, field_um=rig.field_um,
            observation=observation)

    def physics(self) -> dict[str, Any]:
        """The settings that decide the numbers, for a file's provenance."""
        return {"dt_s": self.dt_s, "max_duration_s": self.max_duration_s,
                "v_max_um_s": self.v_max_um_s, "target_diameter_um": self.target_diameter_um,
                "d_t_um2_s": self.diffusion.translational_um2_s,
                "d_r_1_s": self.diffusion.rotational_1_s, "epsilon": self.diffusion.epsilon,
                "threshold_w_mm2": self.calibration.threshold_w_mm2,
                "slope_um_s_per_w_mm2": self.calibration.slope_um_s_per_w_mm2,
                "max_intensity_w_mm2": self.calibration.max_intensity_w_mm2} | (
                    {"observation": self.observation.as_dict()}
                    if self.observation is not None else {})

    @property
    def max_steps(self) -> int:
        """Number of steps in the time limit."""
        return math.floor(self.max_duration_s / self.dt_s + 1e-9)


@dataclass(frozen=True)
class ConditionResult:
    """The outcome of every run of one condition; figures are NaN for runs that did not arrive."""

    condition: Condition
    settings: EnsembleSettings
    arrived: NDArray[np.bool_]
    merit: FiguresOfMerit
    #: The figures of every run, arrived or not (T then stops at the time limit).
    every_run: FiguresOfMerit | None = None

    @property
    def arrived_fraction(self) -> float:
        return float(np.mean(self.arrived))

    def summary(self) -> dict[str, Any]:
        """The contract's JSON row: figures as {mean, std} over arrived legs (null if none);
        ``runs`` runs of ``particles`` particles each, ``legs`` = runs x particles (one leg a
        particle; with one particle a leg is a run), ``arrived_fraction`` over the legs."""
        figures = {
            "T_s": self.merit.time_s,
            "D_um": self.merit.deviation_um,
            "E_J_mm2": self.merit.energy_j_mm2,
            "S_um": self.merit.path_um,
        }
        row: dict[str, Any] = {
            "strategy": self.condition.strategy,
            "alpha0_deg": self.condition.alpha0_deg,
            "distance_um": self.condition.distance_um,
            "runs": len(self.arrived) // self.settings.particles,
            "particles": self.settings.particles,
            "legs": len(self.arrived),
            "arrived_fraction": self.arrived_fraction,
        }
        for key, values in figures.items():
            row[key] = mean_std(values[self.arrived])
        row["dt_s"] = self.settings.dt_s
        row["epsilon"] = self.settings.diffusion.epsilon
        row["max_duration_s"] = self.settings.max_duration_s
        return row


def mean_std(values: FloatArray) -> dict[str, float | None]:
    """{mean, std} with the sample standard deviation (ddof=1); None where undefined."""
    n = len(values)
    mean = float(np.mean(values)) if n else None
    std = float(np.std(values, ddof=1)) if n > 1 else None
    return {"mean": mean, "std": std}


ProgressFn = Callable[[int, int], None]
"""progress(runs_done, runs_total)."""

Outputs = tuple[NDArray[np.int64], NDArray[np.bool_], FloatArray, FloatArray, FloatArray]
"""A kernel call's results per leg (per run, with one particle): steps, arrived, sum of y^2,
energy, path."""


@dataclass(frozen=True)
class Task:
    """One kernel call: consecutive blocks of runs of one strategy, self-contained and
    picklable, so that it runs the same in this process or on a Dask worker.

    ``bounds[b]:bounds[b + 1]`` are the runs of block b (``bounds[0] == 0``), drawn from the
    stream seeded by ``seeds[b]``; ``xt``, ``yt`` (µm) and ``alpha0`` (rad) are per leg (leg
    i ``particles`` + j is particle j of run i), and so are the starts ``x0``, ``y0`` (µm) of
    runs of several particles (None with one: it starts at the origin).
    """

    code: int
    policy: CompiledPolicy
    xt: FloatArray
    yt: FloatArray
    alpha0: FloatArray
    seeds: NDArray[np.uint64]
    bounds: NDArray[np.int64]
    settings: EnsembleSettings
    particles: int = 1
    x0: FloatArray | None = None
    y0: FloatArray | None = None

    @property
    def runs(self) -> int:
        return int(self.bounds[-1])

    @property
    def legs(self) -> int:
        return self.runs * self.particles


def run_task(task: Task, stop: NDArray[np.uint8] | None = None,
             threads: int | None = None) -> Outputs:
    """Run one task's runs in the calling thread, on ``threads`` of numba's threads (default:
    every core numba is allowed)."""
    if threads is not None:  # numba's setting is per calling thread
        import numba

        numba.set_num_threads(threads)
    s = task.settings
    out = _kernel.empty_outputs(task.legs)
    seen = s.observation.arrays() if s.observation is not None else EXACT
    if task.particles > 1:
        assert task.x0 is not None and task.y0 is not None
        _kernel.run_blocks_many(
            task.seeds, task.bounds, task.particles, task.code, *task.policy, *seen, task.x0,
            task.y0,
            task.xt, task.yt, task.alpha0, s.v_max_um_s, s.target_diameter_um,
            s.particle_diameter_um, s.dt_s, s.diffusion.translational_um2_s,
            s.diffusion.rotational_1_s, s.diffusion.epsilon, s.calibration.threshold_w_mm2,
            s.calibration.slope_um_s_per_w_mm2, s.calibration.max_intensity_w_mm2,
            s.max_steps, *out, np.zeros(1, np.uint8) if stop is None else stop)
        return out
    _kernel.run_blocks(
        task.seeds, task.bounds, task.code, *task.policy, *seen, task.xt, task.yt, task.alpha0,
        s.v_max_um_s, s.target_diameter_um, s.dt_s, s.diffusion.translational_um2_s,
        s.diffusion.rotational_1_s, s.diffusion.epsilon, s.calibration.threshold_w_mm2,
        s.calibration.slope_um_s_per_w_mm2, s.calibration.max_intensity_w_mm2, s.max_steps,
        *out, np.zeros(1, np.uint8) if stop is None else stop)
    return out


Executor = Callable[[Sequence[Task], Callable[[int], None]], list[Outputs]]
"""executor(tasks, done) -> the tasks' outputs in order; calls done(i) as task i finishes."""


def run_here(tasks: Sequence[Task], done: Callable[[int], None]) -> list[Outputs]:
    """The in-process executor: one task after the other, each on every core, interruptible."""
    results = []
    for i, task in enumerate(tasks):
        results.append(_interruptible(run_task, task))
        done(i)
    return results


def simulate(
    conditions: Sequence[Condition],
    settings: EnsembleSettings,
    seed: int,
    progress: ProgressFn | None = None,
    executor: Executor = run_here,
) -> list[ConditionResult]:
    """Run ``settings.runs`` runs of every condition; results in the order of ``conditions``,
    one value a leg (``runs`` x ``particles`` legs; a run's legs are consecutive).

    ``executor`` decides where the tasks run (:func:`run_here`, or a Dask cluster's, see
    :mod:`navctl.controller.studies.cluster`); the numbers are the same wherever they run.
    """
    for cond in conditions:
        _check_condition(cond, settings)
    runs = settings.runs
    n = runs * len(conditions)
    legs = runs * settings.particles
    _check_memory(n * settings.particles)
    tasks, rows = make_tasks(conditions, settings, seed)
    finished = [0]

    def done(i: int) -> None:
        finished[0] += tasks[i].runs
        if progress is not None:
            progress(finished[0], n)

    steps, arrived, sum_y2, energy, path = _kernel.empty_outputs(n * settings.particles)
    for task_rows, out in zip(rows, executor(tasks, done), strict=True):
        for target, source in zip((steps, arrived, sum_y2, energy, path), out, strict=True):
            target[task_rows] = source

    results = []
    for i, cond in enumerate(conditions):
        rows_i = slice(i * legs, (i + 1) * legs)
        merit = figures_from_sums(steps[rows_i], sum_y2[rows_i], energy[rows_i], path[rows_i],
                                  settings.dt_s)
        hit = arrived[rows_i].copy()
        nan_unless_hit = {
            name: np.where(hit, getattr(merit, name), np.nan)
            for name in ("time_s", "deviation_um", "energy_j_mm2", "path_um")
        }
        results.append(ConditionResult(cond, settings, hit,
                                       FiguresOfMerit(**nan_unless_hit, steps=merit.steps),
                                       every_run=merit))
    return results


def make_tasks(conditions: Sequence[Condition], settings: EnsembleSettings,
               seed: int) -> tuple[list[Task], list[NDArray[np.int64]]]:
    """The tasks of a study, and for each the rows of the study's legs it computes (condition
    i's legs are rows i * legs to (i + 1) * legs, legs = runs x particles)."""
    runs = settings.runs
    tasks: list[Task] = []
    rows: list[NDArray[np.int64]] = []
    if settings.particles > 1:
        for i, cond in enumerate(conditions):
            _many_tasks(i, cond, settings, seed, tasks, rows)
        return tasks, rows
    for i, cond in enumerate(conditions):
        strategy = strategy_of(cond)
        policy = strategy.arrays if isinstance(strategy, Policy) else _kernel.NO_POLICY
        seeds, bounds = _block_seeds(cond, runs, seed)
        theta = settings.target_direction_rad
        for first in range(0, len(seeds), BLOCKS_PER_TASK):
            lo, hi = int(bounds[first]), int(bounds[min(first + BLOCKS_PER_TASK, len(seeds))])
            n = hi - lo
            tasks.append(Task(
                strategy.code, policy,
                np.full(n, cond.distance_um * math.cos(theta)),
                np.full(n, cond.distance_um * math.sin(theta)),
                np.full(n, math.radians(cond.alpha0_deg)),
                seeds[first:first + BLOCKS_PER_TASK],
                bounds[first:first + BLOCKS_PER_TASK + 1] - lo, settings))
            rows.append(np.arange(i * runs + lo, i * runs + hi))
    return tasks, rows


def _many_tasks(i: int, cond: Condition, settings: EnsembleSettings, seed: int,
                tasks: list[Task], rows: list[NDArray[np.int64]]) -> None:
    """Condition i's tasks of runs of several particles, placed by :func:`placements`."""
    n, runs = settings.particles, settings.runs
    strategy = strategy_of(cond)
    policy = strategy.arrays if isinstance(strategy, Policy) else _kernel.NO_POLICY
    seeds, bounds = _block_seeds(cond, runs, seed)
    starts, phi = placements(cond, settings, seed)
    targets = starts + cond.distance_um * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    for first in range(0, len(seeds), BLOCKS_PER_TASK):
        lo, hi = int(bounds[first]), int(bounds[min(first + BLOCKS_PER_TASK, len(seeds))])

        x0, y0, xt, yt = (np.ascontiguousarray(a[lo:hi].reshape(-1)) for a in (
            starts[..., 0], starts[..., 1], targets[..., 0], targets[..., 1]))
        tasks.append(Task(
            strategy.code, policy, xt, yt, np.full((hi - lo) * n, math.radians(cond.alpha0_deg)),
            seeds[first:first + BLOCKS_PER_TASK],
            bounds[first:first + BLOCKS_PER_TASK + 1] - lo, settings, particles=n, x0=x0, y0=y0))
        rows.append(np.arange((i * runs + lo) * n, (i * runs + hi) * n))


def placements(cond: Condition, settings: EnsembleSettings,
               seed: int) -> tuple[FloatArray, FloatArray]:
    """The starts (runs, N, 2) in µm and initial azimuths (runs, N) in rad of a condition's
    runs of N = ``settings.particles`` particles, each target l ahead along its azimuth
    (:func:`navctl.sim_camera.physics.place`). Block b's runs are placed in order from a
    generator seeded by the first child of the block's seed sequence, so the placement is
    fixed by the seed and the distance, like the noise."""
    n, runs = settings.particles, settings.runs
    starts, phi = np.empty((runs, n, 2)), np.empty((runs, n))
    for b, child in enumerate(_block_children(cond, runs, seed)):
        rng = np.random.default_rng(child.spawn(1)[0])
        for r in range(b * RUNS_PER_STREAM, min((b + 1) * RUNS_PER_STREAM, runs)):
            starts[r], phi[r] = place(rng, n, settings.field_um, settings.particle_diameter_um,
                                      settings.margin_um, reach_um=cond.distance_um)
    return starts, phi


#: After a signal, how long the ensemble's worker is given to see ``stop`` (s).
STOP_WAIT_S = 1.0


def _interruptible(kernel: Callable[..., Outputs], *args: Any) -> Outputs:
    """``kernel(*args, stop)`` in a worker thread, while the main thread polls for signals in
    short slices (:func:`navctl.controller.signals.check`); on a signal the kernel is told to
    stop (it polls ``stop``) and waited for at most :data:`STOP_WAIT_S`, then RunAborted goes
    on up. The wait is bounded because a kernel that is still being compiled (the first call
    on a machine: 20 s) cannot see ``stop``; the worker is a daemon thread that touches no
    device, and its result is not used."""
    stop = np.zeros(1, np.uint8)
    failure: list[BaseException] = []
    result: list[Outputs] = []

    def work() -> None:
        try:
            result.append(kernel(*args, stop))
        except BaseException as exc:  # handed to the main thread
            failure.append(exc)

    worker = threading.Thread(target=work, name="ensemble", daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            signals.check()
            worker.join(signals.SLICE_S)
    except BaseException:
        stop[0] = 1
        worker.join(STOP_WAIT_S)
        raise
    if failure:
        raise failure[0]
    return result[0]


def _check_memory(runs: int) -> None:
    """Refuse a study whose runs cannot fit in the memory that is free, before allocating."""
    try:
        free = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not on this system: let numpy decide
        return
    need = runs * _BYTES_PER_RUN
    if need > free / 2:
        raise ValueError(f"{runs} runs need about {need / 2**30:.1f} GiB, more than half the "
                         f"memory free ({free / 2**30:.1f} GiB); use fewer runs or conditions")


def _check_condition(cond: Condition, settings: EnsembleSettings) -> None:
    strategy_of(cond)
    if not (0.0 < cond.alpha0_deg <= 180.0):
        raise ValueError(f"alpha0 must be in (0, 180] degrees, got {cond.alpha0_deg!r}")
    radius = settings.target_diameter_um / 2
    if not (math.isfinite(cond.distance_um) and cond.distance_um > radius):
        raise ValueError(
            f"distance must be more than the target radius ({radius:g} µm), "
            f"got {cond.distance_um!r} µm"
        )


def strategy_of(cond: Condition) -> Strategy | Policy:
    """The strategy of a condition: its policy table, or the named strategy."""
    if cond.policy is not None:
        return Policy(cond.strategy, cond.policy)
    if cond.strategy.startswith("policy:"):
        raise ValueError(f"{cond.strategy}: the policy table is not loaded (Condition.policy)")
    return get_strategy(cond.strategy)


def condition_seed(seed: int, cond: Condition) -> np.random.SeedSequence:
    """The seed sequence of one condition: fixed by the seed and the distance alone.

    Every strategy, cone and policy at one distance therefore sees the same noise (common
    random numbers): two strategies are compared on the same random kicks, which makes their
    difference far less noisy than either figure (the optimiser relies on it), and a policy
    that encodes OnOff 63 gives OnOff 63's numbers exactly.
    """
    return np.random.SeedSequence([seed, zlib.crc32(f"{cond.distance_um!r}".encode())])


def _block_seeds(cond: Condition, runs: int,
                 seed: int) -> tuple[NDArray[np.uint64], NDArray[np.int64]]:
    """The block seeds (blocks x 4 words) and bounds (blocks + 1) of one condition's runs."""
    blocks = -(-runs // RUNS_PER_STREAM)
    seeds = []
    for child in _block_children(cond, runs, seed):
        words = np.asarray(child.generate_state(4, np.uint64), dtype=np.uint64)
        words[0] |= np.uint64(words.sum() == 0)  # xoshiro's one forbidden state
        seeds.append(words)
    bounds = [min(k * RUNS_PER_STREAM, runs) for k in range(blocks + 1)]
    return np.asarray(seeds, dtype=np.uint64), np.asarray(bounds, dtype=np.int64)


def _block_children(cond: Condition, runs: int, seed: int) -> list[np.random.SeedSequence]:
    """The seed sequence of each block of a condition's runs (fresh objects every call)."""
    return condition_seed(seed, cond).spawn(-(-runs // RUNS_PER_STREAM))
