"""The policy report's verdicts (controller/studies/policy_report.py) on made-up figures: what
dominates what, and how far a cem table is from the dp front at its D."""

from __future__ import annotations

import math

import pytest

from navctl.controller.output import run_parsed
from navctl.controller.studies.policy_report import (
    NOT_SHIPPED,
    Point,
    bellman_agrees,
    dominates,
    dp_front_distances,
    dp_gap,
    goals,
    main,
    stopped_sentence,
)


def point(label: str, t_s: float, d_um: float, kind: str = "policy", se: float = 0.01) -> Point:
    """A strategy with mean T and D and standard errors of ``se`` times the mean (400 runs)."""
    sd = 20 * se  # SE = SD / sqrt(400)
    return Point(label, kind, {"runs": 400, "arrived_fraction": 1.0,
                               "T_s": {"mean": t_s, "std": sd * t_s},
                               "D_um": {"mean": d_um, "std": sd * d_um}})


DP = [point("dpfront-30um-l0.01", 720.0, 3.8), point("dpfront-30um-l0.1", 860.0, 2.7)]


def test_a_table_is_dominated_only_when_as_good_in_both_and_2_se_better_in_one():
    a, b = point("a", 700.0, 3.0), point("b", 760.0, 3.0)
    assert dominates(a, b) == pytest.approx(60 / math.hypot(7.0, 7.6))
    assert dominates(b, a) is None  # slower
    assert dominates(a, point("c", 705.0, 3.0)) is None  # within 2 SE
    assert dominates(a, point("d", 800.0, 2.9)) is None  # worse in D


def test_the_gap_to_the_dp_front_is_read_at_equal_d_between_its_points():
    middle = point("front-30um-w100", 800.0, 3.25)  # the dp front gives 790 s at D = 3.25
    assert dp_gap(middle, [middle]) is None  # without the dp front among the points
    assert dp_gap(middle, [middle, *DP]) == pytest.approx(800 / 790 - 1)
    assert dp_gap(point("front-30um-w40", 700.0, 3.9), DP) is None  # beyond its range of D
    assert dp_gap(middle, [middle, DP[0]]) is None  # one dp point is no front


@pytest.mark.parametrize(("t_s", "met"), [(795.0, True), (805.0, False)])
def test_the_goal_of_the_cem_tables_against_the_dp_front(t_s, met):
    paper = [point("onoff 63°", 723.0, 4.7, "sweep"), point("onoff 32°", 1200.0, 3.0, "sweep"),
             point("mindev", 2000.0, 2.6, "paper")]
    cem = point("front-30um-w100", t_s, 3.25)
    verdict = next(g for g in goals(30.0, [*DP, cem, *paper])
                   if g["goal"].startswith("every cem table"))
    assert verdict["met"] is met and verdict["policy"] == "front-30um-w100"
    assert f"{100 * (t_s / 790 - 1):+.1f} %" in verdict["by"]


def test_without_a_cem_table_in_the_dp_fronts_range_the_goal_says_which_were_dropped():
    paper = [point("onoff 63°", 723.0, 4.7, "sweep"), point("onoff 32°", 1200.0, 3.0, "sweep"),
             point("mindev", 2000.0, 2.6, "paper")]
    outside = point("front-30um-w2000", 1500.0, 2.2)  # below the dp front's range of D
    verdict = next(g for g in goals(30.0, [*DP, outside, *paper])
                   if g["goal"].startswith("every cem table"))
    assert verdict["met"] and verdict["policy"] is None
    dropped = [n for n in NOT_SHIPPED if n.startswith("front-30um-")]
    assert "2.70-3.80 µm" in verdict["by"] and dropped
    assert all(n in verdict["by"] for n in dropped)
    assert not any(g["goal"].startswith("every cem table") for g in goals(30.0, [outside,
                                                                               *paper]))


def test_dp_front_solves_the_distances_asked_and_refuses_one_without_weights(tmp_path, capsys):
    from navctl.controller.studies.dp import front

    weighted = [d for d, setup in front.SETUPS.items() if setup.lambdas]
    assert dp_front_distances([]) == weighted and 30.0 in weighted
    assert dp_front_distances([30.0]) == [30.0]
    assert run_parsed(lambda: main(["--out", str(tmp_path), "--dp-front", "55"])) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--dp-front 55" in err and "30" in err, err
    assert not any(tmp_path.iterdir())  # nothing solved, nothing written


def test_points_stopped_at_their_budget_are_reported_with_the_bound_they_reached():
    row = {"name": "dpfront-100um-l0.003", "bellman_value_s": 2401.2, "sweeps": 450,
           "converged": False, "start_error_bound_s": 31.4}
    assert stopped_sentence([{**row, "converged": True}]) == ""
    sentence = stopped_sentence([row, {**row, "name": "dpfront-100um-l0.012",
                                       "converged": True}])
    assert sentence.startswith(" 1 of its points stopped at their budget of sweeps (450)")
    assert "dpfront-100um-l0.003 J = 2401 s within 31 s" in sentence
    assert "l0.012" not in sentence


def test_a_dp_table_whose_bellman_value_disagrees_with_its_runs_is_not_the_dp_front():
    def checked(p: Point, measured_s: float, bellman_s: float, bound_s: float) -> Point:
        # J's SD 400 s over 400 runs: an SE of 20 s
        p.row |= {"J_s": {"mean": measured_s, "std": 400.0}, "J_bellman_s": bellman_s,
                  "J_bound_s": bound_s}
        return p

    good = checked(point("dpfront-30um-l0.01", 720.0, 3.8), 870.0, 850.0, 0.5)
    assert bellman_agrees(good)  # 20 s apart: within 0.5 s + 1 % + 3 SE
    bad = checked(point("dpfront-30um-l0.1", 860.0, 2.7), 1000.0, 900.0, 21.0)
    assert not bellman_agrees(bad)  # 100 s apart: over 21 s + 9 s + 3 SE
    middle = point("front-30um-w100", 800.0, 3.25)
    assert dp_gap(middle, [middle, good, bad]) is None  # one dp point left: no front
    assert bellman_agrees(checked(point("dpfront-30um-l0.1", 860.0, 2.7), 1000.0, 900.0, 32.0))
