"""Statistics of the active Brownian model against its analytic moments."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navctl.sim_camera.physics import DiffusionParams, ParticleState, advance, orientation, step

N = 20_000


def evolve(state, speed, steps, dt, diffusion, rng):
    track = [state.r_um.copy()]
    for _ in range(steps):
        step(state, speed, dt, diffusion, rng)
        track.append(state.r_um.copy())
    return np.array(track)


def test_passive_msd_is_4_dt_t(rng):
    diffusion = DiffusionParams()
    state = ParticleState.create([0, 0], 0.0, 0.0, n=N)
    track = evolve(state, 0.0, 200, 0.5, diffusion, rng)
    for k in (10, 50, 200):
        t = k * 0.5
        msd = np.mean(np.sum(track[k] ** 2, axis=1))
        expected = 4 * diffusion.translational_um2_s * t
        # |r|^2 has standard deviation 4 D t per particle: 5 standard errors.
        assert msd == pytest.approx(expected, rel=5 / math.sqrt(N)), t


def test_orientation_autocorrelation_decays_with_d_r(rng):
    """phi and psi each diffuse with D_R, so <cos dphi> = <cos psi> = exp(-D_R t) from psi = 0
    and the in-plane <p(t) . p(0)> = exp(-2 D_R t)."""
    diffusion = DiffusionParams(rotational_1_s=1 / 120)
    state = ParticleState.create([0, 0], 0.0, 0.0, n=N)
    p0 = state.orientation()
    for k in range(1, 241):
        step(state, 0.0, 0.5, diffusion, rng)
        if k in (40, 120, 240):
            t = k * 0.5
            corr = np.mean(np.sum(state.orientation() * p0, axis=1))
            assert corr == pytest.approx(math.exp(-2 * t / 120), abs=5 / math.sqrt(N)), t
            assert np.mean(np.cos(state.psi_rad)) == pytest.approx(math.exp(-t / 120),
                                                                   abs=5 / math.sqrt(N))


def test_active_particle_moves_along_p_at_sqrt2_v():
    no_noise = DiffusionParams(0.0, 0.0)
    phi = np.array([0.0, 1.0, 2.5])
    psi = np.array([0.0, 0.4, -1.0])
    state = ParticleState.create(np.zeros((3, 2)), phi, psi)
    step(state, 0.2, 0.5, no_noise, np.random.default_rng(0))
    expected = math.sqrt(2) * 0.2 * 0.5 * orientation(phi, psi)
    np.testing.assert_allclose(state.r_um, expected, rtol=1e-12)
    np.testing.assert_array_equal(state.phi_rad, phi)


def test_mean_drift_of_a_freely_rotating_particle(rng):
    """In the plane (psi = 0) along +x, one step drifts by sqrt(2) v dt along x on average."""
    state = ParticleState.create([0, 0], 0.0, 0.0, n=N)
    step(state, 0.2, 0.5, DiffusionParams(), rng)
    mean = state.r_um.mean(axis=0)
    sigma = math.sqrt(2 * 0.027 * 0.5) / math.sqrt(N)
    assert mean[0] == pytest.approx(math.sqrt(2) * 0.1, abs=5 * sigma)
    assert mean[1] == pytest.approx(0.0, abs=5 * sigma)


def test_rotation_control_multiplies_d_r_only_while_stopped(rng):
    diffusion = DiffusionParams(epsilon=100.0)
    stopped = ParticleState.create([0, 0], 0.0, 0.0, n=N)
    moving = ParticleState.create([0, 0], 0.0, 0.0, n=N)
    step(stopped, 0.0, 0.5, diffusion, rng)
    step(moving, 0.2, 0.5, diffusion, rng)
    assert np.var(stopped.phi_rad) == pytest.approx(2 * 100 / 120 * 0.5, rel=0.05)
    assert np.var(moving.phi_rad) == pytest.approx(2 / 120 * 0.5, rel=0.05)


def test_seeded_runs_repeat_exactly():
    tracks = []
    for _ in range(2):
        state = ParticleState.create([0, 0], 0.0, 0.0, n=10)
        tracks.append(evolve(state, 0.2, 20, 0.5, DiffusionParams(), np.random.default_rng(7)))
    np.testing.assert_array_equal(*tracks)


def test_advance_works_on_plain_numbers():
    x, y, phi, psi = advance(0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0,
                             0.5, 0.027, 1 / 120, 1.0)
    assert (float(x), float(y), float(phi), float(psi)) == pytest.approx(
        (math.sqrt(2) * 0.1, 0, 0, 0))


def test_bad_diffusion_is_refused():
    with pytest.raises(ValueError, match="epsilon"):
        DiffusionParams(epsilon=-1.0)
