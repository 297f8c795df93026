"""The simulated rig's settings (the ``[sim]`` section of the config).

Kept apart from :mod:`navctl.sim_camera.rig` so that reading a config does not load the renderer
(OpenCV, the compiled kernels).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from navctl.hardware.illumination import OpticalCalibration
from navctl.sim_camera.physics import (
    PAPER_D_R_1_S,
    PAPER_D_T_UM2_S,
    PARTICLE_DIAMETER_UM,
    placement_fits,
)

if TYPE_CHECKING:
    from navctl.sim_camera.render import Appearance, CameraModel


class SimRigSettings(BaseModel):
    """The simulated rig: camera, particle truth, optics and devices (keys of ``[sim]``)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    width_px: int = Field(1280, ge=64, le=8192)
    height_px: int = Field(1024, ge=64, le=8192)
    pixel_size_um: float = Field(0.305, ge=0.01, le=100.0)
    bit_depth: Literal[8, 16] = Field(8, description="8 or 16")
    noise_dn: float = Field(5.0, ge=0.0, le=100.0,
                            description="noise sigma on the background (8-bit DN)")
    particles: int = Field(1, ge=1, le=500, description="particles in the sample, with a hard "
                           "core; more than one: placed by the seed, each its own azimuth")
    start_px: tuple[float, float] | None = Field(
        None, description="where the particle starts (one particle); default: a quarter in "
        "from the left")
    start_phi_deg: float = Field(0.0, ge=-360.0, le=360.0,
                                 description="initial azimuth of p (0 = +x; one particle)")
    start_psi_deg: float = Field(0.0, ge=-360.0, le=360.0,
                                 description="initial tilt of the cap axis (one particle)")
    threshold_w_mm2: float = Field(0.28, ge=0.0, le=100.0,
                                   description="the particle's true threshold")
    slope_um_s_per_w_mm2: float = Field(0.5, gt=0.0, le=1000.0, description="its true slope")
    d_t_um2_s: float = Field(PAPER_D_T_UM2_S, ge=0.0, le=100.0)
    d_r_1_s: float = Field(PAPER_D_R_1_S, ge=0.0, le=100.0)
    diameter_um: float = Field(PARTICLE_DIAMETER_UM, gt=0.0, le=100.0)
    epsilon: float = Field(1.0, ge=0.0, le=1000.0, description="rotation control: D_R* = "
                           "epsilon D_R while the light is off (1 = none, as in the lab)")
    optics: OpticalCalibration = Field(default_factory=OpticalCalibration,
                                       description="the true optics of the simulated rig")
    laser_max_power_w: float = Field(0.3, gt=0.0, le=100.0,
                                     description="what the laser allows (gmlp?)")
    max_step_s: float = Field(0.5, ge=0.001, le=10.0, description="longest physics step")

    @model_validator(mode="after")
    def _fits(self) -> SimRigSettings:
        if self.width_px * self.height_px > 4096 * 4096:
            raise ValueError(f"a {self.width_px} x {self.height_px} px frame is too large for "
                             "the simulated camera (at most 4096 x 4096 px, 16.8 Mpx)")
        if self.start_px is not None and not (0 <= self.start_px[0] <= self.width_px - 1 and
                                              0 <= self.start_px[1] <= self.height_px - 1):
            raise ValueError(f"start_px {list(self.start_px)} is outside the "
                             f"{self.width_px} x {self.height_px} px frame")
        if self.particles > 1 and self.start_px is not None:
            raise ValueError(f"start_px places the one particle; the seed places all "
                             f"{self.particles} (particles = {self.particles}): leave it out")
        problem = placement_fits(self.particles, self.field_um, self.diameter_um,
                                 self.diameter_um)
        if problem is not None:
            raise ValueError(f"particles = {self.particles}: {problem}")
        return self

    @property
    def field_um(self) -> tuple[float, float]:
        """The camera's field, W x H in µm (the frame's px times the pixel size): the rig's
        particles are placed in [0, W] x [0, H] (world µm, image axes), one diameter in from
        each edge, and so are the ensemble's (:mod:`navctl.controller.studies.ensemble`)."""
        return (self.width_px * self.pixel_size_um, self.height_px * self.pixel_size_um)

    def camera_model(self) -> CameraModel:
        from navctl.sim_camera.render import CameraModel

        return CameraModel(self.width_px, self.height_px, self.pixel_size_um, self.bit_depth)

    def appearance(self) -> Appearance:
        """Read and shot noise adding up to ``noise_dn`` on the background (shot noise at the
        renderer's default gain while it fits, read noise alone below that)."""
        from navctl.sim_camera.render import Appearance

        gain = Appearance().electrons_per_dn
        shot_var = Appearance().background_dn / gain
        if self.noise_dn**2 >= shot_var:
            return Appearance(read_noise_dn=math.sqrt(self.noise_dn**2 - shot_var),
                              electrons_per_dn=gain)
        return Appearance(read_noise_dn=self.noise_dn, electrons_per_dn=0.0)
