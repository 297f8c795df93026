"""The observation model: the p the simulated camera reports against the true tilt, and the
ensemble deciding on it (controller/studies/observation.py, the kernel's observed p)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navctl.controller.config import load_config
from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate
from navctl.controller.studies.observation import Observation, measure_observation


def _t(settings: EnsembleSettings, seed: int = 4) -> tuple[float, float]:
    """OnOff 63° at 20 µm: mean T and its standard error over the arrived runs."""
    row = simulate([Condition("onoff", 63.0, 20.0)], settings, seed=seed)[0].summary()
    n = row["arrived_fraction"] * row["legs"]
    return row["T_s"]["mean"], row["T_s"]["std"] / math.sqrt(n)


def test_the_simulated_camera_sees_p_well_in_the_plane_and_not_at_all_on_edge():
    config = load_config(None, {})
    seen = measure_observation(config.sim_settings(), config.imaging_settings(),
                               config.loop.in_plane_p_px, frames=12, seed=2)
    assert seen.c[0] == 0.0 and seen.c[-1] == 1.0 and np.all(np.diff(seen.c) > 0)
    in_plane = seen.mean[seen.c > 0.95]
    assert np.all((in_plane > 0.85) & (in_plane < 1.15))  # in_plane_p_px is |p| in the plane
    assert np.all(seen.noise[seen.c > 0.95] < 0.1)  # a few degrees of direction
    assert np.all(np.abs(seen.mean[seen.c < 0.3]) < 0.1)  # cap up or down: no direction left
    assert seen.mean[seen.c > 0.95].min() > seen.mean[(seen.c > 0.45) & (seen.c < 0.6)].max()


def test_an_exact_observation_changes_nothing_and_a_noisy_one_slows_onoff():
    """m(c) = c with no spread decides as on the exact p (the same T within the noise: the
    extra draws shift the stream); a spread of 0.6 turns decisions wrong and T up."""
    exact = EnsembleSettings(runs=800, max_duration_s=7200)
    grid = np.linspace(0.0, 1.0, 5)
    same = EnsembleSettings(runs=800, max_duration_s=7200,
                            observation=Observation(grid, grid, np.zeros(5)))
    noisy = EnsembleSettings(runs=800, max_duration_s=7200,
                             observation=Observation(grid, grid, np.full(5, 0.6)))
    (t0, se0), (t1, se1), (t2, se2) = _t(exact), _t(same), _t(noisy)
    assert abs(t1 - t0) < 4 * math.hypot(se0, se1), (t0, t1)
    assert t2 - t0 > 4 * math.hypot(se0, se2), (t0, t2)


def test_a_campaigns_prediction_decides_on_what_the_simulated_camera_sees():
    from navctl.controller.campaign.runner import prediction

    config = load_config(None, {"target": {"distance_um": 20.0}, "seed": 3,
                                "loop": {"max_duration_s": 7200.0}})
    observed = prediction(config, 300)
    assert observed["decides_on"] == "observed p (the simulated camera)"
    assert observed["observation"]["c"][-1] == 1.0
    exact = EnsembleSettings.from_config(config, 300)
    assert exact.observation is None  # simulate's default: the paper's exact p
    t_exact, se = _t(exact, seed=3)
    assert observed["T_s"]["mean"] > t_exact + 3 * se  # the camera's p costs time


@pytest.mark.parametrize("c, m, s, match", [
    ([0.0], [0.0], [0.0], "length >= 2"),
    ([0.0, 1.0], [0.0], [0.0, 0.0], "length >= 2"),
    ([1.0, 0.0], [0.0, 1.0], [0.0, 0.0], "increase"),
    ([0.0, 1.0], [0.0, 1.0], [0.0, -0.1], "noise >= 0"),
    ([0.0, 1.0], [0.0, math.nan], [0.0, 0.0], "finite"),
])
def test_a_malformed_observation_model_is_refused(c, m, s, match):
    with pytest.raises(ValueError, match=match):
        Observation(np.array(c), np.array(m), np.array(s))
