"""A rendered video of many particles with known truth, and how a tracking of it scores.

The scene (:func:`crowd`): ten particles on a 384 x 288 px field over 60 frames, each on a
scripted path (constant velocity plus a seeded random walk of 0.25 px a frame) with its axis
turning by rotational diffusion and a fixed tilt: two pairs that pass within two diameters
of each other (head-on on parallel lines 18 px apart; crossing at right angles), one pair
that comes together, travels touching for five frames and separates, one particle that
enters the field and one that leaves it, and others that wander. The touching pair
collides head-on and goes back: a tracker that only coasts through the contact on the
velocities it had swaps them. Used by the tests
(tests/imaging, tests/controller/test_cli_analyze.py), the committed sample
(tests/data/make_recordings.py) and bench/imaging_many.py.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navctl.imaging.settings import DEFAULT_PARTICLE_DIAMETER_PX
from navctl.sim_camera.render import CameraModel, ParticleView, Renderer

D_PX = DEFAULT_PARTICLE_DIAMETER_PX
TOUCHING = (28, 33)  # the frames [from, to) in which the touching pair touches


@dataclass(frozen=True)
class Scene:
    """Truth of a rendered video: x, y (px), phi (rad) of shape (frames, particles), psi
    (rad) per particle, and the frames."""

    x_px: NDArray[np.float64]
    y_px: NDArray[np.float64]
    phi_rad: NDArray[np.float64]
    psi_rad: NDArray[np.float64]
    frames: list[NDArray[Any]]
    width_px: int
    height_px: int

    def inside(self, t: int, i: int) -> bool:
        """Whether particle i's centre is in the field in frame t."""
        return 0 <= self.x_px[t, i] < self.width_px and 0 <= self.y_px[t, i] < self.height_px

    def min_gap_px(self, i: int, j: int) -> float:
        """The least centre distance of particles i and j over the frames."""
        return float(np.min(np.hypot(self.x_px[:, i] - self.x_px[:, j],
                                     self.y_px[:, i] - self.y_px[:, j])))


def paths(frames: int = 60) -> list[tuple[float, float, float, float]]:
    """(x0, y0, vx, vy) in px and px per frame of the ten particles' scripted paths (the
    touching pair, 4 and 5, is scripted in :func:`crowd`)."""
    return [
        (40.0, 45.0, 4.0, 0.0), (340.0, 63.0, -4.0, 0.0),  # 0, 1: pass head-on, 18 px apart
        (60.0, 150.0, 3.0, 0.0), (205.0, 25.0, 0.0, 2.0),  # 2, 3: cross at right angles
        (0.0, 245.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0),  # 4, 5: touch for five frames
        (-15.0, 115.0, 2.0, 0.0),  # 6: enters from the left
        (300.0, 200.0, 2.2, -0.4),  # 7: leaves on the right
        (330.0, 150.0, -0.3, 0.5), (120.0, 14.0, 1.0, 0.2),  # 8, 9: wander
    ][:10]


def crowd(seed: int = 1, frames: int = 60, width_px: int = 384, height_px: int = 288,
          renderer_seed: int | None = None) -> Scene:
    """The scene of the module docstring, rendered (8-bit, noise 5 DN)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames, dtype=np.float64)[:, None]
    start = np.array(paths(frames))
    x = start[:, 0] + start[:, 2] * t + np.cumsum(rng.normal(0, 0.25, (frames, 10)), axis=0)
    y = start[:, 1] + start[:, 3] * t + np.cumsum(rng.normal(0, 0.25, (frames, 10)), axis=0)
    # 4 and 5 meet head-on at 2 px a frame each, push against each other (0.3 px apart)
    # in the frames TOUCHING, and go back the way they came
    before = np.maximum(0.0, TOUCHING[0] - t[:, 0])
    after = np.maximum(0.0, t[:, 0] - (TOUCHING[1] - 1))
    x[:, 4] += 150.0 - (D_PX + 0.3) / 2 - 2.0 * (before + after)
    x[:, 5], y[:, 5] = x[:, 4] + D_PX + 0.3 + 4.0 * (before + after), y[:, 4]
    heading = np.arctan2(start[:, 3], start[:, 2])
    heading[5] = math.pi
    phi = heading + rng.uniform(-0.5, 0.5, 10) + np.cumsum(rng.normal(0, 0.05, (frames, 10)),
                                                           axis=0)
    psi = rng.uniform(-0.4, 0.4, 10)
    renderer = Renderer(CameraModel(width_px, height_px), rng=np.random.default_rng(
        seed + 1000 if renderer_seed is None else renderer_seed))
    images = [renderer.render([ParticleView(x[k, i], y[k, i], phi[k, i], psi[i])
                               for i in range(10)]) for k in range(frames)]
    return Scene(x, y, phi, psi, images, width_px, height_px)


def angle_deg(a: float, b: float) -> float:
    """|a - b| in degrees, wrapped to [0, 180]."""
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


@dataclass(frozen=True)
class Score:
    """How a tracking of a scene did: ``ids`` {truth particle: the ids it was given},
    ``owners`` {id: the truth particles it was given to}, ``switches`` (frames where a
    particle's id differs from its previous frame's), position and orientation errors of
    the FOUND detections, position errors of the MERGED ones, and the statuses seen."""

    ids: dict[int, set[int]]
    owners: dict[int, set[int]]
    switches: int
    position_px: list[float]
    orientation_deg: list[float]
    merged_position_px: list[float]
    statuses: dict[str, int]
    unmatched: int

    @property
    def swaps(self) -> int:
        """Identity errors: id switches, plus ids shared by two particles."""
        return self.switches + sum(len(v) - 1 for v in self.owners.values())


def score(scene: Scene, rows: Sequence[Mapping[str, Any]], near_px: float = 5.0) -> Score:
    """Score the rows (``frame``, ``id``, ``status``, ``x_px``, ``y_px``, ``phi_deg``: what
    ``navctl analyze --particles all --json`` prints) against the scene's truth: each row
    with a position is the truth particle nearest it (within ``near_px``)."""
    ids: dict[int, set[int]] = {}
    owners: dict[int, set[int]] = {}
    last: dict[int, int] = {}
    switches, unmatched = 0, 0
    position, orientation, merged = [], [], []
    statuses: dict[str, int] = {}
    for row in rows:
        statuses[row["status"]] = statuses.get(row["status"], 0) + 1
        if row["x_px"] is None or not math.isfinite(row["x_px"]):
            continue
        t = row["frame"]
        gaps = np.hypot(scene.x_px[t] - row["x_px"], scene.y_px[t] - row["y_px"])
        i = int(np.argmin(gaps))
        if gaps[i] > near_px:
            unmatched += 1
            continue
        ids.setdefault(i, set()).add(row["id"])
        owners.setdefault(row["id"], set()).add(i)
        if i in last and last[i] != row["id"]:
            switches += 1
        last[i] = row["id"]
        if row["status"] == "found":
            position.append(float(gaps[i]))
            orientation.append(angle_deg(math.radians(row["phi_deg"]), scene.phi_rad[t, i]))
        elif row["status"] == "merged":
            merged.append(float(gaps[i]))
    return Score(ids, owners, switches, position, orientation, merged, statuses, unmatched)
