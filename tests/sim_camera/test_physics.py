"""Statistics of the active Brownian model against its analytic moments."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navctl.sim_camera.physics import (
    MAX_AREA_FRACTION,
    DiffusionParams,
    ParticleState,
    advance,
    min_separation_um,
    orientation,
    place,
    placement_fits,
    separate,
    step,
)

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


# -- many particles: the hard core and the placement ------------------------------------------

SIGMA = 4.2


def _placed(seed: int, n: int, fraction: float):
    """n particles placed at area fraction ``fraction`` (of the box the centres are placed in)
    in a square field, and the field's side."""
    box = math.sqrt(n * math.pi * SIGMA**2 / 4 / fraction)
    side = box + 2 * SIGMA
    r, phi = place(np.random.default_rng(seed), n, (side, side), SIGMA, SIGMA)
    return ParticleState.create(r, phi, 0.0), side


@settings(max_examples=40)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 50),
       fraction=st.floats(0.01, MAX_AREA_FRACTION), noise=st.floats(0.0, 1.0))
def test_no_two_particles_ever_overlap(seed, n, fraction, noise):
    """Dense or sparse, with propulsion driving them into one another (every p towards the
    centre, full speed, long steps) and diffusion up to 40 times the paper's: never an overlap."""
    state, side = _placed(seed, n, fraction)
    rng = np.random.default_rng(seed + 1)
    diffusion = DiffusionParams(1.0 * noise + 1e-3, 0.05 * noise)
    for _ in range(60):
        towards = np.arctan2(side / 2 - state.r_um[:, 1], side / 2 - state.r_um[:, 0])
        state.phi_rad[:] = towards
        step(state, 1.0, 0.5, diffusion, rng, diameter_um=SIGMA)
        assert min_separation_um(state.r_um) >= SIGMA


def test_an_overlapping_pair_moves_apart_symmetrically_along_its_centre_line():
    x, y = np.array([0.0, 3.0]), np.array([0.0, 2.25])  # 3.75 µm apart, along (0.8, 0.6)
    before = (x.copy(), y.copy())
    sweeps = separate(x, y, np.array([0.0, 10.0]), np.array([0.0, 0.0]), SIGMA)
    assert sweeps == 1
    assert math.hypot(x[1] - x[0], y[1] - y[0]) == pytest.approx(SIGMA, rel=1e-8)
    assert math.hypot(x[1] - x[0], y[1] - y[0]) >= SIGMA
    np.testing.assert_allclose([x.mean(), y.mean()], [before[0].mean(), before[1].mean()],
                               atol=1e-12)  # symmetric: the centre of the pair stays
    shift = np.array([x[1] - before[0][1], y[1] - before[1][1]])
    np.testing.assert_allclose(shift / np.linalg.norm(shift), [0.8, 0.6], atol=1e-12)


def test_a_jam_undoes_the_steps_translation():
    """Centres that coincide have no line between them: after MAX_SWEEPS the step's translation
    is undone, back to the positions before it (which had no overlap)."""
    x, y = np.array([5.0, 5.0, 20.0]), np.array([5.0, 5.0, 20.0])
    xb, yb = np.array([0.0, 10.0, 20.0]), np.array([0.0, 0.0, 20.0])
    assert separate(x, y, xb, yb, SIGMA) == -1
    np.testing.assert_array_equal(x, xb)
    np.testing.assert_array_equal(y, yb)


def test_well_separated_particles_step_exactly_as_free_ones():
    """Far apart, the hard core changes nothing, bit for bit: the same draws, the same result."""
    r = np.array([[0.0, 0.0], [500.0, 0.0], [0.0, 500.0], [500.0, 500.0]])
    phi = np.array([0.1, 1.2, 2.3, -2.0])
    free = ParticleState.create(r, phi, 0.0)
    cored = ParticleState.create(r, phi, 0.0)
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    for _ in range(200):
        step(free, [0.2, 0.0, 0.1, 0.2], 0.5, DiffusionParams(), rng_a)
        assert step(cored, [0.2, 0.0, 0.1, 0.2], 0.5, DiffusionParams(), rng_b,
                    diameter_um=SIGMA) == 0
    np.testing.assert_array_equal(cored.r_um, free.r_um)
    np.testing.assert_array_equal(cored.phi_rad, free.phi_rad)


def test_the_core_keeps_a_crowd_apart():
    """The core is felt: 30 particles swimming at full speed towards one point (no rotational
    noise, so p stays on it) all meet there without a core, and pack round it with one. The
    densest packing of 30 discs of diameter sigma (hexagonal, 30 x sqrt(3)/2 sigma^2) has an
    rms distance from its centre of about 8.5 µm; 5 µm leaves room for a looser pack."""
    spread = {}
    for core in (None, SIGMA):
        state, side = _placed(1, 30, 0.2)
        rng = np.random.default_rng(2)
        for _ in range(400):
            state.phi_rad[:] = np.arctan2(side / 2 - state.r_um[:, 1],
                                          side / 2 - state.r_um[:, 0])
            step(state, 0.2, 0.5, DiffusionParams(rotational_1_s=0.0), rng, diameter_um=core)
        spread[core] = np.sqrt(np.mean(np.sum((state.r_um - side / 2) ** 2, axis=1)))
    assert spread[None] < 1.0
    assert spread[SIGMA] > 5.0


@pytest.mark.parametrize("reach", [0.0, 30.0])
def test_placement_keeps_its_promises(reach):
    field = (390.4, 312.32)
    r, phi = place(np.random.default_rng(5), 40, field, SIGMA, SIGMA, reach_um=reach)
    assert r.shape == (40, 2) and phi.shape == (40,)
    assert min_separation_um(r) >= SIGMA
    targets = r + reach * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    for points in (r, targets):
        assert np.all(points >= SIGMA - 1e-9)
        assert np.all(points <= np.array(field) - SIGMA + 1e-9)
    if reach:
        assert min_separation_um(targets) >= SIGMA
    again = place(np.random.default_rng(5), 40, field, SIGMA, SIGMA, reach_um=reach)
    np.testing.assert_array_equal(again[0], r)
    assert np.std(phi) > 1.0  # orientations of their own, not one for all


def test_placement_refuses_what_does_not_fit():
    with pytest.raises(ValueError, match="do not fit"):
        place(np.random.default_rng(0), 40, (40.0, 40.0), SIGMA, SIGMA)
    with pytest.raises(ValueError, match="a shorter distance"):
        place(np.random.default_rng(0), 2, (100.0, 100.0), SIGMA, SIGMA, reach_um=200.0)
    assert placement_fits(1, (10.0, 10.0), SIGMA, SIGMA) is None  # one: nothing to fit
