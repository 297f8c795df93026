"""Spot mode on the simulated rig: where the AOD puts the beam, the light each particle gets
from a spot cycle, and a camera that shows the beam spot (for ``navctl calibrate aod``).

* :class:`SimAOD`: the simulated AOD's truth, an affine map from the two channels'
  frequencies (channel 1 deflects in x, channel 2 in y; MHz) to image px, and the beam spot
  (a top hat of ``spot_radius_um`` for the light, a Gaussian of ``spot_sigma_px`` for the
  camera). Defaults put 95 MHz on both channels at the middle of the 1280 x 1024 px field,
  42 px/MHz in x and 41.5 px/MHz in y, with small cross terms (a deflector pair turned by
  about 1° against the camera).
* :func:`spot_intensities`: pure; each particle's time-averaged intensity from the spots its
  centre is inside: the sum over those spots of peak x the spot's fraction of the cycle.
* :class:`SpotLight`: that, for the rig, from the simulated instruments' own state (the
  laser's output, the AOD's RF) and the cycle the scanner sends. To the simulated AOD the
  scanner sends each cycle once (not threaded: a virtual clock cannot run a thread, and
  nothing would gain from one in real time either), so the dwells come
  from the scanner's :attr:`~navctl.hardware.protocols.BeamScanner.slots`, not from the
  bytes; the laser's true output and the AOD's true RF state gate it. Without a cycle it is
  the homogeneous field's intensity, as :meth:`SimRig.intensity_w_mm2` computes it.
* :class:`SpotCamera`: wraps a camera and adds the beam spot, where the true map puts the
  simulated AOD's present frequencies, while its RF is on and the laser emits.

How these fold into the rig: :meth:`navctl.controller.live.rig.Rig.spot_mode` hands
:meth:`SpotLight.intensity_of` to ``_drive_the_simulated_particles`` in that module, the one
adapter point: it gives the rig ``intensity_of(positions_um (N, 2)) -> (N,)`` when the rig has
that seam (the N-particle rig, another change), else drives the one particle through
``SimRig.commanded_intensity``. ``navctl calibrate aod`` wraps the rig's camera in
:class:`SpotCamera`. Later, :class:`SimAOD` could become a field of ``SimRigSettings``
(``[sim] aod``) and :class:`SpotCamera`'s spot be drawn by ``SimCamera.grab`` itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from navctl.hardware.calibration import AODCalibration
from navctl.hardware.illumination import OpticalCalibration
from navctl.hardware.protocols import BeamScanner, Camera, Frame, OpensOnEnter
from navctl.sim_camera.devices import SimCobolt, SimMPDS

FloatArray = NDArray[np.float64]


class SimAOD(BaseModel):
    """The simulated AOD's truth (see the module docstring): x_px = centre_px[0] +
    px_per_mhz[0][0] (f_x - centre_mhz[0]) + px_per_mhz[0][1] (f_y - centre_mhz[1]), and
    likewise y_px with the second row."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    centre_mhz: tuple[float, float] = (95.0, 95.0)
    centre_px: tuple[float, float] = (639.5, 511.5)
    px_per_mhz: tuple[tuple[float, float], tuple[float, float]] = ((42.0, 0.7), (-0.7, 41.5))
    spot_radius_um: float = Field(2.1, gt=0.0, le=1000.0,
                                  description="the spot's radius for the light (top hat)")
    spot_sigma_px: float = Field(2.0, gt=0.3, le=50.0,
                                 description="the spot's size on the camera (Gaussian sigma)")
    spot_dn_per_mw: float = Field(40.0, gt=0.0, le=1e6,
                                  description="the spot's peak on the camera (8-bit DN per mW "
                                  "of laser output)")

    def calibration(self, residual_px: float = 0.0) -> AODCalibration:
        """The truth as the 6 parameters a calibration file holds."""
        (a1, a2), (b1, b2) = self.px_per_mhz
        fx0, fy0 = self.centre_mhz
        x0, y0 = self.centre_px
        return AODCalibration(x_px=(x0 - a1 * fx0 - a2 * fy0, a1, a2),
                              y_px=(y0 - b1 * fx0 - b2 * fy0, b1, b2), residual_px=residual_px)

    def position_px(self, f_x_mhz: ArrayLike, f_y_mhz: ArrayLike) -> tuple[FloatArray, FloatArray]:
        return self.calibration().position_px(f_x_mhz, f_y_mhz)


def spot_intensities(positions_px: ArrayLike, spots_px: ArrayLike, fractions: ArrayLike,
                     peak_w_mm2: float, radius_px: float) -> FloatArray:
    """Each particle's time-averaged intensity (W/mm²) in a spot cycle. Pure.

    Parameters
    ----------
    positions_px : (N, 2) particle centres, image px (x = column, y = row).
    spots_px : (M, 2) spot centres, image px.
    fractions : (M,) each spot's fraction of the cycle (>= 0, summing to at most 1).
    peak_w_mm2 : the intensity inside a spot while the beam is on it.
    radius_px : the spot's radius (a top hat): a particle whose centre is within it is lit.

    Returns
    -------
    (N,) intensities: peak x the sum of the fractions of the spots each particle is inside
    (two overlapping spots both count).
    """
    positions = np.asarray(positions_px, dtype=np.float64).reshape(-1, 2)
    spots = np.asarray(spots_px, dtype=np.float64).reshape(-1, 2)
    share = np.asarray(fractions, dtype=np.float64).reshape(-1)
    if len(share) != len(spots):
        raise ValueError(f"one fraction per spot: {len(spots)} spots, {len(share)} fractions")
    if not (np.all(np.isfinite(share)) and np.all(share >= 0) and share.sum() <= 1 + 1e-9):
        raise ValueError(f"fractions must be >= 0 and sum to at most 1, got {share.tolist()}")
    if not (math.isfinite(peak_w_mm2) and peak_w_mm2 >= 0 and radius_px > 0):
        raise ValueError(f"peak must be >= 0 W/mm² and the radius > 0 px, got {peak_w_mm2!r}, "
                         f"{radius_px!r}")
    if len(spots) == 0 or len(positions) == 0:
        return np.zeros(len(positions))
    gap = positions[:, None, :] - spots[None, :, :]
    inside = np.hypot(gap[..., 0], gap[..., 1]) <= radius_px
    return np.asarray(peak_w_mm2 * (inside @ share), dtype=np.float64)


