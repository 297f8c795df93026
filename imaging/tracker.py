"""Follow one particle through a sequence of frames, analysing a window around it."""

from __future__ import annotations

import math
from typing import Any

from numpy.typing import NDArray

from imaging.detection import Detection
from imaging.pipeline import DEFAULT_SETTINGS, Box, analyze, analyze_roi
from imaging.settings import ImagingSettings


class Tracker:
    """Analyse a ``roi_size_px`` window around the last position, the full frame when the
    particle is not there; with several particles, follow the one nearest the last position
    (never one farther than ``max_jump_px``).

    The first frame (or the first after :meth:`reset`) is analysed whole, without preference,
    so a frame with several particles is SEVERAL until one is chosen with :meth:`follow`.
    A particle not found keeps the last position: it is looked for near it again next time.
    """

    def __init__(self, settings: ImagingSettings = DEFAULT_SETTINGS) -> None:
        self.settings = settings
        self.last: tuple[float, float] | None = None
        #: The window the last update analysed, or None when it analysed the whole frame.
        self.window: Box | None = None

    def reset(self) -> None:
        """Forget the particle: the next frame is searched whole, without preference."""
        self.last = None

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
        if self.last is not None:
            self.window = self.window_around(*self.last)
            detection = analyze_roi(frame, self.window, self.settings, near=self.last)
            if detection is None:
                self.window = None  # not in the window: the whole frame decides
        if detection is None:
            detection = analyze(frame, self.settings, near=self.last)
        if detection.found:
            self.last = (detection.x_px, detection.y_px)
        return detection
