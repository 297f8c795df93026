"""The compiled ensemble against the independent scalar model, and its bookkeeping."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import numba
import numpy as np
import pytest

from navctl.controller.studies import _kernel
from navctl.controller.studies.ensemble import (
    Condition,
    EnsembleSettings,
    make_tasks,
    placements,
    run_task,
    simulate,
)
from navctl.controller.studies.observation import EXACT, Observation
from navctl.hardware.calibration import PropulsionCalibration
from navctl.sim_camera.physics import (
    DiffusionParams,
    compiled_separate,
    min_separation_um,
    place,
    separate,
)
from navctl.strategies import STRATEGIES, StrategyParams
from tests.reference_model import run_once


def _close(a: np.ndarray, b: np.ndarray, what: str) -> None:
    """Means agree within 4 combined standard errors."""
    se = math.sqrt(np.var(a, ddof=1) / len(a) + np.var(b, ddof=1) / len(b))
    assert abs(np.mean(a) - np.mean(b)) < 4 * se, (what, np.mean(a), np.mean(b), se)


def test_onoff63_at_30um_agrees_with_the_scalar_reference():
    result = simulate([Condition("onoff", 63, 30)], EnsembleSettings(runs=600), seed=11)[0]
    rng = random.Random(5)
    ref = [run_once("onoff", 63, 30, rng) for _ in range(300)]
    assert result.arrived.all() and all(r.arrived for r in ref)
    for name, ours in [("T", result.merit.time_s), ("D", result.merit.deviation_um),
                       ("E", result.merit.energy_j_mm2), ("S", result.merit.path_um)]:
        _close(ours, np.array([getattr(r, name) for r in ref]), name)


def test_rotation_control_agrees_with_the_scalar_reference():
    settings = EnsembleSettings(runs=400, diffusion=DiffusionParams(epsilon=50.0))
    result = simulate([Condition("onoff", 63, 30)], settings, seed=2)[0]
    rng = random.Random(6)
    ref = np.array([run_once("onoff", 63, 30, rng, epsilon=50.0).T for _ in range(200)])
    _close(result.merit.time_s, ref, "T with epsilon = 50")


def test_uncontrolled_arrival_fraction_agrees_with_the_scalar_reference():
    settings = EnsembleSettings(runs=600, max_duration_s=1200)
    ours = simulate([Condition("always-on", 63, 12)], settings, seed=3)[0].arrived
    rng = random.Random(7)
    ref = np.array([run_once("always-on", 63, 12, rng, max_duration=1200).arrived
                    for _ in range(250)], dtype=float)
    assert 0.1 < ref.mean() < 0.9  # a fraction worth comparing
    _close(ours.astype(float), ref, "arrival fraction")


def test_compiled_laws_equal_the_numpy_laws(rng):
    n = 20_000
    r = rng.uniform(-20, 60, (n, 2))
    p = rng.uniform(-1, 1, (n, 2))
    alpha0 = rng.uniform(0.05, math.pi, n)
    targets = rng.uniform(-60, 60, (n, 2))
    for name, strategy in STRATEGIES.items():
        compiled = _kernel._laws[strategy.law.__name__]
        ours = strategy(r, p, [0, 0], targets, StrategyParams(alpha0_rad=alpha0))
        theirs = np.array([compiled(r[i, 0], r[i, 1], p[i, 0], p[i, 1], 0.0, 0.0, targets[i, 0],
                                    targets[i, 1], 0.2, alpha0[i], 4.2) for i in range(n)])
        # Not bit equality: numba calls the C library's atan2, numpy its own SIMD version on
        # some CPUs (AVX-512), and the two may differ in the last bit (seen: 522 of 20 000
        # LinScl speeds, by 5.6e-17 µm/s). 1e-12 µm/s is 10^4 times that and 10^11 times
        # below any speed that matters. A cone decision could flip only for an angle within a
        # few ulp (~1e-15 rad) of alpha0, which 20 000 random inputs hit with a probability of
        # about 1e-11, so the on/off laws still match everywhere.
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12, err_msg=name)


def test_same_seed_same_numbers_whatever_the_threads_and_the_sweep():
    settings = EnsembleSettings(runs=64, max_duration_s=3600)
    alone = simulate([Condition("onoff", 63, 30)], settings, seed=4)[0]
    in_sweep = simulate([Condition("onoff", 32, 30), Condition("onoff", 63, 30)], settings,
                        seed=4)[1]
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        single = simulate([Condition("onoff", 63, 30)], settings, seed=4)[0]
    finally:
        numba.set_num_threads(threads)
    other_seed = simulate([Condition("onoff", 63, 30)], settings, seed=5)[0]
    for twin in (in_sweep, single):
        # A run is computed start to finish by one thread, in order, from its own block's
        # stream, with the same machine code whatever the thread count: its step count (hence
        # T and arrival) must be identical. The sums are compared to 1e-9 relative, so that a
        # numba that vectorised a reduction differently would still pass while any change in
        # the random numbers (differences of order 1) fails.
        np.testing.assert_array_equal(twin.merit.steps, alone.merit.steps)
        np.testing.assert_array_equal(twin.arrived, alone.arrived)
        np.testing.assert_allclose(twin.merit.path_um, alone.merit.path_um, rtol=1e-9)
        np.testing.assert_allclose(twin.merit.energy_j_mm2, alone.merit.energy_j_mm2,
                                   rtol=1e-9)
    assert not np.array_equal(other_seed.merit.time_s, alone.merit.time_s, equal_nan=True)


def test_runs_that_do_not_arrive_are_left_out_of_the_statistics():
    settings = EnsembleSettings(runs=50, max_duration_s=60)
    result = simulate([Condition("off", 63, 30)], settings, seed=1)[0]
    assert result.arrived_fraction == 0.0
    assert np.all(np.isnan(result.merit.time_s))
    row = result.summary()
    assert row["T_s"] == {"mean": None, "std": None}
    assert row["runs"] == 50


def test_always_on_energy_is_full_intensity_for_the_whole_run():
    result = simulate([Condition("always-on", 63, 10)], EnsembleSettings(runs=50), seed=1)[0]
    hit = result.arrived
    np.testing.assert_allclose(result.merit.energy_j_mm2[hit], 0.68 * result.merit.time_s[hit])


def test_mindev_keeps_closer_to_the_line_than_onoff_at_100um():
    settings = EnsembleSettings(runs=200)
    mindev, onoff = simulate([Condition("mindev", 63, 100), Condition("onoff", 76, 100)],
                             settings, seed=8)
    assert np.nanmean(mindev.merit.deviation_um) < 0.5 * np.nanmean(onoff.merit.deviation_um)


def test_a_target_in_another_direction_gives_the_same_statistics():
    plus_x = simulate([Condition("mindev", 63, 20)], EnsembleSettings(runs=300), seed=9)[0]
    tilted = simulate([Condition("mindev", 63, 20)],
                      EnsembleSettings(runs=300, target_direction_rad=2.0), seed=10)[0]
    _close(tilted.merit.time_s, plus_x.merit.time_s, "T, rotated target")
    _close(tilted.merit.deviation_um, plus_x.merit.deviation_um, "D, rotated target")


@pytest.mark.parametrize("cond, message", [
    (Condition("onoff", 0.0, 30), "alpha0"),
    (Condition("onoff", 181.0, 30), "alpha0"),
    (Condition("onoff", 63, 2.0), "target radius"),
    (Condition("onoff", 63, -5.0), "target radius"),
    (Condition("nope", 63, 30), "choose one of"),
])
def test_bad_conditions_are_refused(cond, message):
    with pytest.raises(ValueError, match=message):
        simulate([cond], EnsembleSettings(runs=1), seed=0)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="runs"):
        EnsembleSettings(runs=0)
    with pytest.raises(ValueError, match="dt"):
        EnsembleSettings(dt_s=0.0)
    with pytest.raises(ValueError, match="exceeds"):
        EnsembleSettings(v_max_um_s=0.3, calibration=PropulsionCalibration())


# -- N interacting particles a run ----------------------------------------------------------

def _many_kernel(task, x0, y0, settings, particles=1, observation=EXACT):
    """run_blocks_many on a task's legs with the given starts."""
    s = settings
    out = _kernel.empty_outputs(len(task.xt))
    _kernel.run_blocks_many(
        task.seeds, task.bounds, particles, task.code, *task.policy, *observation, x0, y0,
        task.xt,
        task.yt, task.alpha0, s.v_max_um_s, s.target_diameter_um, s.particle_diameter_um, s.dt_s,
        s.diffusion.translational_um2_s, s.diffusion.rotational_1_s, s.diffusion.epsilon,
        s.calibration.threshold_w_mm2, s.calibration.slope_um_s_per_w_mm2,
        s.calibration.max_intensity_w_mm2, s.max_steps, *out, np.zeros(1, np.uint8))
    return out


