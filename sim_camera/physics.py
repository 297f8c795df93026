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
"""

from __future__ import annotations

import math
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


def step(
    state: ParticleState,
    speed_um_s: ArrayLike,
    dt_s: float,
    diffusion: DiffusionParams,
    rng: np.random.Generator,
) -> None:
    """Advance ``state`` in place by one step of ``dt_s`` at the commanded speeds (µm/s).

    Draws 4 N standard normals, (x, y, phi, psi) for each particle in turn, so a seeded run is
    reproducible.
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
    state.r_um[:, 0], state.r_um[:, 1] = x, y
    state.phi_rad[:], state.psi_rad[:] = phi, psi
