"""The ensemble: many independent runs of the paper's simulation (``navctl simulate``).

Each run starts at r0 = (0, 0) with p pointing at the target r_T = l (cos theta, sin theta)
(theta = ``target_direction_rad``, 0 = +x), in the plane (psi = 0). Every dt the strategy
decides v from the exact state, the calibration turns v into the intensity I that is charged to
E, and the particle moves one Euler-Maruyama step (sim_camera.physics). A run arrives when its
centre is inside the target circle, |r - r_T| <= sigma_T / 2, checked after every step; runs that
have not arrived by ``max_duration_s`` count as not arrived and are left out of the statistics.

The runs execute in a compiled kernel (:mod:`controller.studies._kernel`) that calls the same
strategy, physics and merit functions as the rest of navctl. Seeding: the runs of a condition
are split into blocks of ``RUNS_PER_STREAM``, and each block gets its own random stream, seeded
from a child of SeedSequence(seed, condition). A condition's numbers therefore depend only on
the seed and the condition itself, not on the other conditions of a sweep or on the number of
cores.
"""

from __future__ import annotations

import math
import os
import threading
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.merit import FiguresOfMerit, figures_from_sums
from controller.studies import _kernel
from hardware.calibration import PropulsionCalibration
from sim_camera.physics import PARTICLE_DIAMETER_UM, DiffusionParams
from strategies import get_strategy

FloatArray = NDArray[np.float64]

#: Runs that share one random stream (see the module docstring).
RUNS_PER_STREAM = 16
#: Blocks per kernel call; progress is reported between calls.
_BLOCKS_PER_CALL = 64
#: The sane ranges of a study's settings (a value outside would run for ever or not fit).
MAX_RUNS = 10_000_000
MIN_DT_S, MAX_DT_S = 1e-3, 3600.0
MAX_DURATION_S = 1e7
MAX_STEPS = 1e9
#: Memory one run takes through a study (inputs, outputs, the figures of merit), in bytes.
_BYTES_PER_RUN = 256


@dataclass(frozen=True)
class Condition:
    """One cell of a study: a strategy, its alpha0 (degrees) and the target distance (µm)."""

    strategy: str
    alpha0_deg: float = 63.0
    distance_um: float = 30.0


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

    @property
    def arrived_fraction(self) -> float:
        return float(np.mean(self.arrived))

    def summary(self) -> dict[str, Any]:
        """The contract's JSON row: figures as {mean, std} over arrived runs (null if none)."""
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
            "runs": len(self.arrived),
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


def simulate(
    conditions: Sequence[Condition],
    settings: EnsembleSettings,
    seed: int,
    progress: ProgressFn | None = None,
) -> list[ConditionResult]:
    """Run ``settings.runs`` runs of every condition; results in the order of ``conditions``."""
    for cond in conditions:
        _check_condition(cond, settings)
    runs = settings.runs
    n = runs * len(conditions)
    _check_memory(n)
    steps, arrived, sum_y2, energy, path = _kernel.empty_outputs(n)
    done = 0
    for code, indices in _by_strategy(conditions).items():
        rows = np.concatenate([np.arange(i * runs, (i + 1) * runs) for i in indices])
        xt, yt, alpha0, seeds, bounds = _batch_inputs(
            [conditions[i] for i in indices], settings, seed
        )
        out = _kernel.empty_outputs(len(rows))
        for first in range(0, len(seeds), _BLOCKS_PER_CALL):
            _interruptible(
                _kernel.run_blocks,
                seeds[first:first + _BLOCKS_PER_CALL],
                bounds[first:first + _BLOCKS_PER_CALL + 1],
                code, xt, yt, alpha0, settings.v_max_um_s, settings.target_diameter_um,
                settings.dt_s, settings.diffusion.translational_um2_s,
                settings.diffusion.rotational_1_s, settings.diffusion.epsilon,
                settings.calibration.threshold_w_mm2, settings.calibration.slope_um_s_per_w_mm2,
                settings.calibration.max_intensity_w_mm2, settings.max_steps, *out,
            )
            done += int(bounds[min(first + _BLOCKS_PER_CALL, len(seeds))] - bounds[first])
            if progress is not None:
                progress(done, n)
        for target, source in zip((steps, arrived, sum_y2, energy, path), out, strict=True):
            target[rows] = source

    results = []
    for i, cond in enumerate(conditions):
        rows_i = slice(i * runs, (i + 1) * runs)
        merit = figures_from_sums(steps[rows_i], sum_y2[rows_i], energy[rows_i], path[rows_i],
                                  settings.dt_s)
        hit = arrived[rows_i].copy()
        nan_unless_hit = {
            name: np.where(hit, getattr(merit, name), np.nan)
            for name in ("time_s", "deviation_um", "energy_j_mm2", "path_um")
        }
        results.append(ConditionResult(cond, settings, hit,
                                       FiguresOfMerit(**nan_unless_hit, steps=merit.steps)))
    return results