#: an observation model: the direction right, |p| halved, a spread of 0.1
SEEN = Observation(np.array([0.0, 1.0]), np.array([0.0, 0.5]), np.array([0.1, 0.1]))


@pytest.mark.parametrize("strategy, observation", [("onoff", None), ("mindev", None),
                                                   ("onoff", SEEN)])
def test_the_many_particle_kernel_with_one_particle_is_the_single_particle_kernel(
        strategy, observation):
    """Same draws in the same order, the same functions: N = 1 from the origin gives the
    single-particle kernel's numbers (steps exactly, sums to rounding), deciding on the exact
    p or on an observed one."""
    settings = EnsembleSettings(runs=48, max_duration_s=3600, observation=observation)
    tasks, _ = make_tasks([Condition(strategy, 63, 20)], settings, seed=6)
    single = run_task(tasks[0])
    zeros = np.zeros(len(tasks[0].xt))
    many = _many_kernel(tasks[0], zeros, zeros, settings,
                        observation=observation.arrays() if observation else EXACT)
    np.testing.assert_array_equal(many[0], single[0])
    np.testing.assert_array_equal(many[1], single[1])
    for a, b in zip(many[2:], single[2:], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=0)


def test_the_kernel_applies_the_hard_core():
    """Two particles swimming head-on along one line, without noise: without a core they pass
    through each other and arrive at l / (sqrt(2) v) on the line; with the 4.2 µm core they
    cannot, and (the head-on contact being unstable, as for real spheres) slide round each
    other: both arrive later and off the line."""
    quiet = dict(runs=1, max_duration_s=600, diffusion=DiffusionParams(0.0, 0.0))
    tasks, _ = make_tasks([Condition("always-on", 63, 30)], EnsembleSettings(**quiet), seed=1)
    task = replace(tasks[0], xt=np.array([30.0, 0.0]), yt=np.array([0.0, 0.0]),
                   alpha0=np.full(2, 1.0), particles=2)
    x0, y0 = np.array([0.0, 30.0]), np.array([0.0, 0.0])
    free = _many_kernel(task, x0, y0, EnsembleSettings(**quiet, particles=2,
                                                       particle_diameter_um=1e-6), particles=2)
    cored = _many_kernel(task, x0, y0, EnsembleSettings(**quiet, particles=2), particles=2)
    free_steps = math.ceil((30.0 - 2.1) / (math.sqrt(2) * 0.2 * 0.5) - 1e-9)
    assert free[1].all() and cored[1].all()
    np.testing.assert_array_equal(free[0], [free_steps, free_steps])
    assert np.all(free[2] / free[0] < 1e-20)  # D^2: on the line
    assert np.all(cored[0] > free_steps + 10)
    assert np.all(cored[2] / cored[0] > 0.1)  # D > 0.3 µm: round the other one


