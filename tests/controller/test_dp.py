"""``navctl optimize --method dp``: the lattice chain is the model's, its value iteration
converges, its T-optimal table is at least as fast as every fixed cone on common noise, and
the table works wherever a policy does (run, simulate, replay)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from navctl.controller.commands.cli import main
from navctl.controller.policy_files import read_policy, write_policy
from navctl.controller.studies.dp import _polar_kernel as kernel
from navctl.controller.studies.dp.polar import PolarGrid, PolarProblem, table
from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate
from navctl.sim_camera.physics import DiffusionParams, ParticleState, step
from tests.controller.helpers import check_policy_runs_simulates_and_replays

COARSE = PolarGrid(0.25, 7.5, 7.5, margin_um=6.0)
DISTANCE_UM = 10.0


@pytest.fixture(scope="module")
def solved() -> tuple[PolarProblem, object]:
    problem = PolarProblem(DISTANCE_UM, COARSE, EnsembleSettings())
    return problem, problem.solve(tol_s=0.05)


@pytest.fixture(scope="module")
def dp_table(solved, tmp_path_factory) -> Path:
    _problem, solution = solved
    path = tmp_path_factory.mktemp("dp") / "dp-10um.json"
    write_policy(path, table(solution, "dp-10um", "test", {"method": "dp"}))
    return path


def test_the_kernel_conserves_probability_and_has_the_models_moments(solved):
    problem, _ = solved
    # each factor is normalised, so a row (the absorbed mass included) sums to 1
    assert np.allclose(problem.r_w.sum(axis=-1), 1.0, atol=1e-12)
    assert np.allclose(problem.a_w.sum(axis=-1), 1.0, atol=1e-12)
    assert np.allclose(problem.p_w.sum(axis=-1), 1.0, atol=1e-12)
    absorbed = np.where(problem.r_lo[..., None] + np.arange(problem.r_w.shape[-1]) < 0,
                        problem.r_w, 0.0).sum(axis=-1)
    assert absorbed[0].max() > 0.3 and absorbed[-10:].max() == 0.0  # at the target, and not
    # the lattice mean of r' from a node 6 µm out, swimming at alpha = 30°, against the
    # physics of the simulated rig itself (200 000 steps)
    i, j, m, k = 24, 4, 0, 1
    r, alpha, psi = problem.r_nodes[i], problem.a_nodes[j], problem.p_nodes[m]
    lattice_r = problem.radius + (problem.r_lo[i, j, m, k] + np.arange(problem.r_w.shape[-1])
                                  + 0.5) * problem.h_r
    mean_r = float(problem.r_w[i, j, m, k] @ lattice_r)
    n = 200_000
    state = ParticleState.create([0.0, 0.0], alpha, psi, n=n)
    step(state, 0.2, 0.5, DiffusionParams(), np.random.default_rng(1))
    sampled = np.hypot(r - state.r_um[:, 0], state.r_um[:, 1])
    assert abs(mean_r - sampled.mean()) < 4 * sampled.std() / math.sqrt(n)


def test_value_iteration_converges_and_is_stable_under_refinement(solved):
    problem, solution = solved
    assert solution.converged and solution.error_bound_s < 0.05
    # the Jacobi residual of the Bellman equation at the solution
    w = np.zeros((1, *problem.shape))
    kernel.contract_all(solution.values_s, problem.p_w, w)
    out, act = np.empty(problem.shape), np.zeros(problem.shape, np.int64)
    kernel.bellman(solution.values_s, w, problem.costs, problem.classes,
                   np.full(problem.shape, -1, np.int64), problem.r_lo, problem.r_w,
                   problem.a_lo, problem.a_w, out, act)
    assert np.max(np.abs(out - solution.values_s)) < 1e-3
    finer = PolarProblem(DISTANCE_UM, PolarGrid(0.2, 6.0, 6.0, margin_um=6.0),
                         EnsembleSettings()).solve(tol_s=0.05)
    # measured: 170.0 s and 168.6 s (the finer lattice a little faster); bound: 2 %
    assert abs(finer.start_value_s / solution.start_value_s - 1) < 0.02
    # the optimum is below the chain's own value of any fixed cone
    for alpha0 in (45.0, 63.0, 80.0):
        cone, _, ok = problem.evaluate(problem.cone_action(alpha0), problem.costs)
        assert ok and solution.start_value_s <= cone + 1e-6


def test_the_dp_table_beats_or_equals_every_fixed_cone_on_common_noise(solved, dp_table):
    _problem, solution = solved
    settings = EnsembleSettings(runs=1500)
    cones = [float(a) for a in range(40, 101, 10)]
    conditions = [Condition("policy:dp", 63.0, DISTANCE_UM, policy=read_policy(str(dp_table)))]
    conditions += [Condition("onoff", a, DISTANCE_UM) for a in cones]
    results = simulate(conditions, settings, seed=11)
    dp_t = results[0].every_run.time_s
    for alpha0, result in zip(cones, results[1:], strict=True):
        diff = dp_t - result.every_run.time_s
        se = diff.std(ddof=1) / math.sqrt(len(diff))
        # paired on the same noise: the table is not slower by more than 1 SE of the
        # difference (it is ahead of most cones by several)
        assert diff.mean() <= se, (alpha0, diff.mean(), se)
    # and the Bellman value is the table's measured T, within 3 SE and the lattice's 2 %
    se_t = dp_t.std(ddof=1) / math.sqrt(len(dp_t))
    assert abs(dp_t.mean() - solution.start_value_s) < 3 * se_t + 0.02 * dp_t.mean()


def test_a_dp_table_runs_simulates_and_replays(capsys, tmp_path, dp_table):
    check_policy_runs_simulates_and_replays(dp_table, DISTANCE_UM, tmp_path, capsys)


@pytest.mark.parametrize(("argv", "named"), [
    (["--method", "xyz"], "--method"),
    (["--method", "dp", "--weight-d", "10", "--distance", "10", "30"], "--weight-d"),
    (["--method", "dp", "--epsilon", "0.01"], "lattice spacing"),
])
def test_bad_dp_input_exits_2_in_one_line(capsys, tmp_path, argv, named):
    code = main(["optimize", *argv, "--out", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert code == 2
    assert named in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err


def test_a_tilt_step_wider_than_the_tilts_range_folds_as_often_as_it_needs():
    # the idle step of rotation control (epsilon 50: sigma 70°) against 90° of tilt: E cos 2psi'
    # = cos 2psi exp(-2 sigma^2), whatever the folds (cos 2psi is even about 0 and pi/2)
    n_a, n_p, h = 6, 15, 0.5 * math.pi / 15
    psi = (np.arange(n_p) + 0.5) * h
    sigma = math.sqrt(2 * 50 * DiffusionParams().rotational_1_s * 0.5)
    half = math.ceil(4.5 * sigma / h)
    w = np.exp(-0.5 * ((np.arange(2 * half + 1) - half) * h / sigma) ** 2)[None, :]
    out = np.zeros((1, n_a, n_p))
    kernel.tilt_contract(np.tile(np.cos(2 * psi), (n_a, 1)), w / w.sum(), out)
    assert np.allclose(out[0], np.cos(2 * psi) * math.exp(-2 * sigma ** 2), atol=2e-3)
