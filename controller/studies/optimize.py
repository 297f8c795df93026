"""``navctl optimize``'s search: the cross-entropy method over a family of policy tables.

Objective: mean over the distances of mean over the runs of T + w_D D + w_E E (s), where a run
that does not arrive counts T as the time limit (and its D and E up to it). Every candidate is
evaluated by the ensemble on the *same* seed (common random numbers: at one distance all
candidates see the same random kicks, :func:`navctl.controller.studies.ensemble.condition_seed`), so
two candidates are ranked on their difference, not on their noise. The winner is then evaluated
on a fresh seed with three times the runs; those are the numbers reported.

The cross-entropy method: draw a population of parameter vectors from independent normals,
keep the best quarter, move the mean and the widths towards the elite's (smoothed), repeat.
The best of hundreds of noisy scores is flattered by its own noise (the winner's curse), so the
result is chosen on a second, validation seed among the start, the best candidate and the
final mean of the distribution: it is never worse than the start on that seed.

The budget is counted in *nominal* seconds: simulated particle-steps at a fixed rate plus a
fixed cost per task (:data:`NOMINAL_STEPS_PER_S`, :data:`NOMINAL_TASK_S`, about this machine's
2-core figures), never the wall clock, so that a seed gives the same policy on any machine and
on any cluster.

The budget is the budget: a search that cannot fit in it is refused before it starts (its
least cost, :func:`least_budget_s`, is known from the runs and distances), or, when the start's
measured cost shows that one generation, the validation and the fresh evaluation will not fit,
right after the start (:class:`BudgetError`, exit 2, naming the least budget). Generations
run while the next one, the validation and the fresh evaluation still fit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navctl.controller.studies.ensemble import (
    BLOCKS_PER_TASK,
    MAX_RUNS,
    RUNS_PER_STREAM,
    Condition,
    ConditionResult,
    EnsembleSettings,
    Executor,
    mean_std,
    run_here,
    simulate,
)
from navctl.controller.studies.family import ConeFamily
from navctl.hardware.errors import ConfigError
from navctl.strategies.policy import PolicyTable

#: The budget's exchange rate (see the module docstring): particle-steps per nominal second,
#: and nominal seconds per task.
NOMINAL_STEPS_PER_S = 10e6
NOMINAL_TASK_S = 0.004
#: The fresh evaluation of the winner has this many times the training runs.
FRESH_RUNS_FACTOR = 3


@dataclass(frozen=True)
class Objective:
    """What to minimise: mean(T_s + weight_d D_um + weight_e E_J_mm2) over the distances."""

    distances_um: tuple[float, ...]
    weight_d: float = 0.0
    weight_e: float = 0.0

    def __post_init__(self) -> None:
        if not self.distances_um:
            raise ValueError("at least one distance")
        for name in ("weight_d", "weight_e"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1e9):
                raise ValueError(f"--{name.replace('_', '-')} must be a number in [0, 1e9] "
                                 f"(seconds per unit), got {value!r}")

    def of(self, results: Sequence[ConditionResult]) -> float:
        """The objective of one candidate's results (one per distance)."""
        values = []
        for r in results:
            every = r.every_run
            if every is None:
                raise ValueError("results without every run's figures")
            values.append(float(np.mean(every.time_s + self.weight_d * every.deviation_um
                                        + self.weight_e * every.energy_j_mm2)))
        return float(np.mean(values))


@dataclass(frozen=True)
class SearchSettings:
    """The cross-entropy method's settings."""

    population: int = 16
    elite: int = 4
    smoothing: float = 0.7
    initial_sigma_deg: float = 25.0
    converged_sigma_deg: float = 0.5


@dataclass
class Generation:
    """One generation's report (for progress lines)."""

    number: int
    best: float
    start: float
    evaluations: int
    evaluations_per_s: float
    budget_used: float


@dataclass
class SearchResult:
    table: PolicyTable
    cones_deg: NDArray[np.float64]
    validation_objective: float
    start_objective: float
    fresh: list[ConditionResult]
    fresh_objective: float
    evaluations: int
    generations: int
    nominal_s: float
    history: list[float] = field(default_factory=list)
    chosen: str = "best candidate"

    def figures(self) -> dict[str, Any]:
        """T, D, E, S {mean, std} over the arrived fresh runs of every distance, and the
        arrived fraction."""
        out: dict[str, Any] = {}
        arrived = np.concatenate([r.arrived for r in self.fresh])
        for key, name in (("T_s", "time_s"), ("D_um", "deviation_um"),
                          ("E_J_mm2", "energy_j_mm2"), ("S_um", "path_um")):
            values = np.concatenate([getattr(r.merit, name)[r.arrived] for r in self.fresh])
            out[key] = mean_std(values)
        out["arrived_fraction"] = float(np.mean(arrived))
        return out


def nominal_cost_s(results: Sequence[ConditionResult]) -> float:
    """The budget an evaluation used (see the module docstring)."""
    steps = tasks = 0
    for r in results:
        steps += int(np.sum(r.merit.steps))
        blocks = math.ceil(len(r.arrived) / RUNS_PER_STREAM)
        tasks += math.ceil(blocks / BLOCKS_PER_TASK)
    return steps / NOMINAL_STEPS_PER_S + tasks * NOMINAL_TASK_S


#: Evaluations a search always makes besides its generations, in units of the start's cost:
#: the validation of three finalists and the fresh evaluation of the winner.
RESERVE_EVALUATIONS = 3 + FRESH_RUNS_FACTOR


class BudgetError(ConfigError):
    """The budget cannot hold the least a search does (bad input, exit 2)."""


