"""The per-blob measurement of :mod:`navctl.imaging.pipeline`, compiled (numba, cached).

One pass over a small window around the blob (a few hundred pixels) does what would otherwise
take some thirty numpy calls, each with its own overhead: the 1-px erosion of the silhouette
(the interior), the inside level L (the interior's own values, and near the rim the brightest
interior value within 4 px: a 5x5 dilation applied twice, done as a separable 9x9 maximum), the
5x5 rim, the coverage w = clip((B - I) / (B - L), 0, 1), the contrast stretch
s = clip((L - lo) / (hi - lo), 0, 1) between the 5th and 95th percentile of the interior, and
the two centroids. See :mod:`navctl.imaging.pipeline` for why each step is there.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, error_model="numpy")
def _erode3(filled: NDArray[np.uint8]) -> NDArray[np.bool_]:
    height, width = filled.shape
    out = np.zeros((height, width), np.bool_)
    for i in range(1, height - 1):
        for j in range(1, width - 1):
            ok = True
            for di in range(-1, 2):
                for dj in range(-1, 2):
                    if filled[i + di, j + dj] == 0:
                        ok = False
            out[i, j] = ok
    return out


@numba.njit(cache=True, error_model="numpy")
def _max_filter(values: NDArray[np.float32], half: int) -> NDArray[np.float32]:
    """Square (2 half + 1) maximum filter, zero outside the window; separable."""
    height, width = values.shape
    rows = np.zeros((height, width), np.float32)
    for i in range(height):
        for j in range(width):
            best = np.float32(0.0)
            for k in range(max(0, j - half), min(width, j + half + 1)):
                best = max(best, values[i, k])
            rows[i, j] = best
    out = np.zeros((height, width), np.float32)
    for j in range(width):
        for i in range(height):
            best = np.float32(0.0)
            for k in range(max(0, i - half), min(height, i + half + 1)):
                best = max(best, rows[k, j])
            out[i, j] = best
    return out


@numba.njit(cache=True, error_model="numpy")
def border_median(view: NDArray[np.generic]) -> float:
    """Median (upper, for an even count) of the pixels on the border of ``view``."""
    height, width = view.shape
    values = np.empty(2 * (height + width) - 4, np.float64)
    k = 0
    for j in range(width):
        values[k] = view[0, j]
        values[k + 1] = view[height - 1, j]
        k += 2
    for i in range(1, height - 1):
        values[k] = view[i, 0]
        values[k + 1] = view[i, width - 1]
        k += 2
    values.sort()
    return float(values[len(values) // 2])


@numba.njit(cache=True, error_model="numpy")
def measure(
    window: NDArray[np.generic], filled: NDArray[np.uint8], background: float, top: float
) -> tuple[float, float, float, float, float, int]:
    """(barycenter x, y, p_x, p_y, area, pixels at or above ``top``) of the silhouette
    ``filled`` (0/1) in ``window``.

    Coordinates are window pixels (origin at the centre of pixel (0, 0)). p = (0, 0) for a
    uniform blob (no crescent); NaNs if the silhouette is empty.
    """
    height, width = window.shape
    clipped = 0
    for i in range(height):
        for j in range(width):
            if window[i, j] >= top:
                clipped += 1
    inside = _erode3(filled)
    if not inside.any():
        inside = filled > 0
    interior_values = np.zeros((height, width), np.float32)
    for i in range(height):
        for j in range(width):
            if inside[i, j]:
                interior_values[i, j] = window[i, j]
    near = _max_filter(interior_values, 4)
    filled_f = filled.astype(np.float32)
    rim = _max_filter(filled_f, 2)

    count = 0
    for i in range(height):
        for j in range(width):
            if inside[i, j]:
                count += 1
    values = np.empty(count, np.float32)
    k = 0
    for i in range(height):
        for j in range(width):
            if inside[i, j]:
                values[k] = window[i, j]
                k += 1
    values.sort()
    lo = np.float64(values[int(0.05 * (count - 1))])
    hi = np.float64(values[int(0.95 * (count - 1))])
    span = max(hi - lo, 1e-6)

    m00 = m10 = m01 = n00 = n10 = n01 = 0.0
    for i in range(height):
        for j in range(width):
            if inside[i, j]:
                weight, level = 1.0, np.float64(window[i, j])
            elif rim[i, j] > 0:
                level = np.float64(near[i, j])
                weight = (background - window[i, j]) / max(background - level, 1.0)
                weight = min(max(weight, 0.0), 1.0)
            else:
                continue
            stretch = min(max((level - lo) / span, 0.0), 1.0)
            m00 += weight
            m10 += weight * j
            m01 += weight * i
            n00 += weight * stretch
            n10 += weight * stretch * j
            n01 += weight * stretch * i
    if m00 <= 0.0:
        return np.nan, np.nan, np.nan, np.nan, 0.0, clipped
    bx, by = m10 / m00, m01 / m00
    if n00 <= 0.0 or hi - lo <= 0.0:
        return bx, by, 0.0, 0.0, m00, clipped
    return bx, by, n10 / n00 - bx, n01 / n00 - by, m00, clipped
