"""What the image pipeline reports about one frame."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any


class Status(StrEnum):
    """Outcome of the analysis of one frame (or window)."""

    FOUND = "found"
    NOT_FOUND = "not_found"
    SEVERAL = "several"  # more than one particle-like blob and nothing to choose by
    EDGE = "edge"  # the particle touches the frame border, so its shape is cut
    SATURATED = "saturated"  # the sensor clipped the particle or the background
    #: one of two or more touching particles that form one blob (``analyze_all`` only): the
    #: position is its share of the blob, p is unknown (NaN)
    MERGED = "merged"


@dataclass(frozen=True)
class Detection:
    """Position and orientation of the particle in one frame, in pixels.

    Conventions: x = column, y = row, origin at the centre of pixel (0, 0), y down. (x_px, y_px)
    is the barycenter of the particle's (anti-aliased) silhouette; p = (px_px, py_px) points
    from the barycenter to the intensity centroid, away from the cap; p_len_px = |p| (largest
    when the cap axis lies in the image plane, 0 when it points up or down). ``area_px`` is the
    silhouette's area. For a status other than FOUND the numbers, where known, describe the
    best candidate, and are NaN otherwise. ``candidates`` counts particle-like blobs seen.
    """

    status: Status
    x_px: float = math.nan
    y_px: float = math.nan
    px_px: float = math.nan
    py_px: float = math.nan
    area_px: float = math.nan
    candidates: int = 0
    background: float = math.nan

    @property
    def found(self) -> bool:
        return self.status is Status.FOUND

    @property
    def p_len_px(self) -> float:
        return math.hypot(self.px_px, self.py_px)

    @property
    def phi_deg(self) -> float:
        """Azimuth of p, atan2(py, px), in degrees (from +x towards +y: clockwise on screen)."""
        return math.degrees(math.atan2(self.py_px, self.px_px))

    def as_dict(self) -> dict[str, Any]:
        """The contract's per-frame fields (``navctl analyze --json``) plus status and area."""
        return {
            "found": self.found, "status": self.status.value,
            "x_px": self.x_px, "y_px": self.y_px, "px_px": self.px_px, "py_px": self.py_px,
            "p_len_px": self.p_len_px, "phi_deg": self.phi_deg, "area_px": self.area_px,
            "candidates": self.candidates,
        }
