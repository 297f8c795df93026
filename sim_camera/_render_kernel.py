"""The renderer's supersampled coverage of one object, compiled (numba, cached).

For every pixel of the object's box, the mean over ss x ss sample points of the transmission
``levels[k]``: k = 3 outside the sphere of radius R, else the number of times (0, 1 or 2) the
vertical ray through the point crosses the capped hemisphere (see :mod:`navctl.sim_camera.render`).
A uniform disc (dust) is the same with n = (0, 0, 0) and levels (t, t, t, 1).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, error_model="numpy")
def coverage(
    x: float, y: float, radius: float, nx: float, ny: float, nz: float,
    levels: NDArray[np.float32], ss: int, x0: int, y0: int, width: int, height: int,
) -> NDArray[np.float32]:
    """(height, width) mean transmission of the box whose top-left pixel is (x0, y0)."""
    out = np.empty((height, width), np.float32)
    r2max = radius * radius
    step = 1.0 / ss
    for i in range(height):
        for j in range(width):
            total = 0.0
            for a in range(ss):
                v = y0 + i + (a + 0.5) * step - 0.5 - y
                for b in range(ss):
                    u = x0 + j + (b + 0.5) * step - 0.5 - x
                    r2 = u * u + v * v
                    if r2 >= r2max:
                        total += levels[3]
                        continue
                    h = math.sqrt(r2max - r2)
                    in_plane = u * nx + v * ny
                    k = 1 if in_plane + h * nz < 0.0 else 0  # the top surface point capped?
                    k += 1 if in_plane - h * nz < 0.0 else 0  # the bottom one?
                    total += levels[k]
            out[i, j] = total / (ss * ss)
    return out
