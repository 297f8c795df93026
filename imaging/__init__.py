"""The controller's eyes: frame -> Detection (position, orientation p, |p|, area, status).

Pure functions plus a small ROI tracker; numpy and OpenCV only. Image axes: x = column,
y = row, origin at the centre of pixel (0, 0), y down; p points from the particle's barycenter
to its intensity centroid, i.e. away from the cap.
"""

from imaging.calibration import in_plane_p_len_px, normalised_p
from imaging.detection import Detection, Status
from imaging.pipeline import analyze, analyze_roi, check_frame, warm_up
from imaging.settings import ImagingSettings
from imaging.tracker import Tracker

__all__ = [
    "Detection", "ImagingSettings", "Status", "Tracker", "analyze", "analyze_roi", "check_frame",
    "in_plane_p_len_px", "normalised_p", "warm_up",
]
