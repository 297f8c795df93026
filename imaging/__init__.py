"""The controller's eyes: frame -> Detection (position, orientation p, |p|, area, status).

Pure functions plus a small ROI tracker (one particle) and a multi-particle tracker (every
particle, each with an id: :mod:`navctl.imaging.multitracker`); numpy, OpenCV, scipy (the
assignment) and a numba-compiled per-blob kernel (:mod:`navctl.imaging._kernel`), no other
package of navctl's. Image axes: x = column, y = row, origin at the centre of pixel (0, 0),
y down; p points from the particle's barycenter to its intensity centroid, i.e. away from the
cap.

The names below are loaded on first use, so that importing :mod:`navctl.imaging.settings` (the
configuration) does not load OpenCV and the compiled kernels.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from navctl.imaging.calibration import in_plane_p_len_px, normalised_p
    from navctl.imaging.detection import Detection, Status
    from navctl.imaging.multitracker import MultiTracker, Track, Tracked
    from navctl.imaging.pipeline import analyze, analyze_all, analyze_roi, check_frame, warm_up
    from navctl.imaging.settings import ImagingSettings
    from navctl.imaging.tracker import Tracker

_WHERE = {
    "in_plane_p_len_px": "calibration", "normalised_p": "calibration",
    "Detection": "detection", "Status": "detection",
    "analyze": "pipeline", "analyze_all": "pipeline", "analyze_roi": "pipeline",
    "check_frame": "pipeline", "warm_up": "pipeline", "ImagingSettings": "settings",
    "Tracker": "tracker", "MultiTracker": "multitracker", "Track": "multitracker",
    "Tracked": "multitracker",
}
__all__ = [
    "Detection", "ImagingSettings", "MultiTracker", "Status", "Track", "Tracked", "Tracker",
    "analyze", "analyze_all", "analyze_roi", "check_frame", "in_plane_p_len_px",
    "normalised_p", "warm_up",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(import_module(f"navctl.imaging.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'navctl.imaging' has no attribute {name!r}")
