"""Follow one particle through a sequence of frames, analysing a window around it."""

from __future__ import annotations

import math
from typing import Any

from numpy.typing import NDArray

from navctl.imaging.detection import Detection
from navctl.imaging.pipeline import DEFAULT_SETTINGS, Box, analyze, analyze_roi
from navctl.imaging.settings import ImagingSettings


class Tracker:
    """Analyse a ``roi_size_px`` window around the last position, the full frame when the
    particle is not there; with several particles, follow the one nearest the last position
    (never one farther than ``max_jump_px``).

    The first frame (or the first after :meth:`reset`) is analysed whole, without preference,
    so a frame with several particles is SEVERAL until one is chosen with :meth:`follow`.
    A particle not found keeps the last position: it is looked for near it again next time,
    and the farthest it may have moved grows with each frame it was not seen in (or that is
    missing, :meth:`skip`): ``max_jump_px`` times the frames since it was last found.
    """

    def __init__(self, settings: ImagingSettings = DEFAULT_SETTINGS) -> None:
        self.settings = settings
        self.last: tuple[float, float] | None = None
        #: The window the last update analysed, or None when it analysed the whole frame.
        self.window: Box | None = None
        #: Frames since the particle was last found, minus one (0 right after a detection).
        self.missed = 0

    def reset(self) -> None:
        """Forget the particle: the next frame is searched whole, without preference."""
        self.last = None
        self.missed = 0

    def skip(self, frames: int = 1) -> None:
        """``frames`` frames are missing (not recorded, damaged): the particle may have moved
        that much farther."""
        self.missed += frames

    def follow(self, x_px: float, y_px: float) -> None:
        """Follow the particle nearest (x_px, y_px) from the next frame on."""
        self.last = (float(x_px), float(y_px))

    def window_around(self, x_px: float, y_px: float) -> Box:
        """The analysis window centred on (x_px, y_px)."""
        half = self.settings.roi_size_px / 2
        return (math.floor(x_px - half), math.floor(y_px - half), math.ceil(x_px + half) + 1,
                math.ceil(y_px + half) + 1)

    def update(self, frame: NDArray[Any]) -> Detection:
        """Detect the particle in ``frame`` and remember where it was found."""
        detection = None
        self.window = None
        settings = self.settings if not self.missed else self.settings.model_copy(
            update={"max_jump_px": self.settings.max_jump_px * (1 + self.missed)})
        if self.last is not None:
            self.window = self.window_around(*self.last)
            detection = analyze_roi(frame, self.window, settings, near=self.last)
            if detection is None:
                self.window = None  # not in the window: the whole frame decides
        if detection is None:
            detection = analyze(frame, settings, near=self.last)
        if detection.found:
            self.last = (detection.x_px, detection.y_px)
            self.missed = 0
        elif self.last is not None:
            self.missed += 1
        return detection