def _interruptible(kernel: Callable[..., None], *args: Any) -> None:
    """``kernel(*args, stop)`` in a worker thread, while the main thread waits in short slices,
    so that a signal handler runs within 50 ms and stops the kernel (it polls ``stop``)."""
    stop = np.zeros(1, np.uint8)
    failure: list[BaseException] = []

    def work() -> None:
        try:
            kernel(*args, stop)
        except BaseException as exc:  # handed to the main thread
            failure.append(exc)

    worker = threading.Thread(target=work, name="ensemble", daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            worker.join(0.05)
    except BaseException:
        stop[0] = 1
        worker.join()
        raise
    if failure:
        raise failure[0]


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
    get_strategy(cond.strategy)
    if not (0.0 < cond.alpha0_deg <= 180.0):
        raise ValueError(f"alpha0 must be in (0, 180] degrees, got {cond.alpha0_deg!r}")
    radius = settings.target_diameter_um / 2
    if not (math.isfinite(cond.distance_um) and cond.distance_um > radius):
        raise ValueError(
            f"distance must be more than the target radius ({radius:g} µm), "
            f"got {cond.distance_um!r} µm"
        )


def _by_strategy(conditions: Sequence[Condition]) -> dict[int, list[int]]:
    """Condition indices grouped by the kernel code of their strategy."""
    groups: dict[int, list[int]] = {}
    for i, cond in enumerate(conditions):
        groups.setdefault(get_strategy(cond.strategy).code, []).append(i)
    return groups


def condition_seed(seed: int, cond: Condition) -> np.random.SeedSequence:
    """The seed sequence of one condition: fixed by the seed and the condition alone."""
    key = f"{cond.strategy}|{cond.alpha0_deg!r}|{cond.distance_um!r}".encode()
    return np.random.SeedSequence([seed, zlib.crc32(key)])


def _batch_inputs(
    batch: Sequence[Condition], settings: EnsembleSettings, seed: int
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.uint64], NDArray[np.int64]]:
    """Per-run targets and alpha0, and the block seeds (blocks x 4 words) and bounds, for one
    strategy."""
    runs = settings.runs
    theta = settings.target_direction_rad
    distance = np.repeat([c.distance_um for c in batch], runs)
    alpha0 = np.repeat([math.radians(c.alpha0_deg) for c in batch], runs)
    seeds: list[NDArray[np.uint64]] = []
    bounds = [0]
    for j, cond in enumerate(batch):
        blocks = -(-runs // RUNS_PER_STREAM)
        for k, child in enumerate(condition_seed(seed, cond).spawn(blocks)):
            words = np.asarray(child.generate_state(4, np.uint64), dtype=np.uint64)
            words[0] |= np.uint64(words.sum() == 0)  # xoshiro's one forbidden state
            seeds.append(words)
            bounds.append(j * runs + min((k + 1) * RUNS_PER_STREAM, runs))
    return (distance * math.cos(theta), distance * math.sin(theta), alpha0,
            np.asarray(seeds, dtype=np.uint64), np.asarray(bounds, dtype=np.int64))
