"""How the camera reports a particle's orientation: the observation model the ensemble may
decide on, so that its prediction is the rig's and not a rig that sees the exact p.

The live loop decides from the image's p (barycenter to intensity centroid, over
``loop.in_plane_p_px``), which is good in the plane and poor for a tilted particle: the
measured |p| falls faster than cos psi beyond about 45° and ends in the noise
(docs/imaging_accuracy.md), so the direction it gives goes astray. Model, per true in-plane
magnitude c = |p| = |cos psi| and in-plane direction u = p / |p|::

    p_observed = m(c) u + s(c) (z1, z2),   z1, z2 standard normal, independent each tick

``m(c)``: the mean measured component along u; ``s(c)``: the spread across u (the part that
turns the direction), both unit-free like p. :func:`measure_observation` measures them on the
simulated camera itself: frames rendered at tilts 0..90° in 5° steps with the rig's pixel
size, particle diameter and noise, analysed by the rig's imaging settings (the very
:func:`~navctl.imaging.pipeline.analyze_all` the many-particle loop uses), each at a random
azimuth and sub-pixel position, seeded. The ensemble then draws p_observed for each decision
(:mod:`navctl.controller.studies._kernel`); the physics still moves the particle along its
true p.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from navctl.imaging import ImagingSettings
    from navctl.sim_camera.settings import SimRigSettings

FloatArray = NDArray[np.float64]

#: The tilts measured (deg), and the side of the square frame each is rendered in (px).
TILTS_DEG = tuple(range(0, 91, 5))
FRAME_PX = 64


@dataclass(frozen=True)
class Observation:
    """m(c) and s(c) on a grid of c = |cos psi| (increasing, 0..1); see the module docstring.
    Between grid points the kernel interpolates linearly."""

    c: FloatArray
    mean: FloatArray
    noise: FloatArray

    def __post_init__(self) -> None:
        c, m, s = (np.asarray(a, dtype=np.float64) for a in (self.c, self.mean, self.noise))
        if not (c.ndim == 1 and len(c) >= 2 and c.shape == m.shape == s.shape):
            raise ValueError("an observation model needs c, mean and noise of one length >= 2")
        if not (np.all(np.diff(c) > 0) and np.all(np.isfinite(m)) and np.all(s >= 0)):
            raise ValueError("c must increase, mean be finite and noise >= 0")

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The kernel's three arrays."""
        return (np.ascontiguousarray(self.c, dtype=np.float64),
                np.ascontiguousarray(self.mean, dtype=np.float64),
                np.ascontiguousarray(self.noise, dtype=np.float64))

    def as_dict(self) -> dict[str, list[float]]:
        return {"c": [round(float(v), 4) for v in self.c],
                "mean": [round(float(v), 4) for v in self.mean],
                "noise": [round(float(v), 4) for v in self.noise]}


#: What the kernel is given when decisions are on the exact p (no observation model).
EXACT = (np.empty(0), np.empty(0), np.empty(0))


def measure_observation(sim: SimRigSettings, imaging: ImagingSettings, in_plane_p_px: float,
                        frames: int = 40, seed: int = 0) -> Observation:
    """m(c) and s(c) of the simulated camera with these settings (``frames`` per tilt)."""
    return _measured(sim.model_dump_json(), imaging.model_dump_json(), float(in_plane_p_px),
                     int(frames), int(seed))


@functools.lru_cache(maxsize=8)
def _measured(sim_json: str, imaging_json: str, in_plane_p_px: float, frames: int,
              seed: int) -> Observation:
    from navctl.imaging import ImagingSettings
    from navctl.imaging.pipeline import analyze_all  # OpenCV: only when measuring
    from navctl.sim_camera.render import CameraModel, ParticleView, Renderer
    from navctl.sim_camera.settings import SimRigSettings

    sim = SimRigSettings.model_validate_json(sim_json)
    imaging = ImagingSettings.model_validate_json(imaging_json)
    rng = np.random.default_rng(seed)
    renderer = Renderer(CameraModel(FRAME_PX, FRAME_PX, sim.pixel_size_um, sim.bit_depth),
                        sim.appearance(), rng)
    c, mean, noise = [], [], []
    for tilt in TILTS_DEG:
        along, across = [], []
        for _ in range(frames):
            phi = rng.uniform(-math.pi, math.pi)
            view = ParticleView(FRAME_PX / 2 + rng.uniform(-0.5, 0.5),
                                FRAME_PX / 2 + rng.uniform(-0.5, 0.5), phi,
                                math.radians(tilt), sim.diameter_um)
            found = [d for d in analyze_all(renderer.render([view]), imaging) if d.found]
            if not found:
                continue
            d = found[0]
            px, py = d.px_px / in_plane_p_px, d.py_px / in_plane_p_px
            along.append(px * math.cos(phi) + py * math.sin(phi))
            across.append(-px * math.sin(phi) + py * math.cos(phi))
        if len(along) < 2:
            raise ValueError(f"the simulated camera shows no particle at a tilt of {tilt}°")
        c.append(math.cos(math.radians(tilt)))
        mean.append(float(np.mean(along)))
        noise.append(float(np.std(across, ddof=1)))
    c[-1] = 0.0  # cos 90° to the last bit
    order = np.argsort(c)
    return Observation(np.array(c)[order], np.array(mean)[order], np.array(noise)[order])
