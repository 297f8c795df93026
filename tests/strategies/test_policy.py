"""Policy tables: the lookup against hand-computed values, the file format's checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navctl.strategies import StrategyParams, get_strategy
from navctl.strategies.policy import FEATURES, Policy, PolicyTable

PARAMS = StrategyParams(v_max_um_s=0.2)
R0, RT = (0.0, 0.0), (30.0, 0.0)


def one_axis(feature: str, edges: list[float]) -> Policy:
    """A table whose value in bin i is (i + 1) / 10: the value tells the bin."""
    values = np.arange(1, len(edges)) / 10
    return Policy(f"policy:{feature}", PolicyTable("t", (feature,), (tuple(edges),), values))


def bin_of(policy: Policy, r, p, r0=R0, rt=RT) -> int:
    v = policy.speed_one(r, p, r0, rt, PARAMS)
    return round(v / PARAMS.v_max_um_s * 10) - 1


@pytest.mark.parametrize("r, expected", [
    ((25.0, 0.0), 2),    # distance 5: edges [0, 2, 5, 10] -> at the edge 5, the upper bin
    ((26.0, 0.0), 1),    # 4
    ((29.0, 0.0), 0),    # 1
    ((30.0, 3.0), 1),    # 3
    ((10.0, 0.0), 2),    # 20: beyond the last edge, the last bin
    ((20.0, 0.0), 2),    # 10: exactly the last edge, the last bin
])
def test_distance(r, expected):
    assert bin_of(one_axis("distance_um", [0, 2, 5, 10]), r, (1.0, 0.0)) == expected


@pytest.mark.parametrize("p, expected", [
    ((1.0, 0.0), 0),                                               # 0 degrees
    ((math.cos(math.radians(44.9)), math.sin(math.radians(44.9))), 0),
    ((1.0, 1.0), 1),                                               # 45: the edge, upper bin
    ((1.0, -1.0), 1),                                              # unsigned
    ((0.0, 1.0), 1),                                               # 90
    ((-1.0, 0.01), 2),                                             # ~179.4
    ((-1.0, 0.0), 2),                                              # 180: the last edge
])
def test_alpha(p, expected):
    assert bin_of(one_axis("alpha_deg", [0, 45, 135, 180]), (0.0, 0.0), p) == expected


@pytest.mark.parametrize("r, progress_bin, lateral_bin", [
    ((5.0, 2.0), 1, 2),     # progress 5 (edge: upper), lateral +2 (towards e_y = +y)
    ((-3.0, -2.0), 0, 0),   # progress below the first edge; lateral -2: the first bin
    ((40.0, 0.5), 2, 1),    # progress 40 beyond the last edge; lateral 0.5
])
def test_progress_and_lateral(r, progress_bin, lateral_bin):
    assert bin_of(one_axis("progress_um", [0, 5, 30, 35]), r, (1.0, 0.0)) == progress_bin
    assert bin_of(one_axis("lateral_um", [-1, 0, 1, 3]), r, (1.0, 0.0)) == lateral_bin


def test_path_frame_follows_any_direction():
    # target straight down (+y): e_x = (0, 1), e_y = (-1, 0)
    rt = (0.0, 30.0)
    lateral = one_axis("lateral_um", [-10, 0, 10])
    assert bin_of(lateral, (-2.0, 5.0), (0.0, 1.0), rt=rt) == 1  # x = -2 is +2 along e_y
    assert bin_of(lateral, (2.0, 5.0), (0.0, 1.0), rt=rt) == 0
    heading = one_axis("heading_deg", [-180, -90, 0, 90, 180])
    assert bin_of(heading, (0.0, 5.0), (-1.0, 0.0), rt=rt) == 3   # p = e_y: +90, the edge
    assert bin_of(heading, (0.0, 5.0), (1.0, -0.01), rt=rt) == 0  # about -90.6


@pytest.mark.parametrize("p, expected", [
    ((1.0, 0.0), 2),     # 0: the edge, upper bin
    ((1.0, 1.0), 2),     # +45 (towards +y = e_y)
    ((1.0, -1.0), 1),    # -45
    ((0.0, -1.0), 1),    # -90: the edge
    ((-1.0, -0.01), 0),  # about -179.4
    ((-1.0, 0.0), 3),    # 180 exactly (never -180): the last bin
])
def test_heading(p, expected):
    assert bin_of(one_axis("heading_deg", [-180, -90, 0, 90, 180]), (3.0, 1.0), p) == expected


def test_p_fraction():
    table = one_axis("p_fraction", [0, 0.5, 1])
    assert bin_of(table, (0.0, 0.0), (0.3, 0.0)) == 0
    assert bin_of(table, (0.0, 0.0), (0.0, 0.5)) == 1
    assert bin_of(table, (0.0, 0.0), (1.0, 0.0)) == 1


def test_no_speed_without_a_direction_or_at_the_target():
    table = one_axis("alpha_deg", [0, 90, 180])  # every bin > 0
    assert table.speed_one((1.0, 1.0), (0.0, 0.0), R0, RT, PARAMS) == 0.0
    assert table.speed_one(RT, (1.0, 0.0), R0, RT, PARAMS) == 0.0
    assert table.speed_one((1.0, 1.0), (0.0, 1e-9), R0, RT, PARAMS) > 0.0


def test_four_axes_index_in_row_major_order():
    rng = np.random.default_rng(3)
    edges = ((0.0, 10.0, 20.0, 40.0), (-2.0, 0.0, 2.0), (-180.0, 0.0, 180.0),
             (0.0, 30.0, 90.0, 180.0))
    values = rng.uniform(size=(3, 2, 2, 3))
    policy = Policy("policy:t", PolicyTable("t", ("distance_um", "lateral_um", "heading_deg",
                                                   "alpha_deg"), edges, values))
    # r = (15, -1): distance ~15.03 -> bin 1, lateral -1 -> bin 0; p at +100 degrees:
    # heading bin 1, alpha = angle(p, r_T - r) ~ 100 - 3.8 -> bin 2
    p = (math.cos(math.radians(100)), math.sin(math.radians(100)))
    v = policy.speed_one((15.0, -1.0), p, R0, RT, PARAMS)
    assert v == pytest.approx(0.2 * values[1, 0, 1, 2], rel=1e-12)


def test_arrays_give_what_one_particle_gets():
    rng = np.random.default_rng(5)
    table = PolicyTable("t", ("alpha_deg", "lateral_um"), ((0, 30, 60, 180), (-1, 0, 1)),
                        rng.uniform(size=(3, 2)))
    policy = Policy("policy:t", table)
    r = rng.normal(0, 3, size=(50, 2)) + np.array([15.0, 0.0])
    phi = rng.uniform(-math.pi, math.pi, 50)
    p = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    v = policy(r, p, R0, RT, PARAMS)
    assert v.shape == (50,)
    for i in range(50):
        assert v[i] == policy.speed_one(r[i], p[i], R0, RT, PARAMS)


def test_an_onoff_table_decides_as_onoff():
    onoff = get_strategy("onoff")
    table = Policy("policy:onoff63", PolicyTable("onoff63", ("alpha_deg",), ((0, 63, 180),),
                                                 np.array([1.0, 0.0])))
    rng = np.random.default_rng(9)
    for _ in range(2000):
        r, phi = rng.normal(0, 10, 2), rng.uniform(-math.pi, math.pi)
        p = (math.cos(phi), math.sin(phi))
        assert table.speed_one(r, p, R0, RT, PARAMS) == onoff.speed_one(r, p, R0, RT, PARAMS)


def good() -> dict:
    return {"format": "navctl-policy/1", "name": "x", "description": "",
            "axes": [{"feature": "alpha_deg", "edges": [0, 90, 180]},
                     {"feature": "p_fraction", "edges": [0, 1]}],
            "speed_fraction": [[1.0], [0.0]], "trained": {"seed": 1}}


def test_the_file_round_trips():
    table = PolicyTable.from_mapping(good())
    assert table.shape == (2, 1) and table.features == ("alpha_deg", "p_fraction")
    assert PolicyTable.from_mapping(table.to_mapping()).to_mapping() == table.to_mapping()


@pytest.mark.parametrize("change, named", [
    ({"format": "navctl-policy/2"}, "format"),
    ({"axes": []}, "1 to 4 axes"),
    ({"axes": [{"feature": "alpha_deg", "edges": [0, 1]}] * 5,
      "speed_fraction": np.ones((1,) * 5).tolist()}, "1 to 4 axes"),
    ({"axes": [{"feature": "speed", "edges": [0, 1]}], "speed_fraction": [1]}, "speed"),
    ({"axes": [{"feature": "alpha_deg", "edges": [0, 90, 90]}],
      "speed_fraction": [1, 1]}, "strictly increasing"),
    ({"axes": [{"feature": "alpha_deg", "edges": [0, "x"]}], "speed_fraction": [1]},
     "numbers"),
    ({"axes": [{"feature": "alpha_deg", "edges": [0, float("inf")]}], "speed_fraction": [1]},
     "finite"),
    ({"axes": [{"feature": "alpha_deg", "edges": [0]}], "speed_fraction": []}, "2 edges"),
    ({"speed_fraction": [1.0, 0.0, 1.0]}, "shape"),
    ({"speed_fraction": [[1.0], [1.5]]}, "[0, 1]"),
    ({"speed_fraction": [[1.0], [float("nan")]]}, "[0, 1]"),
    ({"speed_fraction": [[1.0], ["a"]]}, "numbers"),
    ({"axes": "alpha"}, "axes"),
])
def test_bad_tables_are_refused_naming_the_problem(change, named):
    with pytest.raises(ValueError) as info:
        PolicyTable.from_mapping(good() | change)
    assert named in str(info.value)
    assert "\n" not in str(info.value)


def test_every_feature_is_documented_in_the_module():
    import navctl.strategies.policy as module

    for feature in FEATURES:
        assert f"``{feature}``" in (module.__doc__ or "")