def least_budget_s(objective: Objective, settings: EnsembleSettings,
                   search_settings: SearchSettings | None = None) -> float:
    """A lower bound of the nominal budget of the least search (the start, one generation,
    the validation and the fresh evaluation), known before anything runs: every run is at
    least one step, and every task costs :data:`NOMINAL_TASK_S`."""
    cem = search_settings or SearchSettings()
    evaluations = 1 + cem.population + RESERVE_EVALUATIONS
    blocks = math.ceil(settings.runs / RUNS_PER_STREAM)
    tasks = math.ceil(blocks / BLOCKS_PER_TASK) * len(objective.distances_um)
    steps = settings.runs * len(objective.distances_um)
    return evaluations * (tasks * NOMINAL_TASK_S + steps / NOMINAL_STEPS_PER_S)


def evaluate(tables: Sequence[PolicyTable], objective: Objective, settings: EnsembleSettings,
             seed: int, executor: Executor = run_here
             ) -> tuple[list[float], list[list[ConditionResult]], float]:
    """The objective of every table on the same seed, their results (per distance) and the
    nominal cost of it all."""
    conditions = [Condition(f"policy:{t.name}", 63.0, d, policy=t)
                  for t in tables for d in objective.distances_um]
    results = simulate(conditions, settings, seed, executor=executor)
    n = len(objective.distances_um)
    per_table = [results[i * n:(i + 1) * n] for i in range(len(tables))]
    return [objective.of(r) for r in per_table], per_table, nominal_cost_s(results)


def derived_seed(seed: int, purpose: int) -> int:
    """Another seed for the same search (1: validation, 2: the fresh evaluation), derived from
    the training seed but equal to no small seed a user would pick."""
    words = np.random.SeedSequence([seed, 0x5EED, purpose]).generate_state(1, np.uint64)
    return int(words[0] >> np.uint64(2))


def search(family: ConeFamily, start: NDArray[np.float64], objective: Objective,
           settings: EnsembleSettings, seed: int, budget_s: float, name: str,
           executor: Executor = run_here, search_settings: SearchSettings | None = None,
           report: Callable[[Generation], None] | None = None) -> SearchResult:
    """Minimise the objective over ``family`` from ``start`` within ``budget_s`` nominal
    seconds (see the module docstring); deterministic for a seed."""
    cem = search_settings or SearchSettings()
    rng = np.random.default_rng([seed, 0xCE])
    began = time.monotonic()

    def tables(params: NDArray[np.float64]) -> list[PolicyTable]:
        return [family.table(p, f"{name}-candidate") for p in params]

    least = least_budget_s(objective, settings, cem)
    if budget_s < least:
        raise BudgetError(f"--budget-s {budget_s:g}: the least search (the start, one "
                             f"generation of {cem.population}, the validation and the fresh "
                             f"evaluation) needs at least {least:.3g} nominal s with these "
                             "runs and distances; give more, or fewer --runs or distances")
    start = family.clip(start)
    (start_score,), _, spent = evaluate(tables(start[None]), objective, settings, seed, executor)
    reserve = RESERVE_EVALUATIONS * spent  # the validation and the fresh evaluation, to come
    if spent * (1 + cem.population) + reserve > budget_s:
        raise BudgetError(f"--budget-s {budget_s:g}: the start alone cost {spent:.3g} "
                             f"nominal s, so the least search needs about "
                             f"{spent * (1 + cem.population) + reserve:.3g}; give more, or "
                             "fewer --runs or distances")
    best, best_score = start, start_score
    mean, sigma = start.copy(), np.full(family.size, cem.initial_sigma_deg)
    evaluations, generation, last_cost = 1, 0, spent * cem.population
    history = [best_score]
    while spent + last_cost + reserve <= budget_s and sigma.max() > cem.converged_sigma_deg:
        generation += 1
        candidates = family.clip(mean + sigma * rng.standard_normal((cem.population,
                                                                     family.size)))
        scores, _, last_cost = evaluate(tables(candidates), objective, settings, seed, executor)
        spent += last_cost
        evaluations += len(candidates)
        order = np.argsort(scores, kind="stable")
        elite = candidates[order[:cem.elite]]
        mean = cem.smoothing * elite.mean(axis=0) + (1 - cem.smoothing) * mean
        sigma = cem.smoothing * elite.std(axis=0) + (1 - cem.smoothing) * sigma
        if scores[order[0]] < best_score:
            best, best_score = candidates[order[0]], float(scores[order[0]])
        history.append(best_score)
        if report is not None:
            elapsed = time.monotonic() - began
            report(Generation(generation, best_score, start_score, evaluations,
                              evaluations / max(elapsed, 1e-9), spent / budget_s))
    # the winner's curse: the best of hundreds of noisy scores is flattered by its noise.
    # Choose among the start, the best candidate and the final mean on a validation seed.
    finalists = [start, best, family.clip(mean)]
    validated, _, _ = evaluate(tables(np.array(finalists)), objective, settings,
                               derived_seed(seed, 1), executor)
    pick = int(np.argmin(validated))
    best = finalists[pick]
    fresh_settings = replace(settings, runs=min(settings.runs * FRESH_RUNS_FACTOR, MAX_RUNS))
    final = family.table(best, name)
    (fresh_score,), (fresh,), _ = evaluate([final], objective, fresh_settings,
                                           derived_seed(seed, 2), executor)
    return SearchResult(final, best, float(validated[pick]), float(validated[0]), fresh,
                        fresh_score, evaluations, generation, spent, history,
                        ("start", "best candidate", "final mean")[pick])