def test_the_ensemble_runs_the_rigs_hard_core_and_it_is_the_models_source(rng):
    """One core for both: the kernel calls the very dispatcher physics.step calls, and that
    compiled code does what the Python source of separate does."""
    assert _kernel._separate is compiled_separate()
    for _ in range(120):
        n = int(rng.integers(2, 16))
        r, _ = place(rng, n, (40.0, 40.0), 4.2, 0.0)
        x = r[:, 0] + rng.normal(0, 1.0, n)
        y = r[:, 1] + rng.normal(0, 1.0, n)
        ours, theirs = (x.copy(), y.copy()), (x.copy(), y.copy())
        a = separate(*ours, r[:, 0].copy(), r[:, 1].copy(), 4.2)
        b = _kernel._separate(*theirs, r[:, 0].copy(), r[:, 1].copy(), 4.2)
        assert a == b
        np.testing.assert_allclose(theirs, ours, rtol=0, atol=1e-12)


def test_ten_particles_in_the_papers_field_give_a_single_runs_statistics():
    """At N = 10 in the 390 x 312 µm field the particles rarely meet: a leg's T and D agree
    with the single-particle runs' within 4 combined standard errors (what the campaign's goal
    of 10 % needs)."""
    condition = Condition("onoff", 63, 30)
    one = simulate([condition], EnsembleSettings(runs=1000), seed=12)[0]
    ten = simulate([condition], EnsembleSettings(runs=100, particles=10), seed=12)[0]
    assert len(ten.arrived) == 1000 and ten.arrived.all() and one.arrived.all()
    _close(ten.merit.time_s, one.merit.time_s, "T, 10 particles against 1")
    _close(ten.merit.deviation_um, one.merit.deviation_um, "D, 10 particles against 1")
    row = ten.summary()
    assert (row["runs"], row["particles"], row["legs"]) == (100, 10, 1000)
    assert (one.summary()["particles"], one.summary()["legs"]) == (1, 1000)


