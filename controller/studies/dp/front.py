"""The D-weighted dp front: lateral Bellman policies for a few weights lambda on the offset.

Each point is the policy that minimises E[sum of dt (1 + lambda y^2)] on the lateral lattice
(:mod:`navctl.controller.studies.dp.lateral`), written as a ``navctl-policy/1`` table named
``dpfront-<l>um-l<lambda>``; the ensemble then measures its (T, D) like any table (the report,
:mod:`navctl.controller.studies.policy_report`, puts them beside the cem front). Each weight
is solved from its own coarse start (:meth:`LateralProblem.coarse_start`) by the two-level
cycle of :meth:`LateralProblem.iterate` (Anderson sweeps, each twenty followed by a coarse
correction).

``navctl optimize --method dp --weight-d W`` solves one point, at the lambda of
:func:`lambda_for`: for mean(T + W D) with D = sqrt(sum y^2 dt / T) per run, the first-order
condition at a point (T, D) of the front gives lambda = W / (2 D T) (the Lagrange multiplier
of E sum y^2 dt against T, with the T-dependence of D dropped); D and T are taken from the
T-optimal policy's measured figures at the distance, a fixed reference, so that lambda is a
function of W and l alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from navctl.controller.studies.dp import navctl_version
from navctl.controller.studies.dp.lateral import LateralGrid, LateralProblem, LateralSolution, table
from navctl.controller.studies.ensemble import EnsembleSettings
from navctl.strategies.policy import PolicyTable


@dataclass(frozen=True)
class Setup:
    """What the front uses at one distance: the lattice (the spacings are the polar solver's
    coarse grid; the walls are where runs of the D-weighted policies rarely go), the window
    the tables cover inside it (µm behind the start, past the target, from the line), the
    weights lambda (1/µm^2) of the shipped front, and (T s, D µm) of the T-optimal table
    measured in docs/policies.md (seed 7, 1200 runs): the reference point of
    :func:`lambda_for`."""

    distance_um: float
    grid: LateralGrid
    window_um: tuple[float, float, float]
    lambdas: tuple[float, ...]
    reference: tuple[float, float]


#: At 100 µm runs stray about twice as far from the line as at 30 µm, and the walls and the
#: window are wider: with walls 20 µm from the line (21.7 M nodes), lambda 0.003 had a Bellman
#: value 36 s (1.4 %) below that with walls at 30 µm, and a table on a 14 µm window measured
#: J 2676 +- 34 s against it; lambda 0.0015 measured 2716 +- 40 s against 2317 s. With walls
#: at 30 µm and a 24 µm window (32.6 M nodes): lambda 0.003 2570 +- 29 s against 2559 s,
#: lambda 0.0015 2382 +- 26 s against 2389 s (seed 7, 1200 runs).
#: At 30 µm, walls 14 µm out made the Bellman value 0.7 % low (lambda 0.01: 857.7 s against
#: 863.6 s with walls at 20 µm), and its table's measured J 2.2 % above it (876 +- 5 s; with
#: walls at 20 µm 871 +- 5 s, 0.9 % above; seed 7, 19200 runs). The weights are where the cem
#: tables were, so that a dp table is measured at each one's D, and at 30 µm 0.003 for the fast
#: end: it dominates OnOff 63° (T 697.5 +- 3.5 s, D 4.36 µm against 708.9 +- 3.5 s, 4.60 µm),
#: which lambda 0.005 did not (711 +- 4 s, 4.14 µm).
SETUPS = {30.0: Setup(30.0, LateralGrid(0.25, 7.5, 7.5, behind_um=8.0, beyond_um=10.0,
                                        side_um=20.0), (3.0, 4.0, 8.0),
                      (0.003, 0.01, 0.02, 0.07, 0.3), (673.0, 4.93)),
          100.0: Setup(100.0, LateralGrid(0.25, 7.5, 7.5, behind_um=8.0, beyond_um=10.0,
                                          side_um=30.0), (3.0, 4.0, 24.0),
                       (0.001, 0.004, 0.012), (2102.0, 11.88))}
#: The value iteration's error bound at which it stops (s): every value within 0.5 s, of a
#: J of 800-5000 s whose ensemble measurement has an SE of 15-25 s (at 30 µm, from 0.05 s,
#: it saves about a tenth of the sweeps).
TOL_S = 0.5


@dataclass
class FrontPoint:
    weight_y2: float
    table: PolicyTable
    solution: LateralSolution
    shape: tuple[int, int, int, int]

    def row(self) -> dict[str, Any]:
        s = self.solution
        return {"lambda_per_um2": self.weight_y2, "name": self.table.name,
                "nodes": list(self.shape), "bellman_value_s": s.start_value_s,
                "sweeps": s.sweeps, "error_bound_s": s.error_bound_s,
                "start_error_bound_s": s.start_bound_s,
                "converged": s.converged, "build_s": s.build_s, "solve_s": s.solve_s,
                "table_cells": list(self.table.shape)}


def front_name(distance_um: float, weight_y2: float) -> str:
    return f"dpfront-{distance_um:g}um-l{weight_y2:g}"


def setup_for(distance_um: float) -> Setup:
    """The setup of the nearest tabulated distance."""
    return SETUPS[min(SETUPS, key=lambda d: abs(d - distance_um))]


def lambda_for(weight_d: float, distance_um: float) -> float:
    """lambda (1/µm^2) for the objective mean(T + ``weight_d`` D): W / (2 D T) at the
    reference point of the nearest tabulated distance, scaled to ``distance_um``."""
    closest = setup_for(distance_um)
    t_s, d_um = closest.reference
    scale = distance_um / closest.distance_um  # T and D grow about linearly with l
    return weight_d / (2.0 * d_um * scale * t_s * scale)


def solve(distance_um: float, weights_y2: Sequence[float], settings: EnsembleSettings,
          grid: LateralGrid | None = None, log: Callable[[str], None] | None = None,
          names: Callable[[float, float], str] = front_name) -> list[FrontPoint]:
    """One table per lambda, in increasing order, on ``grid`` (by default the one of the
    nearest distance in :data:`SETUPS`)."""
    setup = setup_for(distance_um)
    grid = setup.grid if grid is None else grid
    points: list[FrontPoint] = []
    for weight in sorted(weights_y2):
        problem = LateralProblem(distance_um, grid, settings, weight_y2=weight)
        solution = problem.solve(tol_s=TOL_S)
        name = names(distance_um, weight)
        description = (f"the dp policy of E[T + {weight:g} sum y^2 dt] at l = "
                       f"{distance_um:g} µm (lateral lattice {grid.label()})")
        trained = {"method": "dp (value iteration on progress, lateral offset, heading, tilt)",
                   "physics": settings.physics(), "distances_um": [distance_um],
                   "weights": {"y2_per_um2": weight}, "lattice": grid.label(),
                   "nodes": list(problem.shape), "bellman_value_s": solution.start_value_s,
                   "bellman_error_bound_s": solution.start_bound_s,
                   "sweeps": solution.sweeps, "converged": solution.converged,
                   "runs": None, "seed": None, "navctl": navctl_version()}
        points.append(FrontPoint(weight, table(problem, solution, name, description, trained,
                                               window_um=setup.window_um), solution, problem.shape))
        if log is not None:
            stopped = "" if solution.converged else (
                f", stopped at the budget: J within {solution.start_bound_s:.1f} s, every value "
                f"within {solution.error_bound_s:.1f} s")
            log(f"dp front: {name} ({problem.shape}): J = {solution.start_value_s:.1f} s after "
                f"{solution.sweeps} sweeps ({problem.build_s + solution.solve_s:.0f} s){stopped}")
    return points


def elapsed(points: Sequence[FrontPoint]) -> float:
    return sum(p.solution.build_s + p.solution.solve_s for p in points)

