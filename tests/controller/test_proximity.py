"""The proximity rule (controller/live/many/proximity.py): two close steered particles are never
both driven towards each other; the higher id is blanked, the lower goes on."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from navctl.controller.live.many.proximity import blank_converging


def test_head_on_blanks_the_higher_id_only():
    speeds, blanked = blank_converging([7, 3], [[0, 0], [5, 0]], [[1, 0], [-1, 0]],
                                       [0.2, 0.2], 10.0)
    assert speeds.tolist() == [0.0, 0.2] and blanked == [7]


def test_apart_parallel_or_far_are_left_alone():
    # far apart
    assert blank_converging([0, 1], [[0, 0], [50, 0]], [[1, 0], [-1, 0]], [0.2, 0.2],
                            10.0)[1] == []
    # close, but one swims away from the other
    assert blank_converging([0, 1], [[0, 0], [5, 0]], [[1, 0], [1, 0]], [0.2, 0.2],
                            10.0)[1] == []
    # close, converging, but one is already blanked (it drives no one into the rule)
    assert blank_converging([0, 1], [[0, 0], [5, 0]], [[1, 0], [-1, 0]], [0.0, 0.2],
                            10.0)[1] == []


coords = st.floats(-50, 50, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(coords, coords, st.floats(-np.pi, np.pi),
                          st.sampled_from([0.0, 0.2])), min_size=1, max_size=8))
def test_after_the_rule_no_two_close_driven_particles_head_at_each_other(rows):
    r = np.array([(x, y) for x, y, _, _ in rows])
    p = np.array([(np.cos(a), np.sin(a)) for _, _, a, _ in rows])
    v = np.array([s for *_, s in rows])
    ids = list(range(len(rows)))[::-1]
    out, blanked = blank_converging(ids, r, p, v, 10.0)
    assert set(blanked) == {ids[i] for i in range(len(rows)) if v[i] > 0 and out[i] == 0}
    driven = [i for i in range(len(rows)) if out[i] > 0]
    for a in driven:
        for b in driven:
            gap = r[b] - r[a]
            if a < b and np.hypot(*gap) < 10.0:
                assert not (p[a] @ gap > 0 and p[b] @ -gap > 0)
    # the lowest driven id of any converging pair keeps going: at least one moves on
    if v.any():
        assert out.any()
