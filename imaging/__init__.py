"""The controller's eyes: frame -> Detection (position, orientation p, |p|, area, status).

Pure functions plus a small ROI tracker; numpy, OpenCV and a numba-compiled per-blob kernel
(:mod:`navctl.imaging._kernel`), no other package of navctl's. Image axes: x = column,
y = row, origin at the centre of pixel (0, 0), y down; p points from the particle's barycenter
to its intensity centroid, i.e. away from the cap.

The names below are loaded on first use, so that importing :mod:`navctl.imaging.settings` (the
configuration) does not load OpenCV and the compiled kernels.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from navctl.imaging.calibration import in_plane_p_len_px, normalised_p
    from navctl.imaging.detection import Detection, Status
    from navctl.imaging.pipeline import analyze, analyze_roi, check_frame, warm_up
    from navctl.imaging.settings import ImagingSettings
    from navctl.imaging.tracker import Tracker

_WHERE = {
    "in_plane_p_len_px": "calibration", "normalised_p": "calibration",
    "Detection": "detection", "Status": "detection",
    "analyze": "pipeline", "analyze_roi": "pipeline", "check_frame": "pipeline",
    "warm_up": "pipeline", "ImagingSettings": "settings", "Tracker": "tracker",
}
__all__ = [
    "Detection", "ImagingSettings", "Status", "Tracker", "analyze", "analyze_roi", "check_frame",
    "in_plane_p_len_px", "normalised_p", "warm_up",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(import_module(f"navctl.imaging.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'navctl.imaging' has no attribute {name!r}")
