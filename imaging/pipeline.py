"""Frame -> :class:`Detection`: the paper's pipeline, with an anti-aliased silhouette.

Full frame: the background level is the median of a sparse grid of pixels; a coarse pass
(every ``coarse_step_px``-th pixel) finds the blobs darker than the threshold; each is then
measured in a window around it, exactly as in tracking (ROI) mode. ROI mode: the same window
analysis on a window around the last position (its background is the median of the window's
border); a particle not in the window, or cut by its border, sends the analysis to the full
frame.

Window analysis, for each below-threshold blob whose area is plausible for a particle (dust
and noise are smaller or fainter, clumps larger):

* the silhouette is filled from the outer contour; its 1-px erosion is the *interior*;
* the inside level L of every pixel: its own value in the interior, and near the rim the
  brightest interior value within a few pixels (so a rim pixel on the cap side is judged
  against the cap, on the crescent side against the crescent);
* coverage w = clip((B - I) / (B - L), 0, 1) on the rim, 1 in the interior: an anti-aliased
  silhouette whose barycenter has no pixelisation error (a binary mask's barycenter moves in
  1-px steps, which is a large part of |p|);
* contrast stretch s = clip((L - lo) / (hi - lo), 0, 1) with lo/hi the 5th/95th percentile of
  the interior: 0 on the cap, 1 on the bright crescent;
* barycenter b = centroid of w, intensity centroid c = centroid of w s, p = c - b. The same
  coverage in both centroids makes their residual edge errors cancel in p.

Every particle (:func:`analyze_all`, for the multi-particle tracker): the same coarse pass and
window analysis, every plausible blob measured instead of one chosen; a blob of about k
particles' area (touching particles) is split into k MERGED detections.

The per-pixel work runs in a compiled kernel (:mod:`navctl.imaging._kernel`). Nothing here raises on
bad frame *content* (blank, noise, saturated, cut by the border): that is a status. A frame of
the wrong type or shape raises ``TypeError``/``ValueError``.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from navctl.imaging import _kernel
from navctl.imaging.detection import Detection, Status
from navctl.imaging.settings import ImagingSettings

DEFAULT_SETTINGS = ImagingSettings()
_PAD = 4  # px of background kept around a blob for its measurement

Box = tuple[int, int, int, int]  # x0, y0, x1, y1 (end-exclusive), in frame pixels


def check_frame(frame: Any) -> NDArray[Any]:
    """``frame`` if it is a 2-D uint8 or uint16 numpy array; a clear error otherwise."""
    if not isinstance(frame, np.ndarray):
        raise TypeError(f"a frame must be a numpy array, got {type(frame).__name__}")
    if frame.dtype not in (np.uint8, np.uint16):
        raise TypeError(f"a frame must be uint8 or uint16 (8- or 16-bit grey), got {frame.dtype}")
    if frame.ndim != 2:
        raise ValueError(f"a frame must be 2-D (rows, columns) grey, got shape {frame.shape}")
    if frame.shape[0] < 8 or frame.shape[1] < 8:
        raise ValueError(f"a frame must be at least 8 x 8 px, got shape {frame.shape}")
    return frame


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel the pipeline uses, for 8- and 16-bit
    frames, so that the first real frame is as fast as the rest. A second is a long time in a
    0.5 s loop; the loop calls this before it switches the light on."""
    yy, xx = np.mgrid[0:48, 0:48]
    disc = np.hypot(xx - 24, yy - 24) < 7
    for dtype, scale in ((np.uint8, 1), (np.uint16, 256)):
        frame = np.where(disc, 90 * scale, 200 * scale).astype(dtype)
        analyze(frame)
        analyze_roi(frame, (4, 4, 44, 44), near=(24.0, 24.0))


def analyze(
    frame: NDArray[Any],
    settings: ImagingSettings = DEFAULT_SETTINGS,
    roi: Box | None = None,
    near: tuple[float, float] | None = None,
) -> Detection:
    """Find the particle in ``frame`` (or first in the window ``roi``) and measure it.

    ``near``: a position (px) to prefer when there are several candidates; the nearest one
    within ``settings.max_jump_px`` is taken, and none farther (tracking).
    """
    check_frame(frame)
    if roi is not None:
        found = analyze_roi(frame, roi, settings, near)
        if found is not None:
            return found
    return _analyze_full(frame, settings, near)


def analyze_roi(
    frame: NDArray[Any],
    roi: Box,
    settings: ImagingSettings = DEFAULT_SETTINGS,
    near: tuple[float, float] | None = None,
) -> Detection | None:
    """Analyse only the window ``roi`` (its background: the median of the window's border).

    None when the particle is not in the window or is cut by its border (not the frame's):
    then only the whole frame can tell. The result depends on the window's pixels alone, so it
    can be reproduced from a recorded crop that contains the window.
    """
    check_frame(frame)
    found = _analyze_window(frame, roi, settings, near, background=None)
    if found is None or found.status is Status.NOT_FOUND:
        return None
    return found


