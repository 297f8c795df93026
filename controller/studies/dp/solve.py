"""``navctl optimize --method dp``: the Bellman-optimal table, its convergence and its check.

The polar solver (:mod:`navctl.controller.studies.dp.polar`) is solved on a sequence of grids,
each finer than the one before (:data:`LEVELS`); the table of the finest is the result, and the
change of the start value from the level before it is the grid-refinement error that is
reported beside it. The optimal policy of T (and of T + W_e E) is a function of the state
alone, whatever the start, so one solution with r_max beyond the farthest distance serves every
``--distance``. The table is then measured by the ensemble on a fresh seed, like a ``cem``
result: the Bellman value at the start and that measurement must agree within their standard
error and the refinement error (they are the same model, one as a lattice chain, one sampled).

With ``--weight-d W`` (one distance) the lateral solver
(:mod:`navctl.controller.studies.dp.lateral`) solves one point of the dp front, the policy of
E[T + lambda sum y^2 dt + W_e E] at the lambda of W (:func:`dp.front.lambda_for`), on one grid;
its Bellman value is that objective's, not mean(T + W D), which the fresh runs measure.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from navctl.controller.studies.dp import front, navctl_version
from navctl.controller.studies.dp.lateral import LateralGrid, LateralProblem
from navctl.controller.studies.dp.lateral import table as lateral_table
from navctl.controller.studies.dp.polar import PolarGrid, PolarProblem, PolarSolution, table
from navctl.controller.studies.ensemble import (
    Condition,
    ConditionResult,
    EnsembleSettings,
    Executor,
    mean_std,
    run_here,
    simulate,
)
from navctl.controller.studies.optimize import Objective, derived_seed
from navctl.strategies.policy import PolicyTable

#: The grids of a dp solve, coarse to fine (the last gives the table).
LEVELS = (PolarGrid(0.25, 7.5, 7.5), PolarGrid(0.2, 6.0, 6.0))
#: The finest grid, for the report's limit (T*).
FINE = PolarGrid(0.15, 4.5, 4.5)
#: Convergence tolerance of the value iteration at the start (s).
TOL_S = 0.05


@dataclass
class Level:
    grid: PolarGrid | LateralGrid
    shape: tuple[int, ...]
    start_values_s: list[float]  # one per distance
    sweeps: int
    error_bound_s: float
    converged: bool
    build_s: float
    solve_s: float

    def row(self) -> dict[str, Any]:
        return {"grid": self.grid.label(), "nodes": list(self.shape),
                "bellman_value_s": float(np.mean(self.start_values_s)),
                "per_distance_s": self.start_values_s, "sweeps": self.sweeps,
                "error_bound_s": self.error_bound_s, "converged": self.converged,
                "build_s": self.build_s, "solve_s": self.solve_s}


@dataclass
class DpResult:
    table: PolicyTable
    levels: list[Level]
    fresh: list[ConditionResult]
    fresh_objective: float
    fresh_objective_se: float
    elapsed_s: float = 0.0

    @property
    def bellman_value_s(self) -> float:
        return float(np.mean(self.levels[-1].start_values_s))

    @property
    def refinement_error_s(self) -> float | None:
        if len(self.levels) < 2:
            return None
        return abs(self.bellman_value_s - float(np.mean(self.levels[-2].start_values_s)))

    @property
    def converged(self) -> bool:
        return all(level.converged for level in self.levels)

    def figures(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        arrived = np.concatenate([r.arrived for r in self.fresh])
        for key, name in (("T_s", "time_s"), ("D_um", "deviation_um"),
                          ("E_J_mm2", "energy_j_mm2"), ("S_um", "path_um")):
            values = np.concatenate([getattr(r.merit, name)[r.arrived] for r in self.fresh])
            out[key] = mean_std(values)
        out["arrived_fraction"] = float(np.mean(arrived))
        return out


def check_supported(objective: Objective, settings: EnsembleSettings) -> None:
    """ValueError (one line) for what the dp method does not solve."""
    if objective.weight_d > 0 and len(objective.distances_um) != 1:
        raise ValueError(f"--method dp with --weight-d {objective.weight_d:g} solves one "
                         f"distance (its lattice is the path of one run), got --distance "
                         f"{' '.join(f'{d:g}' for d in objective.distances_um)}")


def start_values(problem: PolarProblem, solution: PolarSolution,
                 distances_um: Sequence[float]) -> list[float]:
    """The Bellman value at the start of each distance (the table's action there)."""
    return [problem.start_value(solution.values_s, problem.start_action(solution.action, d), d)
            for d in distances_um]


def solve_levels(objective: Objective, settings: EnsembleSettings,
                 grids: Sequence[PolarGrid] = LEVELS,
                 log: Callable[[str], None] | None = None
                 ) -> tuple[list[Level], PolarProblem, PolarSolution]:
    """Solve on every grid; the finest problem and solution are returned with the levels."""
    check_supported(objective, settings)
    farthest = max(objective.distances_um)
    levels: list[Level] = []
    problem: PolarProblem | None = None
    solution: PolarSolution | None = None
    for grid in grids:
        problem = PolarProblem(farthest, grid, settings, weight_e=objective.weight_e)
        solution = problem.solve(tol_s=TOL_S)
        values = start_values(problem, solution, objective.distances_um)
        levels.append(Level(grid, problem.shape, values, solution.sweeps,
                            solution.error_bound_s, solution.converged, problem.build_s,
                            solution.solve_s))
        if log is not None:
            log(f"optimize: dp on {grid.label()} ({math.prod(problem.shape)} nodes): Bellman "
                f"value {np.mean(values):.2f} s after {solution.sweeps} sweeps "
                f"({problem.build_s + solution.solve_s:.0f} s)")
    assert problem is not None and solution is not None
    return levels, problem, solution


def _solve_lateral(objective: Objective, settings: EnsembleSettings, name: str,
                   description: str, log: Callable[[str], None] | None,
                   grid: LateralGrid | None) -> tuple[list[Level], PolicyTable]:
    """--weight-d: one point of the dp front (:mod:`navctl.controller.studies.dp.front`), at
    the lambda of W_d, on the lateral lattice (one grid: no refinement error; by default the
    front's grid and window of the nearest distance)."""
    check_supported(objective, settings)
    distance = objective.distances_um[0]
    setup = front.setup_for(distance)
    grid = setup.grid if grid is None else grid
    weight_y2 = front.lambda_for(objective.weight_d, distance)
    problem = LateralProblem(distance, grid, settings, weight_y2=weight_y2,
                             weight_e=objective.weight_e)
    if log is not None:
        log(f"optimize: dp on the lateral lattice {grid.label()} "
            f"({math.prod(problem.shape)} nodes), lambda = {weight_y2:.4g} /µm² for "
            f"--weight-d {objective.weight_d:g}")
    solution = problem.solve(tol_s=front.TOL_S)
    level = Level(grid, problem.shape, [solution.start_value_s], solution.sweeps,
                  solution.error_bound_s, solution.converged, problem.build_s,
                  solution.solve_s)
    trained = provenance([level], objective, settings) | {
        "method": "dp (value iteration on progress, lateral offset, heading, tilt)",
        "weights": {"d_s_per_um": objective.weight_d, "e_s_per_j_mm2": objective.weight_e,
                    "y2_per_um2": weight_y2}}
    return [level], lateral_table(problem, solution, name, description, trained,
                                  window_um=setup.window_um)


def provenance(levels: Sequence[Level], objective: Objective,
               settings: EnsembleSettings) -> dict[str, Any]:
    return {"method": "dp (value iteration on distance, alpha, tilt)",
            "physics": settings.physics(), "distances_um": list(objective.distances_um),
            "weights": {"d_s_per_um": objective.weight_d, "e_s_per_j_mm2": objective.weight_e},
            "levels": [level.row() for level in levels],
            # nothing is sampled: no training runs, no seed (the fresh measurement is the CLI's)
            "runs": None, "seed": None, "navctl": navctl_version()}


def run(objective: Objective, settings: EnsembleSettings, seed: int, name: str,
        description: str, executor: Executor = run_here,
        grids: Sequence[PolarGrid] = LEVELS,
        log: Callable[[str], None] | None = None,
        lateral_grid: LateralGrid | None = None) -> DpResult:
    """Solve, write the table in memory and measure it on the fresh seed (``settings.runs``
    runs per distance)."""
    began = time.monotonic()
    if objective.weight_d > 0:
        levels, result_table = _solve_lateral(objective, settings, name, description, log,
                                              lateral_grid)
    else:
        levels, _, solution = solve_levels(objective, settings, grids, log)
        result_table = table(solution, name, description,
                             provenance(levels, objective, settings))
    conditions = [Condition(f"policy:{name}", 63.0, d, policy=result_table)
                  for d in objective.distances_um]
    fresh = simulate(conditions, settings, derived_seed(seed, 2), executor=executor)
    per_run = [r.every_run.time_s + objective.weight_d * r.every_run.deviation_um
               + objective.weight_e * r.every_run.energy_j_mm2
               for r in fresh if r.every_run is not None]
    means = [float(np.mean(v)) for v in per_run]
    ses = [float(np.std(v, ddof=1) / math.sqrt(len(v))) for v in per_run]
    se = math.sqrt(sum(s * s for s in ses)) / len(ses)
    return DpResult(result_table, levels, fresh, float(np.mean(means)), se,
                    time.monotonic() - began)
