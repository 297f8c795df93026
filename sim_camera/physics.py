"""Active Brownian motion of light-driven Janus particles (paper, "Numerical simulations").

State of each particle: its position r = (x, y) in µm (image axes, y down), the azimuth phi of
its axis in the image plane (rad, from +x towards +y) and the tilt psi of the axis out of the
plane (rad). The in-plane orientation is p = (cos phi, sin phi) cos psi, |p| = |cos psi|; the cap
sits on the side opposite to the axis, so the particle swims along p.

One Euler-Maruyama step of length dt with commanded speed v (paper, eq. dgl):

    r   <- r + zeta_r sqrt(2 D_T dt) + sqrt(2) v dt p
    phi <- phi + zeta_phi sqrt(2 D_R* dt)
    psi <- psi + zeta_psi sqrt(2 D_R* dt)

with standard normal zeta. The sqrt(2) makes the mean in-plane speed of a freely rotating
particle equal v. D_R* = epsilon D_R while v = 0 and D_R otherwise (rotation control; epsilon = 1
is the real particle). Everything is vectorised over particles; randomness comes only from the
``numpy.random.Generator`` passed in.

**Many particles: a hard core.** No two centres come closer than one particle diameter sigma.
After the Brownian and propulsion step of every particle, :func:`separate` resolves the
overlaps it made: each overlapping pair is moved apart symmetrically along the line through
its centres, each by half the overlap (pushed to sigma (1 + ``CONTACT_SLACK``), so that
rounding cannot leave it a hair inside), all pairs at once, and the sweep repeated until none
overlaps (Volpe, Gigan and Volpe, Am. J. Phys. 82, 659 (2014), "volume exclusion"; in the limit
dt -> 0 it is the hard-sphere reflection). Why this and not a stiff (WCA-like) repulsion: it is
exact (never an overlap, a property the tests check, not a likelihood), it needs no step
finer than the loop's 0.5 s (a per-step displacement of about 0.3 µm against a 4.2 µm core;
a WCA core stiff enough to stop particles within a few % of sigma would need steps some fifty
times shorter, hence other random numbers), and a particle that touches no other moves by
exactly the single-particle step: one particle, or well-separated ones, follow the model above
bit for bit. Only position is exchanged (no torque, no hydrodynamic or phoretic coupling).
Should the sweeps not converge within ``MAX_SWEEPS`` (a jam, which the densities navctl
places never produce), the step's translation is undone for every particle: the positions
before it had no overlap.

**The field has no walls.** The camera's field is a window on a sample that extends beyond it:
particles may leave it (the camera then does not see them), as the single particle always
could. The field matters where particles are *placed* (:func:`place`: inside it, with a
margin), for the simulated rig and for the ensemble alike. Field coordinates are the rig's
world µm (px x pixel size, image axes, y down): the field is [0, W] x [0, H] µm.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Diameter of the paper's particle (and so of its target circle), in µm.
PARTICLE_DIAMETER_UM = 4.2
#: The paper's measured diffusion coefficients of the 4.2 µm particle.
PAPER_D_T_UM2_S = 0.027
PAPER_D_R_1_S = 1.0 / 120.0
#: Overlapping pairs are pushed apart to (1 + CONTACT_SLACK) diameters (see the docstring).
CONTACT_SLACK = 1e-9
#: Sweeps of :func:`separate` before a step's translation is undone (never reached at the
#: densities navctl places: a sweep resolves every isolated contact, a few resolve a cluster).
MAX_SWEEPS = 100
#: The most particles a placement takes: their discs cover at most this fraction of the area in
#: which the centres are placed (random sequential placement then always succeeds quickly).
MAX_AREA_FRACTION = 0.25
#: Candidates drawn at once (at least), and batches tried, per placement.
_PLACE_BATCH, _PLACE_BATCHES = 32, 200


@dataclass(frozen=True)
class DiffusionParams:
    """Translational and rotational diffusion, and the rotation-control factor epsilon."""

    translational_um2_s: float = PAPER_D_T_UM2_S
    rotational_1_s: float = PAPER_D_R_1_S
    epsilon: float = 1.0

    def __post_init__(self) -> None:
        for name in ("translational_um2_s", "rotational_1_s", "epsilon"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass
class ParticleState:
    """Positions (N, 2) in µm and orientation angles (N,) in rad of N particles."""

    r_um: FloatArray
    phi_rad: FloatArray
    psi_rad: FloatArray

    @classmethod
    def create(
        cls, r_um: ArrayLike, phi_rad: ArrayLike, psi_rad: ArrayLike = 0.0, n: int | None = None
    ) -> ParticleState:
        """Build a state, broadcasting scalars to ``n`` particles (default: as many as given)."""
        r = np.atleast_2d(np.asarray(r_um, dtype=np.float64))
        phi = np.atleast_1d(np.asarray(phi_rad, dtype=np.float64))
        psi = np.atleast_1d(np.asarray(psi_rad, dtype=np.float64))
        count = n if n is not None else max(len(r), len(phi), len(psi))
        return cls(
            r_um=np.array(np.broadcast_to(r, (count, 2))),
            phi_rad=np.array(np.broadcast_to(phi, (count,))),
            psi_rad=np.array(np.broadcast_to(psi, (count,))),
        )

    def __len__(self) -> int:
        return len(self.phi_rad)

    def orientation(self) -> FloatArray:
        """p = (cos phi, sin phi) cos psi, shape (N, 2)."""
        return orientation(self.phi_rad, self.psi_rad)


def orientation(phi_rad: ArrayLike, psi_rad: ArrayLike) -> FloatArray:
    """In-plane orientation p = (cos phi, sin phi) cos psi with shape (..., 2)."""
    phi = np.asarray(phi_rad, dtype=np.float64)
    tilt = np.cos(np.asarray(psi_rad, dtype=np.float64))
    return np.stack([np.cos(phi) * tilt, np.sin(phi) * tilt], axis=-1)


def advance(
    x: Any, y: Any, phi: Any, psi: Any, px: Any, py: Any, speed: Any,
    zeta_x: Any, zeta_y: Any, zeta_phi: Any, zeta_psi: Any,
    dt_s: Any, d_t_um2_s: Any, d_r_1_s: Any, epsilon: Any,
) -> tuple[Any, Any, Any, Any]:
    """One step of the model in component form: returns the new (x, y, phi, psi).

    (px, py) must be the orientation at the start of the step, :func:`orientation` of
    (phi, psi); it is passed in because the strategy needed it first. Plain numbers or numpy
    arrays; arithmetic and ufuncs only, so the ensemble kernel compiles this same function with
    numba. D_R* = epsilon D_R where the speed is 0.
    """
    active = np.sqrt(2.0) * speed * dt_s
    sigma_r = np.sqrt(2.0 * d_t_um2_s * dt_s)
    d_rot = d_r_1_s * (1.0 + (epsilon - 1.0) * (speed == 0.0))
    sigma_rot = np.sqrt(2.0 * d_rot * dt_s)
    return (
        x + zeta_x * sigma_r + px * active,
        y + zeta_y * sigma_r + py * active,
        phi + zeta_phi * sigma_rot,
        psi + zeta_psi * sigma_rot,
    )


def separate(x: Any, y: Any, x_before: Any, y_before: Any, diameter_um: Any) -> Any:
    """Resolve the hard-core overlaps of one step, in place; returns the sweeps it took (0: there
    was none), or -1 if it undid the step's translation (a jam; see the module docstring).

    ``x``, ``y`` (µm, 1-D float arrays of the N particles) are the positions after the step,
    ``x_before``, ``y_before`` before it (free of overlaps). A sweep looks at every pair, on the
    positions at the sweep's start: a pair closer than ``diameter_um`` moves apart along its
    centre line, each particle by half the overlap (exactly opposite shifts, so the pair's
    centre stays); a particle in several contacts takes the sum; then every shift is applied at
    once, and the sweep repeats until no pair overlaps. A sweep without contact changes
    nothing, so the first one is also the test for an overlap.

    Scalar loops only: this is the model's source, and what runs is its numba compilation
    (:func:`compiled_separate`), called by :func:`step` (the simulated rig) and by the ensemble
    kernel alike. Plain Python runs it too (tests compare the two), slowly.
    """
    n = x.shape[0]
    limit = diameter_um * diameter_um
    reach = diameter_um * (1.0 + CONTACT_SLACK)
    shift_x = np.zeros(n)
    shift_y = np.zeros(n)
    for sweep in range(MAX_SWEEPS):
        touching = False
        for i in range(n):
            for j in range(i + 1, n):
                dx = x[i] - x[j]  # from j to i
                dy = y[i] - y[j]
                d2 = dx * dx + dy * dy
                if d2 < limit:
                    touching = True
                    dist = math.sqrt(d2)
                    if dist > 0.0:  # coincident centres have no line between them: they do
                        push = 0.5 * (reach - dist) / dist  # not move (another sweep, or the
                        shift_x[i] += push * dx             # undo, settles them)
                        shift_y[i] += push * dy
                        shift_x[j] -= push * dx
                        shift_y[j] -= push * dy
        if not touching:
            return sweep
        for i in range(n):
            x[i] += shift_x[i]
            y[i] += shift_y[i]
            shift_x[i] = 0.0
            shift_y[i] = 0.0
    x[:] = x_before
    y[:] = y_before
    return -1


@functools.cache
def compiled_separate() -> Callable[..., int]:
    """:func:`separate` compiled with numba (cached on disk, like every kernel of navctl): one
    dispatcher per process, shared by :func:`step` and the ensemble kernel, which so run the
    same machine code. numba is imported on the first call only (importing this module stays
    cheap: the configuration imports it)."""
    import numba

    compiled: Callable[..., int] = numba.njit(cache=True, error_model="numpy")(separate)
    return compiled


def step(
    state: ParticleState,
    speed_um_s: ArrayLike,
    dt_s: float,
    diffusion: DiffusionParams,
    rng: np.random.Generator,
    diameter_um: float | None = None,
) -> int:
    """Advance ``state`` in place by one step of ``dt_s`` at the commanded speeds (µm/s).

    Draws 4 N standard normals, (x, y, phi, psi) for each particle in turn, so a seeded run is
    reproducible. With ``diameter_um`` the particles have a hard core of that diameter
    (:func:`separate`, after the free step); without, they do not interact. Returns what
    :func:`separate` returned (0 without a core).
    """
    n = len(state)
    speed = np.broadcast_to(np.asarray(speed_um_s, dtype=np.float64), (n,))
    zeta = rng.standard_normal((n, 4))
    p = state.orientation()
    x, y, phi, psi = advance(
        state.r_um[:, 0], state.r_um[:, 1], state.phi_rad, state.psi_rad, p[:, 0], p[:, 1], speed,
        zeta[:, 0], zeta[:, 1], zeta[:, 2], zeta[:, 3],
        dt_s, diffusion.translational_um2_s, diffusion.rotational_1_s, diffusion.epsilon,
    )
    sweeps = 0
    if diameter_um is not None and n > 1:
        x, y = np.array(x, dtype=np.float64), np.array(y, dtype=np.float64)
        sweeps = int(compiled_separate()(x, y, state.r_um[:, 0].copy(),
                                         state.r_um[:, 1].copy(), float(diameter_um)))
    state.r_um[:, 0], state.r_um[:, 1] = x, y
    state.phi_rad[:], state.psi_rad[:] = phi, psi
    return sweeps


def min_separation_um(r_um: ArrayLike) -> float:
    """The smallest distance between two centres of ``r_um`` (N, 2) (inf for one particle)."""
    r = np.asarray(r_um, dtype=np.float64)
    if len(r) < 2:
        return math.inf
    d = np.hypot(r[:, None, 0] - r[None, :, 0], r[:, None, 1] - r[None, :, 1])
    return float(d[np.triu_indices(len(r), 1)].min())


def placement_fits(n: int, field_um: tuple[float, float], diameter_um: float,
                   margin_um: float) -> str | None:
    """Why ``n`` particles do not fit the field (None if they do): the box the centres are placed
    in, the field less ``margin_um`` on every side, must be positive and their discs may cover at
    most :data:`MAX_AREA_FRACTION` of it."""
    width, height = field_um[0] - 2 * margin_um, field_um[1] - 2 * margin_um
    if n > 1 and (width <= 0 or height <= 0):
        return (f"the {field_um[0]:g} x {field_um[1]:g} µm field leaves no room to place "
                f"particles {margin_um:g} µm from its edges")
    if n > 1 and n * math.pi * diameter_um**2 / 4 > MAX_AREA_FRACTION * width * height:
        most = math.floor(MAX_AREA_FRACTION * width * height / (math.pi * diameter_um**2 / 4))
        return (f"{n} particles of {diameter_um:g} µm do not fit the {field_um[0]:g} x "
                f"{field_um[1]:g} µm field: at most {most} (their discs may cover "
                f"{MAX_AREA_FRACTION:.0%} of it, {margin_um:g} µm from the edges)")
    return None


def place(
    rng: np.random.Generator,
    n: int,
    field_um: tuple[float, float],
    diameter_um: float,
    margin_um: float,
    reach_um: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """Place ``n`` particles at random without overlap: positions (n, 2) in µm and azimuths
    phi (n,) in rad, uniform in [-pi, pi).

    Random sequential placement: each particle in turn takes the first of a batch of uniform
    candidates in the field [0, W] x [0, H] less ``margin_um`` on every side that is at least
    ``diameter_um`` from every particle placed before. With ``reach_um`` > 0 each particle also
    has a *target* at that distance in the direction it points, r + reach (cos phi, sin phi),
    which must lie in the same box and at least ``diameter_um`` from every other target (the
    ensemble's legs; the targets are r + reach p). Raises ``ValueError`` naming the field when
    the particles do not fit (:func:`placement_fits`) or cannot be placed.
    """
    problem = placement_fits(n, field_um, diameter_um, margin_um)
    if problem is not None:
        raise ValueError(problem)
    lo = np.array([margin_um, margin_um])
    hi = np.array([field_um[0] - margin_um, field_um[1] - margin_um])
    if np.any(hi < lo):
        raise ValueError(f"the {field_um[0]:g} x {field_um[1]:g} µm field leaves no room to place "
                         f"a particle {margin_um:g} µm from its edges")
    if reach_um > math.hypot(*(hi - lo)):
        raise ValueError(f"targets {reach_um:g} µm ahead do not fit the {field_um[0]:g} x "
                         f"{field_um[1]:g} µm field ({margin_um:g} µm from its edges: at most "
                         f"{math.hypot(*(hi - lo)):.4g} µm, its diagonal); a shorter distance")
    limit = diameter_um * diameter_um
    r, phi, aim = np.empty((0, 2)), np.empty(0), np.empty((0, 2))
    for _ in range(_PLACE_BATCHES):
        # a batch of candidates, taken in order: each is accepted when it clears every one
        # accepted before it (random sequential placement, vectorised but for the last pass)
        count = max(_PLACE_BATCH, 4 * (n - len(r)))
        cand = lo + (hi - lo) * rng.random((count, 2))
        turn = rng.uniform(-math.pi, math.pi, count)
        ahead = cand + reach_um * np.stack([np.cos(turn), np.sin(turn)], axis=1)
        ok = np.all((ahead >= lo) & (ahead <= hi), axis=1) if reach_um > 0 else \
            np.ones(count, dtype=bool)
        ok &= _clear(cand, r, limit) & (_clear(ahead, aim, limit) if reach_um > 0 else True)
        cand, turn, ahead = cand[ok], turn[ok], ahead[ok]
        clash = _pairwise_d2(cand, cand) < limit
        if reach_um > 0:
            clash |= _pairwise_d2(ahead, ahead) < limit
        chosen: list[int] = []
        for i in range(len(cand)):
            if len(r) + len(chosen) == n:
                break
            if not clash[i, chosen].any():
                chosen.append(i)
        r, phi = np.concatenate([r, cand[chosen]]), np.concatenate([phi, turn[chosen]])
        aim = np.concatenate([aim, ahead[chosen]])
        if len(r) == n:
            return r, phi
    with_targets = f" with targets {reach_um:g} µm ahead" if reach_um > 0 else ""
    raise ValueError(
        f"could not place {n} particles of {diameter_um:g} µm{with_targets} in the "
        f"{field_um[0]:g} x {field_um[1]:g} µm field ({margin_um:g} µm from its edges) "
        "without overlap: fewer particles" + (" or a shorter distance" if reach_um > 0 else ""))


def _pairwise_d2(a: FloatArray, b: FloatArray) -> FloatArray:
    """Squared distances between the points a (M, 2) and b (K, 2): shape (M, K)."""
    return np.asarray(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2), dtype=np.float64)


def _clear(points: FloatArray, placed: FloatArray, limit_um2: float) -> NDArray[np.bool_]:
    """Which points are at least sqrt(limit_um2) from every placed point."""
    if len(placed) == 0:
        return np.ones(len(points), dtype=bool)
    return np.asarray((_pairwise_d2(points, placed) >= limit_um2).all(axis=1), dtype=bool)