def analyze_all(frame: NDArray[Any], settings: ImagingSettings = DEFAULT_SETTINGS
                ) -> list[Detection]:
    """Every particle in ``frame``, each measured as :func:`analyze` measures one.

    The blobs are found as :func:`analyze` finds them (the frame's background level, the
    coarse pass) and every plausible one is measured in a window around it (a blob cut by its
    window's border, in a window grown around it). Returned in reading order (by y, then x):
    FOUND, EDGE (cut by the frame's border) and SATURATED detections, with ``candidates`` the
    number of detections; and for a blob of two to :data:`MAX_MERGED` touching particles
    (its area about that many particles'), one MERGED detection per particle at its share
    of the blob (the centroids of a k-means split of the silhouette; p NaN, the area the
    blob's over k), so that two touching particles stay two. A blank or saturated frame
    gives no detections (:func:`analyze` tells which). Same conventions as
    :class:`Detection`: x = column, y = row, origin at the centre of pixel (0, 0).

    Examples
    --------
    >>> [d.status.value for d in analyze_all(frame)]  # doctest: +SKIP
    ['found', 'found', 'merged', 'merged', 'edge']
    """
    check_frame(frame)
    background = _frame_background(frame, settings)
    step, offset, contours = _coarse_blobs(frame, settings, background)
    margin = step + _PAD
    seen: set[Box] = set()
    found: list[Detection] = []
    for contour in contours:
        bx, by, bw, bh = cv2.boundingRect(contour)
        box = (bx * step + offset - margin, by * step + offset - margin,
               (bx + bw - 1) * step + offset + margin + 1,
               (by + bh - 1) * step + offset + margin + 1)
        found += _all_in_window(frame, box, settings, background, seen, grow=MAX_MERGED)
    found.sort(key=lambda d: (d.y_px, d.x_px))
    return [_with(d, candidates=len(found)) for d in found]


#: The most touching particles one blob is taken for (a blob of area A particles' is
#: round(A) of them, at least 2); a larger blob is a clump, left out.
MAX_MERGED = 4


def _all_in_window(
    frame: NDArray[Any],
    box: Box,
    settings: ImagingSettings,
    background: float,
    seen: set[Box],
    grow: int,
) -> list[Detection]:
    """Every plausible blob in the window ``box`` not already in ``seen`` (frame bounding
    boxes of the blobs measured), measured; a blob cut by the window's border (not the
    frame's) is left to a window grown around it (at most ``grow`` times over)."""
    height, width = frame.shape
    x0, y0 = max(0, box[0]), max(0, box[1])
    x1, y1 = min(width, box[2]), min(height, box[3])
    if x1 - x0 < 2 or y1 - y0 < 2:
        return []
    view = frame[y0:y1, x0:x1]
    top = _top(frame)
    mask = _darker_than(view, _threshold(background, settings))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    expected = settings.expected_area_px
    lo_area = settings.min_area_fraction * expected
    hi_area = settings.max_area_fraction * expected
    margin = settings.coarse_step_px + _PAD
    out: list[Detection] = []
    for contour in contours:
        area = _blob_area(contour)
        if area < lo_area:
            continue
        count = 1 if area <= hi_area else max(2, round(area / expected))
        if count > MAX_MERGED:
            continue
        bx, by, bw, bh = cv2.boundingRect(contour)
        key = (bx + x0, by + y0, bw, bh)
        if key in seen:
            continue
        # cut by a side of the window that is not the frame's border
        cut = ((bx <= 0 < x0) or (by <= 0 < y0) or (bx + bw >= x1 - x0 and x1 < width)
               or (by + bh >= y1 - y0 and y1 < height))
        if cut:
            if grow:
                grown = (key[0] - margin, key[1] - margin, key[0] + bw + margin,
                         key[1] + bh + margin)
                out += _all_in_window(frame, grown, settings, background, seen, grow - 1)
            continue
        seen.add(key)
        touches_frame = (key[0] <= 0 or key[1] <= 0 or key[0] + bw >= width
                         or key[1] + bh >= height)
        if count == 1:
            out.append(_measure(view, (x0, y0), contour, background, settings, top,
                                Status.FOUND, touches_frame, 1))
        else:
            out += _split(contour, (x0, y0), count, area, background)
    return out


