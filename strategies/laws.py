"""The navigation laws in component form.

Every law is a function ``law(x, y, px, py, x0, y0, xt, yt, v_max, alpha0, sigma_t) -> v`` of
plain numbers or numpy arrays that broadcast: r = (x, y), p = (px, py), r0 = (x0, y0),
r_T = (xt, yt), all in image axes (µm for positions; p unit-free), alpha0 in radians, the
target diameter sigma_t in µm, v and v_max in µm/s.

They use only arithmetic, comparisons and numpy ufuncs, and combine cases by multiplying with
booleans instead of branching, so the *same source* runs vectorised on numpy arrays (the live
loop, tests) and compiles with numba to a scalar function inside the ensemble kernel
(``navctl.controller.studies.ensemble``). They never return NaN: an unknown direction
(|p| = 0, or r = r_T) gives v = 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np

Num = Any  # float or numpy array; the laws are written to accept both


def angle(ux: Num, uy: Num, vx: Num, vy: Num) -> Num:
    """Unsigned angle between u and v in [0, pi] (rad), as atan2(|u x v|, u . v).

    Equals the paper's arccos of the normalised dot product, and stays accurate near 0 and pi.
    It is 0 when either vector has zero length; callers mask those cases with :func:`nonzero`.
    """
    return np.arctan2(np.abs(ux * vy - uy * vx), ux * vx + uy * vy)


def nonzero(ux: Num, uy: Num) -> Num:
    """True where the vector u has non-zero length."""
    return ux * ux + uy * uy > 0.0


def onoff_law(
    x: Num, y: Num, px: Num, py: Num, x0: Num, y0: Num, xt: Num, yt: Num,
    v_max: Num, alpha0: Num, sigma_t: Num,
) -> Num:
    """OnOff: v_max if alpha <= alpha0 else 0, alpha = angle(p, r_T - r)."""
    dx, dy = xt - x, yt - y
    known = nonzero(px, py) & nonzero(dx, dy)
    return v_max * (known & (angle(px, py, dx, dy) <= alpha0))


def linscl_law(
    x: Num, y: Num, px: Num, py: Num, x0: Num, y0: Num, xt: Num, yt: Num,
    v_max: Num, alpha0: Num, sigma_t: Num,
) -> Num:
    """LinScl: v_max (alpha0 - alpha) / alpha0 if alpha <= alpha0 else 0."""
    dx, dy = xt - x, yt - y
    known = nonzero(px, py) & nonzero(dx, dy)
    return v_max * np.maximum(alpha0 - angle(px, py, dx, dy), 0.0) / alpha0 * known


def mindev_law(
    x: Num, y: Num, px: Num, py: Num, x0: Num, y0: Num, xt: Num, yt: Num,
    v_max: Num, alpha0: Num, sigma_t: Num,
) -> Num:
    """MinDev: propel only when that brings the particle back towards the line r0 -> r_T.

    The paper's law (eq. v_MinDev) is written for r0 = (0, 0) and r_T = (l, 0). Here it is
    evaluated in the *path frame* of each run, so a target in any direction works:

    * e_x = (r_T - r0) / |r_T - r0| and e_y = e_x rotated by +90 degrees (image axes);
    * x = (r - r0) . e_x is the progress along the path, y = (r - r0) . e_y the signed deviation;
    * a = -sgn(y) e_y, the perpendicular from the particle back to the line;
    * b = r_T - r + sgn(y) (sigma_T / 2) e_y, the shortest connection to the near target edge;
    * beta1 = angle(a, b), beta2 = angle(a, p), beta3 = angle(b, p).

    Then v = v_max if beta2 < beta1 and beta3 < beta1; else the OnOff law when the particle is
    directly beside the target (l - sigma_T/2 < x < l + sigma_T/2); else 0. The cases are tried in
    that order, as in the paper. Note that the paper's test "beta2 < beta1 and beta3 < beta1" is the
    cone between a and b only while beta1 <= 120 degrees; for a wider cone (a particle very close to
    the line near or beyond the target) it also admits some directions outside it. We keep the
    paper's test exactly.

    On the line itself (y == 0, for example at the start, where r = r0) sgn(y) = 0 and a is
    undefined; the paper is silent. navctl's rule: on the line, propel at v_max only if p points
    into the target circle, i.e. within the cone spanned by the two edge vectors b+ and b- (the
    limits of b from either side). That is the intersection of the two one-sided MinDev cones, so
    it never propels away from the line and keeps the law mirror-symmetric. A start with p
    pointing at the target therefore propels, as in the paper's runs.
    """
    lx, ly = xt - x0, yt - y0
    length = np.hypot(lx, ly)
    ex, ey = lx / length, ly / length  # e_x, along the path
    nx, ny = -ey, ex  # e_y, e_x turned by +90 degrees
    x_path = (x - x0) * ex + (y - y0) * ey
    y_path = (x - x0) * nx + (y - y0) * ny
    half = 0.5 * sigma_t
    dx, dy = xt - x, yt - y  # r_T - r
    side = np.sign(y_path)
    ax, ay = -side * nx, -side * ny  # a: back to the line
    bx, by = dx + side * half * nx, dy + side * half * ny  # b: to the near target edge
    beta1 = angle(ax, ay, bx, by)
    p_known = nonzero(px, py)
    in_cone = (
        (side != 0.0) & p_known & nonzero(bx, by)
        & (angle(ax, ay, px, py) < beta1) & (angle(bx, by, px, py) < beta1)
    )
    # On the line (y_path == 0): propel only into the cone the target circle subtends.
    edge = angle(dx, dy, dx + half * nx, dy + half * ny)
    on_line = (y_path == 0.0) & p_known & nonzero(dx, dy) & (angle(dx, dy, px, py) < edge)
    fast = in_cone | on_line
    beside = (x_path > length - half) & (x_path < length + half)
    v_onoff = onoff_law(x, y, px, py, x0, y0, xt, yt, v_max, alpha0, sigma_t)
    return v_max * fast + (1.0 - fast) * beside * v_onoff


def always_on_law(
    x: Num, y: Num, px: Num, py: Num, x0: Num, y0: Num, xt: Num, yt: Num,
    v_max: Num, alpha0: Num, sigma_t: Num,
) -> Num:
    """Permanent illumination: v = v_max."""
    return v_max + 0.0 * v_max


def off_law(
    x: Num, y: Num, px: Num, py: Num, x0: Num, y0: Num, xt: Num, yt: Num,
    v_max: Num, alpha0: Num, sigma_t: Num,
) -> Num:
    """No illumination: v = 0."""
    return 0.0 * v_max
