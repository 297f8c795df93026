"""Imaging settings: a frozen, strict pydantic model (a typo in the config fails loudly)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

#: The paper's particle (4.2 µm) on the default camera (0.305 µm/px).
DEFAULT_PARTICLE_DIAMETER_PX = 4.2 / 0.305


class ImagingSettings(BaseModel):
    """How frames are turned into detections. Grey levels are in the frame's own units (DN)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    threshold_mode: Literal["relative", "fixed"] = Field(
        "relative", description="relative: a fraction of the background level; fixed: a level")
    relative_threshold: float = Field(
        0.7, gt=0.0, lt=1.0, description="pixels darker than this fraction of the background "
        "level belong to a particle")
    fixed_threshold: float | None = Field(
        None, gt=0.0, le=65535.0,
        description="pixels darker than this level (DN) belong to a particle")
    particle_diameter_px: float = Field(
        DEFAULT_PARTICLE_DIAMETER_PX, gt=2.0, le=1000.0,
        description="expected particle diameter in px")
    min_area_fraction: float = Field(
        0.3, gt=0.0, lt=1.0,
        description="smallest accepted blob area, as a fraction of the particle's")
    max_area_fraction: float = Field(
        1.5, gt=1.0, le=100.0,
        description="largest accepted blob area, as a multiple of the particle's "
        "(a sphere's silhouette is a disc at any tilt; two touching particles are about 2)")
    roi_size_px: int = Field(
        48, ge=16, le=4096,
        description="side of the square window analysed around the last position")
    max_jump_px: float = Field(
        20.0, gt=0.0, le=10_000.0,
        description="tracking: the farthest a particle may move between frames")
    saturation_fraction: float = Field(
        0.01, gt=0.0, le=1.0, description="more than this fraction of the analysed pixels at "
        "the sensor's maximum marks the detection as saturated")
    coarse_step_px: int = Field(
        4, ge=1, le=64, description="full frame: candidates are looked for on every n-th pixel "
        "first (the particle must span a few of them), then measured at full resolution")
    background_step_px: int = Field(
        16, ge=1, le=1024, description="full frame: the background level is the median of "
        "every n-th pixel in each direction")

    @property
    def expected_area_px(self) -> float:
        return 3.141592653589793 * (self.particle_diameter_px / 2) ** 2