def _split(contour: NDArray[Any], origin: tuple[int, int], count: int, area: float,
           background: float) -> list[Detection]:
    """The ``count`` touching particles of one blob: a k-means split of its silhouette's
    pixels, started evenly along the blob's long axis (deterministic)."""
    bx, by, bw, bh = cv2.boundingRect(contour)
    filled = np.zeros((bh, bw), np.uint8)
    cv2.drawContours(filled, [contour], -1, 1, thickness=-1, offset=(-bx, -by))
    rows, columns = np.nonzero(filled)
    points = np.column_stack([columns, rows]).astype(np.float64)
    centres = _kmeans(points, count)
    return [Detection(Status.MERGED, float(x) + bx + origin[0], float(y) + by + origin[1],
                      area_px=area / count, candidates=count, background=background)
            for x, y in centres]


def _kmeans(points: NDArray[np.float64], count: int, iterations: int = 20
            ) -> NDArray[np.float64]:
    """Lloyd's k-means of ``points`` (n, 2) into ``count`` clusters, started at ``count``
    points spread evenly along the principal axis (as far apart as a chain of discs)."""
    mean = points.mean(axis=0)
    centred = points - mean
    _, vectors = np.linalg.eigh(centred.T @ centred / len(points))
    axis = vectors[:, -1]
    spread = float(np.std(centred @ axis)) * math.sqrt(3 * (count - 1) / (count + 1))
    centres: NDArray[np.float64] = mean + np.outer(np.linspace(-spread, spread, count), axis)
    for _ in range(iterations):
        label = ((points[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2).argmin(axis=1)
        moved = centres.copy()
        for k in range(count):
            if np.any(label == k):
                moved[k] = points[label == k].mean(axis=0)
        if np.allclose(moved, centres, atol=1e-3):
            return moved
        centres = moved
    return centres


def _top(frame: NDArray[Any]) -> int:
    return 255 if frame.dtype == np.uint8 else 65535


def _darker_than(view: NDArray[Any], level: float) -> NDArray[np.uint8]:
    """255 where a pixel is darker than ``level``, else 0 (OpenCV: fast on strided views)."""
    return cv2.compare(view, level, cv2.CMP_LT)  # type: ignore[call-overload, no-any-return]


def _threshold(background: float, settings: ImagingSettings) -> float:
    if settings.threshold_mode == "fixed" and settings.fixed_threshold is not None:
        return settings.fixed_threshold
    return settings.relative_threshold * background


def _frame_background(frame: NDArray[Any], settings: ImagingSettings) -> float:
    """The frame's background level: the median of every ``background_step_px``-th pixel."""
    step = settings.background_step_px
    first = min(step // 2, min(frame.shape) - 1)  # a step larger than the frame: one pixel
    sample = frame[first::step, first::step].ravel()
    return float(np.partition(sample, sample.size // 2)[sample.size // 2])


def _coarse_blobs(
    frame: NDArray[Any], settings: ImagingSettings, background: float
) -> tuple[int, int, Any]:
    """(step, offset, outer contours) of the below-threshold blobs on the coarse grid: frame
    pixel = coarse pixel x step + offset."""
    coarse_step = settings.coarse_step_px
    offset = min(coarse_step // 2, min(frame.shape) - 1)
    mask = _darker_than(frame[offset::coarse_step, offset::coarse_step],
                        _threshold(background, settings))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return coarse_step, offset, contours


def _analyze_full(
    frame: NDArray[Any], settings: ImagingSettings, near: tuple[float, float] | None
) -> Detection:
    background = _frame_background(frame, settings)
    coarse_step, offset, contours = _coarse_blobs(frame, settings, background)
    half = max(settings.roi_size_px, 3 * settings.particle_diameter_px) / 2
    measured = []
    for contour in contours:
        cx, cy = _centre(contour)
        x, y = cx * coarse_step + offset, cy * coarse_step + offset
        box = (math.floor(x - half), math.floor(y - half), math.ceil(x + half) + 1,
               math.ceil(y + half) + 1)
        found = _analyze_window(frame, box, settings, (x, y), background, grow=True)
        if found is not None and found.status is not Status.NOT_FOUND:
            measured.append(found)
    if not measured:
        clipped = background >= _top(frame)
        return Detection(Status.SATURATED if clipped else Status.NOT_FOUND, background=background)
    count = len(measured)
    if near is not None:
        best = min(measured, key=lambda d: math.hypot(d.x_px - near[0], d.y_px - near[1]))
        if math.hypot(best.x_px - near[0], best.y_px - near[1]) > settings.max_jump_px:
            return Detection(Status.NOT_FOUND, candidates=count, background=background)
        return _with(best, candidates=count)
    if count == 1:
        return measured[0]
    expected = settings.expected_area_px
    best = min(measured, key=lambda d: abs(d.area_px - expected))
    return _with(best, status=Status.SEVERAL, candidates=count)


def _with(d: Detection, **changes: Any) -> Detection:
    fields = {k: getattr(d, k) for k in Detection.__dataclass_fields__}
    return Detection(**(fields | changes))


def _analyze_window(
    frame: NDArray[Any],
    box: Box,
    settings: ImagingSettings,
    near: tuple[float, float] | None,
    background: float | None,
    grow: bool = False,
) -> Detection | None:
    """Analyse the window ``box``; None if the particle is cut by the window's border (not
    the frame's) and the window may not ``grow`` to take it in."""
    height, width = frame.shape
    x0, y0 = max(0, box[0]), max(0, box[1])
    x1, y1 = min(width, box[2]), min(height, box[3])
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    view = frame[y0:y1, x0:x1]
    if background is None:
        background = float(_kernel.border_median(view))
    top = _top(frame)
    mask = _darker_than(view, _threshold(background, settings))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    lo_area = settings.min_area_fraction * settings.expected_area_px
    hi_area = settings.max_area_fraction * settings.expected_area_px
    blobs = [c for c in contours if lo_area <= _blob_area(c) <= hi_area]
    if not blobs:
        return Detection(Status.NOT_FOUND, background=background)

    chosen, status = _choose(blobs, near, (x0, y0), settings)
    if chosen is None:
        return Detection(Status.NOT_FOUND, candidates=len(blobs), background=background)
    bx, by, bw, bh = cv2.boundingRect(chosen)
    touches_frame = (bx + x0 <= 0 or by + y0 <= 0 or bx + x0 + bw >= width
                     or by + y0 + bh >= height)
    touches_window = bx <= 0 or by <= 0 or bx + bw >= x1 - x0 or by + bh >= y1 - y0
    if touches_window and not touches_frame:
        if not grow:
            return None
        w, h = x1 - x0, y1 - y0
        return _analyze_window(frame, (x0 - w // 2, y0 - h // 2, x1 + w // 2, y1 + h // 2),
                               settings, near, background, grow=False)

    return _measure(view, (x0, y0), chosen, background, settings, top, status, touches_frame,
                    len(blobs))


def _measure(
    view: NDArray[Any],
    origin: tuple[int, int],
    contour: NDArray[Any],
    background: float,
    settings: ImagingSettings,
    top: int,
    status: Status,
    touches_frame: bool,
    candidates: int,
) -> Detection:
    """Measure the blob ``contour`` of ``view`` (whose top-left pixel is ``origin`` in the
    frame) in a window of its bounding box plus ``_PAD``; ``status`` unless the blob touches
    the frame (EDGE) or is clipped (SATURATED)."""
    bx, by, bw, bh = cv2.boundingRect(contour)
    height, width = view.shape
    wx0, wy0 = max(bx - _PAD, 0), max(by - _PAD, 0)
    wx1, wy1 = min(bx + bw + _PAD, width), min(by + bh + _PAD, height)
    window = view[wy0:wy1, wx0:wx1]
    filled = np.zeros(window.shape, np.uint8)
    cv2.drawContours(filled, [contour], -1, 1, thickness=-1, offset=(-wx0, -wy0))
    x, y, px, py, area, clipped = _kernel.measure(window, filled, background, float(top))
    if touches_frame:
        status = Status.EDGE
    elif clipped > settings.saturation_fraction * window.size or background >= top:
        status = Status.SATURATED
    return Detection(status, x + wx0 + origin[0], y + wy0 + origin[1], px, py, area,
                     candidates, background)


def _blob_area(contour: NDArray[Any]) -> float:
    """Pixel area of a blob from its outer contour (polygon area plus half its perimeter)."""
    return float(cv2.contourArea(contour) + cv2.arcLength(contour, True) / 2 + 1)


def _centre(contour: NDArray[Any]) -> tuple[float, float]:
    x, y, w, h = cv2.boundingRect(contour)
    return x + (w - 1) / 2, y + (h - 1) / 2


def _choose(
    blobs: list[NDArray[Any]],
    near: tuple[float, float] | None,
    offset: tuple[int, int],
    settings: ImagingSettings,
) -> tuple[NDArray[Any] | None, Status]:
    """The blob to measure and its status (FOUND, or SEVERAL with nothing to choose by)."""
    if near is not None:
        def distance(c: NDArray[Any]) -> float:
            cx, cy = _centre(c)
            return math.hypot(cx + offset[0] - near[0], cy + offset[1] - near[1])

        best = min(blobs, key=distance)
        if distance(best) > settings.max_jump_px:
            return None, Status.NOT_FOUND
        return best, Status.FOUND
    if len(blobs) == 1:
        return blobs[0], Status.FOUND
    expected = settings.expected_area_px
    return min(blobs, key=lambda c: abs(_blob_area(c) - expected)), Status.SEVERAL
