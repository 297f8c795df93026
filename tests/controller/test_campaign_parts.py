"""The campaign's pure parts: where a leg goes, and the record a resume reads."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navctl.controller.campaign.record import (
    Leg,
    LegLog,
    figures,
    read_legs,
    z_score,
)
from navctl.controller.live.many.targets import next_target, segment_distance_um

FIELD = (390.0, 310.0)


def test_the_leg_goes_where_p_points_when_that_fits():
    target = next_target(np.array([100.0, 150.0]), np.array([0.0, 1.0]), 30.0, FIELD, 5, 8)
    assert target == pytest.approx([100.0, 180.0])


def test_near_the_edge_the_nearest_direction_that_fits_is_taken():
    r0 = np.array([370.0, 150.0])  # 20 µm from the right edge, pointing at it
    target = next_target(r0, np.array([1.0, 0.0]), 30.0, FIELD, 5, 8)
    assert target is not None and target[0] <= FIELD[0] - 5
    angle = math.degrees(math.atan2(target[1] - r0[1], target[0] - r0[0]))
    assert 45 < abs(angle) < 90  # turned as little as the field needs (acos(15/30) = 60°)
    # with the turn bounded, no leg fits until p turns: the particle waits
    assert next_target(r0, np.array([1.0, 0.0]), 30.0, FIELD, 5, 8, max_turn_deg=15) is None
    turned = next_target(r0, np.array([0.0, 1.0]), 30.0, FIELD, 5, 8, max_turn_deg=15)
    assert turned is not None and abs(turned[0] - r0[0]) < 1e-9  # straight along p


def test_a_leg_is_not_laid_through_a_neighbours_leg_or_body():
    r0, p = np.array([100.0, 150.0]), np.array([1.0, 0.0])
    other = (np.array([115.0, 120.0]), np.array([115.0, 180.0]))  # crosses the straight leg
    target = next_target(r0, p, 30.0, FIELD, 5, 8, legs=[other])
    assert target is not None
    assert segment_distance_um((r0, target), other) >= 8
    blocked = next_target(r0, p, 30.0, FIELD, 5, 8, others_um=[np.array([110.0, 150.0])])
    assert blocked is not None and not np.allclose(blocked, [130.0, 150.0])


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 390), st.floats(0, 310), st.floats(-math.pi, math.pi),
       st.floats(5, 200))
def test_a_target_is_always_inside_the_field_or_none(x, y, phi, distance):
    target = next_target(np.array([x, y]), np.array([math.cos(phi), math.sin(phi)]),
                         distance, FIELD, 5.0, 8.0)
    if target is not None:
        assert 5.0 - 1e-9 <= target[0] <= FIELD[0] - 5.0 + 1e-9
        assert 5.0 - 1e-9 <= target[1] <= FIELD[1] - 5.0 + 1e-9
        assert math.hypot(target[0] - x, target[1] - y) == pytest.approx(distance)


def reference_segment_distance(a, b) -> float:
    """Two segments' least distance, one pair at a time (targets.py's first version)."""
    def point_segment(p, a, b):
        ab = b - a
        length2 = float(ab @ ab)
        t = 0.0 if length2 == 0.0 else min(1.0, max(0.0, float((p - a) @ ab) / length2))
        return float(np.hypot(*(p - (a + t * ab))))

    def side(a, b, c):
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    (p1, p2), (q1, q2) = a, b
    if side(q1, q2, p1) * side(q1, q2, p2) < 0 and side(p1, p2, q1) * side(p1, p2, q2) < 0:
        return 0.0
    return min(point_segment(p1, q1, q2), point_segment(p2, q1, q2),
               point_segment(q1, p1, p2), point_segment(q2, p1, p2))


def reference_next_target(r0, p, distance, field, margin, clearance, legs=(), others=(),
                          max_turn_deg=180.0):
    """The rule of targets.py, one direction and one leg at a time (its first version)."""
    preferred = math.atan2(p[1], p[0]) if np.any(p) else 0.0
    steps = int(min(max_turn_deg, 180.0) / 5.0)
    for k in range(2 * steps + 1):
        offset = 0.0 if k == 0 else math.radians(5.0) * ((k + 1) // 2) * (1 if k % 2 else -1)
        theta = preferred + offset
        target = r0 + distance * np.array([math.cos(theta), math.sin(theta)])
        if not (margin <= target[0] <= field[0] - margin
                and margin <= target[1] <= field[1] - margin):
            continue
        if any(reference_segment_distance((r0, target), other) < clearance for other in legs):
            continue
        if any(reference_segment_distance((q, q), (r0, target)) < clearance for q in others):
            continue
        return target
    return None


POINT = st.tuples(st.floats(0, 390), st.floats(0, 310)).map(np.array)


@settings(max_examples=300, deadline=None)
@given(POINT, POINT, POINT, POINT)
def test_the_segment_distance_is_the_one_pair_at_a_time_one(p1, p2, q1, q2):
    assert segment_distance_um((p1, p2), (q1, q2)) == pytest.approx(
        reference_segment_distance((p1, p2), (q1, q2)), abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(POINT, st.floats(-math.pi, math.pi), st.floats(5, 120),
       st.lists(st.tuples(POINT, POINT), max_size=12), st.lists(POINT, max_size=12),
       st.sampled_from([180.0, 60.0, 15.0]))
def test_every_direction_at_once_takes_the_target_one_at_a_time_would(
        r0, phi, distance, legs, others, turn):
    p = np.array([math.cos(phi), math.sin(phi)])
    got = next_target(r0, p, distance, FIELD, 20.0, 8.4, legs, others, turn)
    want = reference_next_target(r0, p, distance, FIELD, 20.0, 8.4, legs, others, turn)
    assert (got is None) == (want is None)
    if got is not None:
        np.testing.assert_allclose(got, want, atol=1e-9)


def leg(session: int, number: int, outcome: str = "reached", t: float = 100.0) -> Leg:
    return Leg(session, number, number % 3, outcome, 0.0, t, (1.0, 2.0), (31.0, 2.0),
               t if outcome == "reached" else None, 1.5, 20.0, 35.0)


def test_the_leg_log_keeps_every_leg_once_and_skips_a_torn_line(tmp_path):
    log = LegLog(tmp_path)
    for k in range(3):
        log.append(leg(0, k))
    log.append(leg(0, 1))  # written twice (it must never be): counted once
    log.close()
    with open(tmp_path / "legs.jsonl", "a") as fh:
        fh.write('{"session": 0, "leg": 3, "parti')  # SIGKILL mid-line
    bad: list[int] = []
    legs = read_legs(tmp_path, bad)
    assert [x.key for x in legs] == [(0, 0), (0, 1), (0, 2)] and bad == [5]
    # a resumed session appends after the torn line, and its legs are read
    log = LegLog(tmp_path)
    log.append(leg(1, 0, "timeout"))
    log.close()
    legs = read_legs(tmp_path, bad)
    assert [x.key for x in legs][-1] == (1, 0)


def test_the_figures_are_a_simulate_row_over_the_legs_that_arrived():
    legs = [leg(0, 0, t=100), leg(0, 1, t=200), leg(0, 2, "timeout", t=900), leg(0, 3, "lost")]
    row = figures(legs)
    assert row["runs"] == 4 and row["arrived_fraction"] == 0.5
    assert row["T_s"]["mean"] == 150 and row["T_s"]["std"] == pytest.approx(70.7107, 1e-4)
    assert json.loads(json.dumps(row)) == row
    assert figures([])["T_s"] == {"mean": None, "std": None}


def test_z_is_the_difference_in_standard_errors():
    assert z_score({"mean": 110, "std": 30}, 9, {"mean": 100, "std": 40}, 16) == \
        pytest.approx(10 / math.hypot(10, 10))
    assert z_score({"mean": 1, "std": None}, 1, {"mean": 1, "std": 1}, 10) is None


@pytest.mark.parametrize("change, why", [
    ({"T_s": "1e9"}, "a number as a string"),
    ({"session": True}, "a boolean as a session"),
    ({"leg": -1}, "a negative leg"),
    ({"T_s": None}, "reached without a T"),
    ({"outcome": "lost"}, "lost with a T"),
    ({"r0_um": ["1", 2]}, "a string in a position"),
    ({"D_um": float("inf")}, "an infinite D"),
])
def test_a_line_that_is_not_quite_a_leg_is_skipped_not_counted(tmp_path, change, why):
    good = json.loads(json.dumps({k: v for k, v in leg(0, 0).__dict__.items()}))
    (tmp_path / "legs.jsonl").write_text(json.dumps(good) + "\n"
                                         + json.dumps(good | {"leg": 1} | change) + "\n")
    bad: list[int] = []
    assert [x.key for x in read_legs(tmp_path, bad)] == [(0, 0)], why
    assert bad == [2]


def test_a_new_sessions_number_is_above_every_one_on_disk_and_in_the_log(tmp_path):
    from navctl.controller.campaign.record import next_session

    assert next_session(tmp_path, []) == 0
    (tmp_path / "session-000").mkdir()
    (tmp_path / "session-001").write_text("a file, not a run")  # damaged: still taken
    assert next_session(tmp_path, []) == 2
    # a deleted session's legs keep their number taken
    assert next_session(tmp_path, [leg(4, 0)]) == 5
    (tmp_path / "session-006-2").mkdir()  # a folder made beside a taken name
    assert next_session(tmp_path, [leg(4, 0)]) == 7


def test_one_process_at_a_time_runs_a_campaign(tmp_path):
    from navctl.controller.campaign.record import CampaignLock
    from navctl.hardware.errors import ConfigError

    busy = pytest.raises(ConfigError, match=r"being run by navctl pid \d+")
    with CampaignLock(tmp_path), busy, CampaignLock(tmp_path):
        pass
    with CampaignLock(tmp_path):  # released: a resume may run
        pass
