"""Where a particle's next leg goes: a target at distance l in the direction it points, or the
nearest direction that keeps the leg inside the field and clear of the other particles' legs.

Geometry (image µm: x = column, y = row, down). A leg is the segment from the particle's
position r0 to its target r_T = r0 + l (cos theta, sin theta). The preferred direction is the
particle's p (the paper's runs start with p towards the target). Directions are tried in order
of their angle from p (0, +step, -step, +2 step, ...; 5° steps up to 180°), and the first is
taken whose leg

* keeps its whole target circle at least ``margin_um`` inside the field (the segment then is
  inside too: the field is convex), and
* passes no closer than ``clearance_um`` to any other leg in progress (segment to segment) and
  to any other particle (a point) — the particles' bodies and their paths stay apart, so a
  leg is not steered through a neighbour.

None when no direction fits: the particle waits (blanked) and is asked again next tick.
Pure functions, no state: the campaign and its tests call them alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Point = NDArray[np.float64]
Segment = tuple[Point, Point]

#: The step between the directions tried (deg).
STEP_DEG = 5.0


def segment_distance_um(a: Segment, b: Segment) -> float:
    """The least distance between two segments (µm); 0 when they cross."""
    (p1, p2), (q1, q2) = (tuple(np.asarray(v, dtype=float) for v in seg) for seg in (a, b))
    return float(_segments_apart(p1, p2[None], q1[None], q2[None])[0, 0])


def next_target(r0_um: Point, p: Point, distance_um: float, field_um: tuple[float, float],
                margin_um: float, clearance_um: float, legs: Sequence[Segment] = (),
                others_um: Sequence[Point] = (), max_turn_deg: float = 180.0) -> Point | None:
    """The target of the particle at ``r0_um`` pointing along ``p`` (see the module
    docstring); ``legs`` are the other particles' legs in progress, ``others_um`` the other
    particles' positions. ``margin_um``: the least distance from the target's centre to the
    field's edge; ``clearance_um``: the least distance of the new leg from the others;
    ``max_turn_deg``: the largest angle from p tried (beyond it: None, the particle waits for
    its p to turn where a leg fits, so that every leg starts pointing at its target).

    Every direction is tried at once (numpy, over directions x legs): a particle that finds
    none asks again every tick, and 20 of them must cost the tick little."""
    width, height = field_um
    r0 = np.asarray(r0_um, dtype=float)
    preferred = math.atan2(float(p[1]), float(p[0])) if np.any(p) else 0.0
    steps = int(min(max_turn_deg, 180.0) / STEP_DEG)
    k = np.arange(2 * steps + 1)
    offsets = np.radians(STEP_DEG) * ((k + 1) // 2) * np.where(k % 2 == 1, 1.0, -1.0)
    theta = preferred + offsets  # 0, +step, -step, +2 step, ...
    targets = r0 + distance_um * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    fits = ((targets[:, 0] >= margin_um) & (targets[:, 0] <= width - margin_um)
            & (targets[:, 1] >= margin_um) & (targets[:, 1] <= height - margin_um))
    if legs and fits.any():
        q1 = np.array([np.asarray(a, float) for a, _ in legs])
        q2 = np.array([np.asarray(b, float) for _, b in legs])
        fits &= np.all(_segments_apart(r0, targets, q1, q2) >= clearance_um, axis=1)
    if len(others_um) and fits.any():
        points = np.array([np.asarray(q, float) for q in others_um])
        near = _point_segments(points[None, :, :], r0, targets[:, None, :])
        fits &= np.all(near >= clearance_um, axis=1)
    first = np.flatnonzero(fits)
    return targets[first[0]] if len(first) else None


def _point_segments(points: NDArray[np.float64], a: NDArray[np.float64],
                    b: NDArray[np.float64]) -> NDArray[np.float64]:
    """The distance of each point to the segment a-b, broadcast over the leading axes."""
    ab = b - a
    length2 = np.sum(ab * ab, axis=-1)
    t = np.clip(np.sum((points - a) * ab, axis=-1) / np.where(length2 > 0, length2, 1.0),
                0.0, 1.0)
    t = np.where(length2 > 0, t, 0.0)
    return np.asarray(np.hypot(*np.moveaxis(points - (a + t[..., None] * ab), -1, 0)))


def _segments_apart(r0: NDArray[np.float64], targets: NDArray[np.float64],
                    q1: NDArray[np.float64], q2: NDArray[np.float64]) -> NDArray[np.float64]:
    """(K, M): the least distance between each candidate leg r0 -> targets[k] and each leg
    q1[m] -> q2[m]; 0 where they cross."""
    t = targets[:, None, :]
    a, b = q1[None, :, :], q2[None, :, :]

    def side(o: NDArray[np.float64], e: NDArray[np.float64],
             c: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray((e[..., 0] - o[..., 0]) * (c[..., 1] - o[..., 1])
                          - (e[..., 1] - o[..., 1]) * (c[..., 0] - o[..., 0]))

    start = np.broadcast_to(r0, t.shape)
    crosses = ((side(a, b, start) * side(a, b, t) < 0)
               & (side(start, t, a) * side(start, t, b) < 0))
    apart = np.minimum.reduce([
        np.broadcast_to(_point_segments(r0[None, None, :], a, b), crosses.shape),
        _point_segments(t, a, b), _point_segments(a, start, t), _point_segments(b, start, t)])
    return np.where(crosses, 0.0, apart)
