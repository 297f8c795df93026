"""The compiled ensemble against the independent scalar model, and its bookkeeping."""

from __future__ import annotations

import math
import random

import numba
import numpy as np
import pytest

from navctl.controller.studies import _kernel
from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate
from navctl.hardware.calibration import PropulsionCalibration
from navctl.sim_camera.physics import DiffusionParams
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
