"""Orientation calibration: |p| (px) of an in-plane particle, so the strategies get |p| = cos psi.

|p| measured in pixels depends on the optics, the particle and the settings. It is largest when
the cap axis lies in the image plane (psi = 0) and falls towards 0 as the cap turns up or down.
Over a recording of a freely rotating particle the in-plane value is a high quantile of |p|
(a quantile, not the maximum, so that noise does not set the scale).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from navctl.imaging.detection import Detection


def in_plane_p_len_px(p_len_px: Iterable[float], quantile: float = 0.95) -> float:
    """The |p| (px) of an in-plane particle, from the |p| of many frames of a free particle."""
    values = np.asarray([v for v in p_len_px if math.isfinite(v)], dtype=np.float64)
    if len(values) < 10:
        raise ValueError(f"need |p| from at least 10 frames to calibrate, got {len(values)}")
    if not 0.5 <= quantile < 1.0:
        raise ValueError(f"quantile must be in [0.5, 1), got {quantile!r}")
    scale = float(np.quantile(values, quantile))
    if scale <= 0:
        raise ValueError("|p| is 0 in nearly every frame: no orientation to calibrate")
    return scale


def normalised_p(detection: Detection, in_plane_px: float) -> tuple[float, float]:
    """p in units of the in-plane |p|, its length clipped to 1 (|p| = cos psi)."""
    px, py = detection.px_px / in_plane_px, detection.py_px / in_plane_px
    length = math.hypot(px, py)
    if length > 1.0:
        px, py = px / length, py / length
    return px, py