def test_many_particle_legs_start_in_the_field_pointing_at_targets_l_ahead():
    settings = EnsembleSettings(runs=40, particles=8)
    starts, phi = placements(Condition("onoff", 63, 50), settings, seed=3)
    targets = starts + 50.0 * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    width, height = settings.field_um
    for run in range(40):
        assert min_separation_um(starts[run]) >= settings.particle_diameter_um
        assert min_separation_um(targets[run]) >= settings.particle_diameter_um
    for points in (starts, targets):
        assert points.min() >= settings.margin_um - 1e-9
        assert np.all(points[..., 0] <= width - settings.margin_um + 1e-9)
        assert np.all(points[..., 1] <= height - settings.margin_um + 1e-9)
    # every strategy and cone at one distance starts from the same placement (common random
    # numbers); another distance, another placement
    again, _ = placements(Condition("mindev", 32, 50), settings, seed=3)
    np.testing.assert_array_equal(again, starts)
    other, _ = placements(Condition("onoff", 63, 40), settings, seed=3)
    assert not np.array_equal(other, starts)


def test_many_particles_same_seed_same_numbers_whatever_the_threads():
    settings = EnsembleSettings(runs=40, particles=4, max_duration_s=3600)
    alone = simulate([Condition("onoff", 63, 30)], settings, seed=4)[0]
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        single = simulate([Condition("onoff", 63, 30)], settings, seed=4)[0]
    finally:
        numba.set_num_threads(threads)
    in_sweep = simulate([Condition("onoff", 32, 30), Condition("onoff", 63, 30)], settings,
                        seed=4)[1]
    for twin in (single, in_sweep):
        np.testing.assert_array_equal(twin.merit.steps, alone.merit.steps)
        np.testing.assert_array_equal(twin.arrived, alone.arrived)
        np.testing.assert_allclose(twin.merit.path_um, alone.merit.path_um, rtol=1e-9)
    other = simulate([Condition("onoff", 63, 30)], settings, seed=5)[0]
    assert not np.array_equal(other.merit.steps, alone.merit.steps)


def test_bad_particle_settings_are_refused():
    with pytest.raises(ValueError, match="particles must be"):
        EnsembleSettings(particles=0)
    with pytest.raises(ValueError, match="do not fit"):
        EnsembleSettings(particles=20, field_um=(40.0, 40.0))
    with pytest.raises(ValueError, match="a shorter distance"):
        simulate([Condition("onoff", 63, 600)], EnsembleSettings(runs=2, particles=2), seed=0)
