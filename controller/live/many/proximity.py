"""The proximity rule: two steered particles close together are never both driven towards
each other.

A swimmer cannot be turned, only stopped; two that swim into each other collide, push each
other off their paths, and for a while are one blob the camera cannot split well. So, each
tick, for every pair of driven particles (speed > 0) whose centres are closer than
``min_separation_um`` and which both head towards the other (p_i . (r_j - r_i) > 0 and
p_j . (r_i - r_j) > 0), the one with the higher id is blanked (speed 0) for that tick. The
lower id keeps going: one of the two always moves on, so the rule cannot hold both still
for ever, and the choice is the same every tick (no flicker between the two). Pairs are
taken in order of id, and a particle already blanked drives no one else into the rule.

Pure: positions in µm, p unit-free, speeds in µm/s, arrays indexed alike.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray


def blank_converging(ids: Sequence[int], r_um: ArrayLike, p: ArrayLike,
                     speeds_um_s: ArrayLike, min_separation_um: float
                     ) -> tuple[NDArray[np.float64], list[int]]:
    """The speeds after the rule (a copy) and the ids it blanked.

    Examples
    --------
    >>> speeds, blanked = blank_converging([0, 1], [[0, 0], [5, 0]], [[1, 0], [-1, 0]],
    ...                                    [0.2, 0.2], 10.0)
    >>> speeds.tolist(), blanked
    ([0.2, 0.0], [1])
    """
    r = np.asarray(r_um, dtype=np.float64).reshape(-1, 2)
    heading = np.asarray(p, dtype=np.float64).reshape(-1, 2)
    out = np.array(speeds_um_s, dtype=np.float64)
    order = sorted(range(len(ids)), key=lambda i: ids[i])
    blanked: list[int] = []
    for a_pos, a in enumerate(order):
        if out[a] <= 0:
            continue
        for b in order[a_pos + 1:]:
            if out[b] <= 0:
                continue
            gap = r[b] - r[a]
            if float(np.hypot(*gap)) >= min_separation_um:
                continue
            if float(heading[a] @ gap) > 0 and float(heading[b] @ -gap) > 0:
                out[b] = 0.0
                blanked.append(int(ids[b]))
    return out, blanked
