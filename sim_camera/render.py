"""Bright-field frames of carbon-capped silica Janus spheres, with known truth.

Image conventions (as everywhere in navctl): x = column, y = row, y down, the origin at the
*centre* of pixel (0, 0). A particle at (x_px, y_px) with axis angles (phi, psi) has the axis
n = (cos phi cos psi, sin phi cos psi, sin psi) (z towards the camera); the carbon cap covers the
hemisphere opposite to n, so the in-plane orientation p = (n_x, n_y) points away from the cap.

Optics, in the spirit of the paper's images: a bright background, a darker sphere, and the cap
darkening the vertical rays that cross the capped hemisphere. A ray through the sphere at
in-plane offset u from its centre meets the surface at heights +-h, h = sqrt(R^2 - |u|^2); a
surface point s is capped when s . n < 0. The thin carbon layer is semi-transparent: a ray
that crosses it k times (0, 1 or 2) is attenuated by t^k, with t chosen so that an in-plane
particle shows the body level on the uncapped half (k = 0) and the cap level on the capped half
(k = 2). The bright crescent therefore shrinks as the cap turns up or down, and when the cap
points straight up or down every ray crosses it once: a uniform disc, |p| -> 0.
Each object is rendered as a transmission patch (supersampled for sub-pixel centres, then
blurred by a Gaussian PSF); objects multiply, so overlaps work.

Noise: Gaussian read noise plus shot noise (Gaussian approximation of Poisson, variance
value / gain), in 8-bit DN; 16-bit frames scale levels and noise by 256. To keep a 1280x1024
frame cheap, the noisy *background* comes from a bank of pre-drawn noisy frames (seeded),
viewed at a random offset each time; the patches around objects get fresh noise every frame
(objects whose patches overlap share one region; those apart are regions of their own, so a
frame of 20 particles costs 20 small patches, not a whole frame of fresh noise).
So background noise repeats across frames (a bank of ``noise_bank`` frames), which no per-frame
analysis can notice. Everything random comes from the Generator given to the renderer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from navctl.sim_camera import _render_kernel
from navctl.sim_camera.physics import PARTICLE_DIAMETER_UM


@dataclass(frozen=True)
class CameraModel:
    """Sensor geometry: the paper's 390 x 310 µm field on 1280 x 1024 px (about 0.305 µm/px)."""

    width_px: int = 1280
    height_px: int = 1024
    pixel_size_um: float = 0.305
    bit_depth: int = 8

    def __post_init__(self) -> None:
        if self.bit_depth not in (8, 16):
            raise ValueError(f"bit_depth must be 8 or 16, got {self.bit_depth!r}")
        if self.width_px < 8 or self.height_px < 8:
            raise ValueError(f"frame must be at least 8x8 px, got {self.width_px}x{self.height_px}")

    @property
    def dtype(self) -> np.dtype[np.uint8] | np.dtype[np.uint16]:
        return np.dtype(np.uint8) if self.bit_depth == 8 else np.dtype(np.uint16)

    @property
    def max_value(self) -> int:
        return 255 if self.bit_depth == 8 else 65535


@dataclass(frozen=True)
class Appearance:
    """Grey levels (8-bit DN) of background, particle body and cap; PSF and noise."""

    background_dn: float = 200.0
    body_dn: float = 90.0
    cap_dn: float = 35.0
    blur_sigma_px: float = 1.0
    read_noise_dn: float = 3.0
    electrons_per_dn: float = 12.5  # shot noise sigma at 200 DN: sqrt(200 / 12.5) = 4 DN
    supersample: int = 6
    noise_bank: int = 6

    @property
    def background_noise_dn(self) -> float:
        """Total noise sigma on the background (read and shot), here 5 DN."""
        return math.sqrt(self.read_noise_dn**2 + self._shot_var(self.background_dn))

    def _shot_var(self, value_dn: float) -> float:
        return value_dn / self.electrons_per_dn if self.electrons_per_dn > 0 else 0.0


