"""The lateral Bellman solver (the state for D): its chain conserves probability and has the
model's moments, its value iteration converges, at lambda = 0 it agrees with the polar solver
(the same model on another state), a weight on y^2 buys less deviation for more time, and its
table is the lattice's policy, mirrored, wherever a policy is looked up.

On a physics with more diffusion than the paper's (D_T 0.1 µm^2/s, D_R 0.03 1/s), so that a
0.5 µm x 15° x 15° lattice is fine enough and a solve takes seconds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navctl.controller.policy_files import read_policy, write_policy
from navctl.controller.studies.dp import solve as dp
from navctl.controller.studies.dp.lateral import (
    CYCLE_SWEEPS,
    LateralGrid,
    LateralProblem,
    _coarsen,
    _interpolate,
    table,
)
from navctl.controller.studies.dp.polar import PolarGrid, PolarProblem
from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate
from navctl.controller.studies.optimize import Objective
from navctl.sim_camera.physics import DiffusionParams, ParticleState, step
from navctl.strategies.params import StrategyParams
from navctl.strategies.policy import Policy
from tests.controller.helpers import check_policy_runs_simulates_and_replays

SETTINGS = EnsembleSettings(diffusion=DiffusionParams(translational_um2_s=0.1,
                                                      rotational_1_s=0.03))
GRID = LateralGrid(0.5, 15.0, 15.0, behind_um=10.0, beyond_um=10.0, side_um=12.0)
#: Walls nearer: a lattice a third the size, for what does not compare values with polar's.
SMALL = LateralGrid(0.5, 15.0, 15.0, behind_um=5.0, beyond_um=5.0, side_um=7.0)
DISTANCE_UM = 6.0


@pytest.fixture(scope="module")
def problem() -> LateralProblem:
    return LateralProblem(DISTANCE_UM, GRID, SETTINGS)


@pytest.fixture(scope="module")
def solved(problem):
    return problem.solve(tol_s=0.05)


def test_the_chain_conserves_probability_and_has_the_models_moments(problem):
    for w in (problem.x_w, problem.y_w, problem.phi_w, problem.psi_w):
        assert np.allclose(w.sum(axis=-1), 1.0, atol=1e-12)
    # one step of every node with the target's mask lifted: the folds (y = 0, tilt 0 and
    # pi/2, heading) and the walls keep every walker
    saved = problem.mask.copy()
    problem.mask[:] = 1.0
    try:
        apply, _ = problem.operator(np.zeros(problem.costs.shape),
                                    np.ones(problem.shape, np.int64))
        assert np.allclose(apply(np.ones(problem.shape)), 1.0, atol=1e-12)
        # the mean displacement along y from a node off the line, swimming at 45° from e_x,
        # against the simulated rig's own physics (200 000 steps)
        j = int(np.argmin(np.abs(problem.phi_nodes - math.radians(52.5))))
        m, i, k = 1, 20, 8
        y = np.ascontiguousarray(np.broadcast_to(problem.y_nodes, problem.shape))
        lattice_dy = apply(y)[j, m, i, k] - problem.y_nodes[k]
    finally:
        problem.mask[:] = saved
    n = 200_000
    state = ParticleState.create([0.0, 0.0], problem.phi_nodes[j], problem.psi_nodes[m], n=n)
    step(state, SETTINGS.v_max_um_s, SETTINGS.dt_s, SETTINGS.diffusion,
         np.random.default_rng(1))
    sampled = state.r_um[:, 1]
    assert abs(lattice_dy - sampled.mean()) < 4 * sampled.std() / math.sqrt(n)


def test_value_iteration_converges_and_agrees_with_the_polar_solver(problem, solved):
    assert solved.converged and solved.error_bound_s < 0.05
    apply, _ = problem.operator(problem.costs)
    assert np.max(np.abs(apply(solved.values_s) - solved.values_s)) < 1e-3
    polar = PolarProblem(DISTANCE_UM, PolarGrid(0.5, 15.0, 15.0, margin_um=10.0), SETTINGS)
    t_star = polar.solve(tol_s=0.05).start_value_s
    # measured: 93.7 s and 94.5 s; the lateral walls reflect (10 µm out: 0.8 % faster; 6 µm
    # out: 12 %), the polar one is 10 µm past the start
    assert abs(solved.start_value_s / t_star - 1) < 0.02
    # the optimum is below the chain's own value of fixed cones
    for alpha0 in (45.0, 80.0):
        cone, _, ok = problem.evaluate(problem.cone_action(alpha0), problem.costs, tol_s=0.2)
        assert ok and solved.start_value_s <= cone + 1e-6


def test_the_bellman_sweep_is_the_minimum_over_each_actions_own_sweep(problem):
    # T V = min over actions a of T_a V, node by node, and its actions are the argmin: the
    # kernel's two paths (every action free; one action a node) are the same operator
    rng = np.random.default_rng(3)
    v = 50.0 + 10.0 * rng.random(problem.shape)
    apply, act = problem.operator(problem.costs)
    best = apply(v).copy()
    per_action = []
    for a in range(len(problem.speeds)):
        apply_a, _ = problem.operator(problem.costs, np.full(problem.shape, a, np.int64))
        per_action.append(apply_a(v))
    stacked = np.stack(per_action)
    assert np.allclose(best, stacked.min(axis=0), rtol=0, atol=1e-9)
    assert np.array_equal(act, stacked.argmin(axis=0))
    # a result stays valid through the next call (the operator writes two arrays in turn)
    first = apply(v)
    kept = first.copy()
    apply(2.0 * v)
    assert np.array_equal(first, kept)


def test_the_coarse_start_is_near_the_fixed_point_and_leads_to_the_same_one(problem, solved):
    start = problem.coarse_start()
    assert start.shape == problem.shape
    outside = problem.mask[None, None] > 0  # inside the target the values are never read
    error = np.abs(start - solved.values_s)[np.broadcast_to(outside, problem.shape)]
    cold = np.abs(problem.initial() - solved.values_s)[np.broadcast_to(outside, problem.shape)]
    # measured: mean 15 s against 40 s from the plain start, the largest 30 s against 99 s;
    # 180 sweeps against 210
    assert np.mean(error) < 0.5 * np.mean(cold), (np.mean(error), np.mean(cold))
    assert np.max(error) < 0.5 * np.max(cold), (np.max(error), np.max(cold))
    # from the plain start (solve's default is the coarse one) the same values, within bounds
    plain = problem.solve(tol_s=0.05, initial=problem.initial())
    assert plain.converged
    assert np.max(np.abs(plain.values_s - solved.values_s)) <= (plain.error_bound_s
                                                               + solved.error_bound_s)


def test_a_coarse_correction_removes_most_of_a_smooth_error(problem, solved):
    # the solved policy's values V_pi (within 0.05 s), and an iterate 10 % below them: an
    # error as smooth as the values, 0 at the target, corrected from its residual alone
    apply, _ = problem.operator(problem.costs, solved.action)
    guess = 0.9 * solved.values_s
    corrected = guess + problem.correction(apply(guess) - guess, solved.action)
    outside = np.broadcast_to(problem.mask[None, None] > 0, problem.shape)
    before = np.max(np.abs(solved.values_s - guess)[outside])
    after = np.max(np.abs(solved.values_s - corrected)[outside])
    assert after < 0.2 * before, (before, after)  # measured: 38 s before, 3.0 s after


def test_the_two_level_cycle_reaches_the_plain_fixed_point_in_fewer_sweeps(problem):
    plain = LateralProblem(DISTANCE_UM, GRID, SETTINGS, coarse_levels=0)
    assert plain.coarse is None
    one_level = plain.solve(tol_s=0.05)
    two_level = problem.solve(tol_s=0.05, initial=problem.initial())
    assert one_level.converged and two_level.converged
    assert np.max(np.abs(one_level.values_s - two_level.values_s)) <= (
        one_level.error_bound_s + two_level.error_bound_s)
    # measured: 173 sweeps against 210 (on this small lattice the error is rarely smooth; at
    # 30 µm on the front's lattice, 164 against 620)
    assert two_level.sweeps < one_level.sweeps, (two_level.sweeps, one_level.sweeps)


def test_a_solve_stopped_at_its_budget_bounds_its_start_value(problem, solved):
    stopped = problem.solve(tol_s=0.05, max_sweeps=40, initial=problem.initial())
    assert not stopped.converged and stopped.sweeps == 40
    # the start value's own bound is finite, within the bound of every value, and holds
    assert stopped.start_bound_s <= stopped.error_bound_s < math.inf
    error = abs(stopped.start_value_s - solved.start_value_s)
    assert error <= stopped.start_bound_s + solved.start_bound_s, (error, stopped.start_bound_s)
    assert solved.start_bound_s <= solved.error_bound_s < 0.05


def test_every_budget_of_sweeps_stops_within_it():
    # budgets around the cycle's ends (20 Anderson sweeps, one that measures the residual,
    # a correction): a budget that ends right after a correction is the edge
    problem = LateralProblem(DISTANCE_UM, SMALL, SETTINGS)
    for budget in (1, CYCLE_SWEEPS - 1, CYCLE_SWEEPS, CYCLE_SWEEPS + 1, CYCLE_SWEEPS + 2,
                   2 * (CYCLE_SWEEPS + 1)):
        stopped = problem.solve(tol_s=1e-9, max_sweeps=budget, initial=problem.initial())
        assert not stopped.converged
        assert budget - 1 <= stopped.sweeps <= budget, (budget, stopped.sweeps)
        assert np.isfinite(stopped.start_value_s)


def test_interpolation_is_linear_between_nodes_periodic_or_held_at_the_ends():
    src = np.array([0.5, 1.5, 2.5, 3.5])
    dst = np.array([0.25, 0.75, 1.0, 3.25, 3.75])
    values = np.stack([src, 2 * src])  # axis 1 varies along the nodes
    held = _interpolate(values, 1, src, dst, None)
    assert np.allclose(held, np.stack([np.clip(dst, 0.5, 3.5), 2 * np.clip(dst, 0.5, 3.5)]))
    # periodic over 4: past 3.5 towards 4.5 (= 0.5) the value goes back from 3.5 to 0.5
    wrapped = _interpolate(values, 1, src, dst, 4.0)
    assert np.allclose(wrapped[0], [1.25, 0.75, 1.0, 3.25, 2.75])


def _coarsen_by_recounting(values, edges, max_cells):
    """The lossy merge counted from scratch, pair by pair, before every merge: the most alike
    pair (fewest differing cells per cell of a slab; the first axis, then the first pair, of
    equals) loses its second slab."""
    edges = [np.asarray(e, np.float64) for e in edges]
    while values.size > max_cells:
        scores = [(np.count_nonzero(np.take(values, i, axis) != np.take(values, i + 1, axis))
                   / (values.size / values.shape[axis]), axis, i)
                  for axis in range(values.ndim) if values.shape[axis] > 2
                  for i in range(values.shape[axis] - 1)]
        if not scores:
            break
        _, axis, i = min(scores)
        values = np.delete(values, i + 1, axis)
        edges[axis] = np.delete(edges[axis], i + 1)
    return values, edges


def test_the_lossy_merge_keeps_its_counts_as_counting_again_would():
    # the kept-up-to-date counts choose the same merges as counting every pair again, on
    # arrays of every rank, density and budget, ties included (0/1 arrays have many)
    rng = np.random.default_rng(11)
    for _ in range(150):
        shape = tuple(int(n) for n in rng.integers(1, 8, size=rng.integers(1, 5)))
        values = (rng.random(shape) < rng.random()).astype(np.float64)
        edges = [np.arange(n + 1, dtype=np.float64) for n in shape]
        budget = int(rng.integers(1, max(2, values.size)))
        expected, expected_edges = _coarsen_by_recounting(values, edges, budget)
        merged, merged_edges = _coarsen(values, edges, budget)
        assert np.array_equal(merged, expected)
        assert all(np.array_equal(a, b) for a, b in zip(merged_edges, expected_edges,
                                                        strict=True))


def test_a_weight_on_the_offset_buys_less_deviation_for_more_time():
    problem = LateralProblem(DISTANCE_UM, SMALL, SETTINGS)
    solved = problem.solve(tol_s=0.1)
    weighted = LateralProblem(DISTANCE_UM, SMALL, SETTINGS, weight_y2=0.5)
    policy = weighted.solve(tol_s=0.1, initial=solved.values_s)
    figures = []
    for action in (solved.action, policy.action):
        t, _, ok_t = problem.evaluate(action, problem.time_costs(), tol_s=0.1)
        y2, _, ok_y = problem.evaluate(action, problem.y2_costs(), tol_s=0.1)
        assert ok_t and ok_y
        figures.append((t, y2))
    (t0, y0), (t1, y1) = figures
    # measured: T 78.2 -> 85.5 s, sum y^2 dt 946 -> 773 µm^2 s
    assert t1 > t0 and y1 < 0.9 * y0, figures
    # the weighted solution's value is its own J = T + lambda sum y^2 dt
    assert policy.start_value_s == pytest.approx(t1 + 0.5 * y1, rel=4e-3)


def test_the_table_is_the_lattices_policy_mirrored(problem, solved):
    # a window over the whole lattice, which fits the cell limit: no lossy merge
    t = table(problem, solved, "dpd-test", "test", {"method": "dp"},
              window_um=(GRID.behind_um, GRID.beyond_um, GRID.side_um))
    lookup, params = Policy("policy:dpd-test", t), StrategyParams(SETTINGS.v_max_um_s)
    rng = np.random.default_rng(4)
    n = 400
    i = rng.integers(0, problem.shape[2], n)
    k = rng.integers(0, problem.shape[3], n)
    j = rng.integers(0, problem.shape[0], n)
    m = rng.integers(0, problem.shape[1], n)
    x, y = problem.x_nodes[i], problem.y_nodes[k]
    phi, psi = problem.phi_nodes[j], problem.psi_nodes[m]
    p = np.stack([np.cos(phi), np.sin(phi)], axis=1) * np.cos(psi)[:, None]
    start, target = np.zeros((n, 2)), np.tile([DISTANCE_UM, 0.0], (n, 1))
    expected = problem.speeds[solved.action[j, m, i, k]] * SETTINGS.v_max_um_s
    above = lookup(np.stack([x, y], axis=1), p, start, target, params)
    below = lookup(np.stack([x, -y], axis=1), p * [1.0, -1.0], start, target, params)
    assert np.array_equal(above, expected) and np.array_equal(below, expected)


def test_the_bellman_value_is_the_tables_measured_time(problem, solved):
    t = table(problem, solved, "dpd-test", "test", {"method": "dp"})
    result = simulate([Condition("policy:dpd-test", 63.0, DISTANCE_UM, policy=t)],
                      EnsembleSettings(runs=2000, diffusion=SETTINGS.diffusion), seed=5)[0]
    times = result.every_run.time_s
    se = times.std(ddof=1) / math.sqrt(len(times))
    # the lattice's value and the sampled model's, within 3 SE and the walls' 2 %
    assert abs(times.mean() - solved.start_value_s) < 3 * se + 0.02 * times.mean()


def test_optimize_dp_with_a_weight_on_d_trades_time_for_deviation():
    # one point of the dp front through the optimize path, against the T-only table (polar),
    # measured on the same seed: the weight buys a smaller D for a longer T
    settings = EnsembleSettings(runs=600, diffusion=SETTINGS.diffusion)
    weighted = dp.run(Objective((DISTANCE_UM,), weight_d=200.0), settings, 3, "dpd", "test",
                      grids=(PolarGrid(0.5, 15.0, 15.0, margin_um=10.0),), lateral_grid=SMALL)
    plain = dp.run(Objective((DISTANCE_UM,)), settings, 3, "dpt", "test",
                   grids=(PolarGrid(0.5, 15.0, 15.0, margin_um=10.0),))
    assert weighted.table.features == ("progress_um", "lateral_um", "heading_deg",
                                       "p_fraction")
    assert weighted.table.trained["weights"]["y2_per_um2"] > 0
    d_w, d_p = (r.figures()["D_um"]["mean"] for r in (weighted, plain))
    t_w, t_p = (r.figures()["T_s"]["mean"] for r in (weighted, plain))
    # measured: D 1.94 against 2.10 µm, T 105 against 91 s (this physics diffuses a lot: most
    # of its D is not the policy's to reduce)
    assert d_w < 0.96 * d_p and t_w > t_p, (d_w, d_p, t_w, t_p)
    # the measured objective is mean(T + W_d D) over the fresh runs
    run = weighted.fresh[0].every_run
    assert weighted.fresh_objective == pytest.approx(
        float(np.mean(run.time_s + 200.0 * run.deviation_um)))


def test_a_lateral_table_runs_simulates_and_replays(capsys, tmp_path):
    problem = LateralProblem(10.0, SMALL, SETTINGS, weight_y2=0.05)
    path = tmp_path / "dpd-10um.json"
    write_policy(path, table(problem, problem.solve(tol_s=0.05), "dpd-10um", "test",
                             {"method": "dp"}))
    check_policy_runs_simulates_and_replays(path, 10.0, tmp_path / "rec", capsys)


def test_rotation_control_turns_the_idle_particle_faster_on_the_lattice():
    # epsilon 50: the idle particle's rotational step (70°) is wider than the tilt's range, so
    # its noise folds several times; E cos(2 psi') = cos(2 psi) exp(-2 sigma^2) whatever the
    # folds (cos 2 psi is even about 0 and about pi/2), per action's rotation class
    settings = EnsembleSettings(diffusion=DiffusionParams(
        translational_um2_s=0.1, rotational_1_s=0.03, epsilon=50.0))
    problem = LateralProblem(DISTANCE_UM, SMALL, settings)
    problem.mask[:] = 1.0
    v = np.ascontiguousarray(np.broadcast_to(np.cos(2 * problem.psi_nodes)[None, :, None, None],
                                             problem.shape))
    for action, epsilon in ((0, 50.0), (1, 1.0)):
        apply, _ = problem.operator(np.zeros(problem.costs.shape),
                                    np.full(problem.shape, action, np.int64))
        var = 2 * 0.03 * epsilon * SETTINGS.dt_s
        expected = np.cos(2 * problem.psi_nodes) * math.exp(-2 * var)
        assert np.allclose(apply(v)[3, :, 10, 5], expected, atol=2e-3), action


def test_the_front_solves_each_weight_in_order_to_a_named_table():
    from navctl.controller.studies.dp import front

    points = front.solve(DISTANCE_UM, (0.5, 0.0), SETTINGS, grid=SMALL)
    assert [p.weight_y2 for p in points] == [0.0, 0.5]
    assert [p.table.name for p in points] == ["dpfront-6um-l0", "dpfront-6um-l0.5"]
    for p in points:
        assert p.solution.converged and p.solution.error_bound_s < front.TOL_S
        assert p.row()["bellman_value_s"] == p.solution.start_value_s
        assert p.table.trained["bellman_error_bound_s"] == p.solution.start_bound_s
        assert p.table.trained["weights"] == {"y2_per_um2": p.weight_y2}
    # a weight on y^2 only adds cost: its value is above that of T alone
    assert points[1].solution.start_value_s > points[0].solution.start_value_s


def test_the_report_writes_the_fronts_tables_and_removes_those_of_other_weights(tmp_path,
                                                                                monkeypatch):
    from navctl.controller.studies.dp import front
    from navctl.controller.studies.policy_report import solve_dp_front

    monkeypatch.setattr(front, "SETUPS", {DISTANCE_UM: front.Setup(
        DISTANCE_UM, SMALL, (2.0, 2.0, 4.0), (0.5,), (100.0, 1.0))})
    for stale in ("dpfront-6um-l0.2", "dpfront-60um-l0.2", "front-6um-w10"):
        (tmp_path / f"{stale}.json").write_text("{}")
    logged: list[str] = []
    records = dict(solve_dp_front(tmp_path, [DISTANCE_UM], logged.append, SETTINGS))
    assert [r["name"] for r in records["6"]["points"]] == ["dpfront-6um-l0.5"]
    assert sorted(p.stem for p in tmp_path.iterdir()) == [
        "dpfront-60um-l0.2", "dpfront-6um-l0.5", "front-6um-w10"]  # only 6 µm's dp tables
    assert read_policy(str(tmp_path / "dpfront-6um-l0.5.json")).name == "dpfront-6um-l0.5"
    assert any("dpfront-6um-l0.2 removed" in line for line in logged)