class SpotLight:
    """The light at the sample on the simulated rig, in spot mode and out of it (see the
    module docstring): ``intensity_of(positions_px)``."""

    def __init__(self, laser: SimCobolt, aod: SimMPDS, scanner: BeamScanner,
                 optics: OpticalCalibration, pixel_size_um: float,
                 truth: SimAOD | None = None) -> None:
        self.laser, self.aod, self.scanner = laser, aod, scanner
        self.optics, self.pixel_size_um = optics, pixel_size_um
        self.truth = truth or SimAOD()

    def intensity_of(self, positions_px: ArrayLike) -> FloatArray:
        """The time-averaged intensity (W/mm²) at each (x_px, y_px)."""
        positions = np.asarray(positions_px, dtype=np.float64).reshape(-1, 2)
        output_w = self.laser.output_w
        if not self.aod.all_on or output_w <= 0:
            return np.zeros(len(positions))
        slots = self.scanner.slots
        if not slots:
            return np.full(len(positions), self.optics.intensity_w_mm2(output_w))
        period = sum(self.scanner.hop_s + dwell for _, dwell in slots)
        f_x, f_y = (np.array([s[0][i] for s in slots]) for i in (0, 1))
        x, y = self.truth.position_px(f_x, f_y)
        area_mm2 = math.pi * (self.truth.spot_radius_um * 1e-3) ** 2
        return spot_intensities(positions, np.column_stack([x, y]),
                                [dwell / period for _, dwell in slots],
                                output_w * self.optics.transmission / area_mm2,
                                self.truth.spot_radius_um / self.pixel_size_um)


class SpotCamera(OpensOnEnter):
    """``camera``'s frames with the beam spot added (a Gaussian of ``truth.spot_sigma_px``,
    ``truth.spot_dn_per_mw`` DN per mW of the laser's output, clipped at the sensor's
    maximum) where ``truth`` maps the simulated AOD's frequencies on ``x_channel`` and
    ``y_channel``, while every channel's RF is on and the laser emits. Opening and closing
    are the wrapped camera's owner's (the rig's): here they do nothing."""

    def __init__(self, camera: Camera, laser: SimCobolt, aod: SimMPDS,
                 truth: SimAOD | None = None, x_channel: int = 1, y_channel: int = 2) -> None:
        self.camera, self.laser, self.aod = camera, laser, aod
        self.truth = truth or SimAOD()
        self.x_channel, self.y_channel = x_channel, y_channel

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    @property
    def dropped_frames(self) -> int:
        return self.camera.dropped_frames

    def spot_px(self) -> tuple[float, float] | None:
        """Where the spot is on the image now, or None when no light passes."""
        if not self.aod.all_on or self.laser.output_w <= 0:
            return None
        x, y = self.truth.position_px(self.aod.frequency_mhz[self.x_channel],
                                      self.aod.frequency_mhz[self.y_channel])
        return float(x), float(y)

    def grab(self, timeout_s: float | None = None) -> Frame:
        frame = self.camera.grab(timeout_s)
        where = self.spot_px()
        if where is None:
            return frame
        return Frame(add_spot(frame.image, where, self.truth.spot_sigma_px,
                              self.truth.spot_dn_per_mw * self.laser.output_w * 1e3),
                     frame.index, frame.timestamp_s)


def add_spot(image: NDArray[Any], centre_px: Sequence[float], sigma_px: float,
             peak_dn8: float) -> NDArray[Any]:
    """A copy of ``image`` with a Gaussian spot of ``peak_dn8`` (8-bit DN; x256 for a 16-bit
    image) at ``centre_px`` (x, y), clipped at the dtype's maximum."""
    out = image.copy()
    x, y = float(centre_px[0]), float(centre_px[1])
    reach = 4.0 * sigma_px
    rows, cols = image.shape[:2]
    r0, r1 = max(math.floor(y - reach), 0), min(math.ceil(y + reach) + 1, rows)
    c0, c1 = max(math.floor(x - reach), 0), min(math.ceil(x + reach) + 1, cols)
    if r0 >= r1 or c0 >= c1:
        return out  # off the image
    yy, xx = np.mgrid[r0:r1, c0:c1]
    scale = 256.0 if image.dtype == np.uint16 else 1.0
    top = float(np.iinfo(image.dtype).max) if image.dtype.kind in "ui" else math.inf
    glow = peak_dn8 * scale * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma_px**2))
    out[r0:r1, c0:c1] = np.clip(np.rint(out[r0:r1, c0:c1] + glow), 0, top).astype(image.dtype)
    return out