@dataclass(frozen=True)
class ParticleView:
    """One Janus particle in the frame: centre (px), axis angles (rad), diameter (µm)."""

    x_px: float
    y_px: float
    phi_rad: float = 0.0
    psi_rad: float = 0.0
    diameter_um: float = PARTICLE_DIAMETER_UM

    @property
    def p(self) -> tuple[float, float]:
        """True in-plane orientation (cos phi cos psi, sin phi cos psi)."""
        c = math.cos(self.psi_rad)
        return (math.cos(self.phi_rad) * c, math.sin(self.phi_rad) * c)


@dataclass(frozen=True)
class Dust:
    """A small, faint, round blemish (dust on the optics or debris in the sample)."""

    x_px: float
    y_px: float
    radius_px: float = 2.0
    transmission: float = 0.8


class Renderer:
    """Renders frames of Janus particles and dust on one camera. Seeded through ``rng``."""

    def __init__(
        self,
        camera: CameraModel | None = None,
        appearance: Appearance | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.camera = camera or CameraModel()
        self.look = appearance or Appearance()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._scale = 1.0 if self.camera.bit_depth == 8 else 256.0
        self._margin = 32
        self._bank = [self._noisy(np.full(
            (self.camera.height_px + self._margin, self.camera.width_px + self._margin),
            self.look.background_dn, np.float32)) for _ in range(max(1, self.look.noise_bank))]

    # -- public -----------------------------------------------------------------------------

    def render(
        self, particles: Sequence[ParticleView] = (), dust: Sequence[Dust] = ()
    ) -> NDArray[Any]:
        """A new frame (uint8 or uint16, shape (height, width)) showing the given objects:
        any number of particles and dust, anywhere (overlapping ones multiply; those partly
        or wholly outside the frame are cut)."""
        cam = self.camera
        k = int(self.rng.integers(len(self._bank)))
        oy, ox = (int(v) for v in self.rng.integers(0, self._margin + 1, 2))
        frame = self._bank[k][oy:oy + cam.height_px, ox:ox + cam.width_px].copy()
        placed = []
        for top, left, patch in [*map(self._particle_patch, particles),
                                 *map(self._dust_patch, dust)]:
            box = self._clip(top, left, patch.shape)
            if box is not None:
                placed.append((top, left, patch, box))
        # Compose the transmission of every group of overlapping objects over the union of
        # their boxes, then render that region afresh (clean level times transmission, plus
        # fresh noise). Objects far apart are separate regions: 20 particles across the
        # frame re-noise 20 small boxes, not the whole frame.
        for group in _overlapping(placed):
            y0 = min(box[0] for *_, box in group)
            y1 = max(box[1] for *_, box in group)
            x0 = min(box[2] for *_, box in group)
            x1 = max(box[3] for *_, box in group)
            transmission = np.ones((y1 - y0, x1 - x0), np.float32)
            for top, left, patch, (by0, by1, bx0, bx1) in group:
                transmission[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0] *= patch[
                    by0 - top:by1 - top, bx0 - left:bx1 - left]
            clean = transmission * np.float32(self.look.background_dn)
            frame[y0:y1, x0:x1] = self._noisy(clean)
        return frame

    # -- patches ------------------------------------------------------------------------------

    def _pad(self) -> int:
        return math.ceil(4 * self.look.blur_sigma_px) + 2

    def _particle_patch(self, view: ParticleView) -> tuple[int, int, NDArray[np.float32]]:
        radius = view.diameter_um / 2 / self.camera.pixel_size_um
        c = math.cos(view.psi_rad)
        n = (math.cos(view.phi_rad) * c, math.sin(view.phi_rad) * c, math.sin(view.psi_rad))
        cap_t = math.sqrt(self.look.cap_dn / self.look.body_dn)  # per crossing of the cap
        body = self.look.body_dn / self.look.background_dn
        # transmission by number of cap crossings (0, 1, 2), and 1 outside the sphere
        levels = np.array([body, body * cap_t, body * cap_t * cap_t, 1.0], np.float32)
        return self._supersampled(view.x_px, view.y_px, radius, n, levels)

    def _dust_patch(self, dust: Dust) -> tuple[int, int, NDArray[np.float32]]:
        t = dust.transmission
        return self._supersampled(dust.x_px, dust.y_px, dust.radius_px, (0.0, 0.0, 0.0),
                                  np.array([t, t, t, 1.0], np.float32))

    def _supersampled(
        self, x: float, y: float, radius: float, n: tuple[float, float, float],
        levels: NDArray[np.float32],
    ) -> tuple[int, int, NDArray[np.float32]]:
        """The object's ss x ss supersampled transmission over its own box, padded for the
        PSF and blurred: (top row, left column, patch)."""
        pad = self._pad()
        x0, y0 = math.floor(x - radius), math.floor(y - radius)  # the object's own box
        width, height = math.ceil(x + radius) + 1 - x0, math.ceil(y + radius) + 1 - y0
        fine = _render_kernel.coverage(x, y, radius, n[0], n[1], n[2], levels,
                                       self.look.supersample, x0, y0, width, height)
        # Blur the darkness 1 - T (zero outside the object), so the border stays at T = 1.
        darkness = np.zeros((height + 2 * pad, width + 2 * pad), np.float32)
        darkness[pad:pad + height, pad:pad + width] = 1.0 - fine
        if self.look.blur_sigma_px > 0:
            darkness = np.asarray(cv2.GaussianBlur(darkness, (0, 0), self.look.blur_sigma_px,
                                                   borderType=cv2.BORDER_CONSTANT), np.float32)
        return y0 - pad, x0 - pad, (1.0 - darkness).astype(np.float32)

    def _clip(
        self, top: int, left: int, shape: tuple[int, ...]
    ) -> tuple[int, int, int, int] | None:
        """The patch's box (y0, y1, x0, x1) clipped to the frame, or None if it is outside."""
        y0, x0 = max(top, 0), max(left, 0)
        y1 = min(top + shape[0], self.camera.height_px)
        x1 = min(left + shape[1], self.camera.width_px)
        return (y0, y1, x0, x1) if y1 > y0 and x1 > x0 else None

    # -- noise ----------------------------------------------------------------------------------

    def _noisy(self, clean_dn8: NDArray[np.float32]) -> NDArray[Any]:
        """Add read and shot noise to a clean image (8-bit DN), scale and quantise."""
        look = self.look
        shot = clean_dn8 / np.float32(look.electrons_per_dn) if look.electrons_per_dn > 0 else 0.0
        sigma = np.sqrt(np.float32(look.read_noise_dn**2) + shot)
        noise = self.rng.standard_normal(clean_dn8.shape, dtype=np.float32) * sigma
        value = (clean_dn8 + noise) * np.float32(self._scale)
        out: NDArray[Any] = np.clip(np.rint(value), 0, self.camera.max_value).astype(
            self.camera.dtype)
        return out


Placed = tuple[int, int, NDArray[np.float32], tuple[int, int, int, int]]


def _overlapping(placed: list[Placed]) -> list[list[Placed]]:
    """``placed`` split into groups whose union boxes do not overlap (in first-seen order):
    each group is composed and re-noised as one region, so a pixel gets fresh noise once."""
    groups: list[tuple[list[int], list[Placed]]] = []  # (union box y0, y1, x0, x1), members
    for item in placed:
        box = list(item[3])
        members = [item]
        merged = True
        while merged:  # absorb every group the (growing) box overlaps
            merged = False
            for group in groups:
                other = group[0]
                if box[0] < other[1] and other[0] < box[1] and box[2] < other[3] \
                        and other[2] < box[3]:
                    groups.remove(group)
                    box = [min(box[0], other[0]), max(box[1], other[1]),
                           min(box[2], other[2]), max(box[3], other[3])]
                    members = group[1] + members
                    merged = True
                    break
        groups.append((box, members))
    return [members for _, members in groups]
