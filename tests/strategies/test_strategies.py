"""Properties of every navigation strategy (hypothesis) and agreement with the paper's formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from navctl.strategies import STRATEGIES, StrategyParams, get_strategy
from navctl.strategies.laws import angle
from tests.reference_model import v_mindev as paper_mindev
from tests.reference_model import v_onoff as paper_onoff

NAMES = list(STRATEGIES)
coord = st.floats(-150, 150, allow_nan=False)
unit = st.floats(-1, 1, allow_nan=False)
alpha0s = st.floats(0.01, math.pi)
# Dyadic coordinates: sums, differences and swaps of them are exact in floating point.
dyadic = st.integers(-1600, 1600).map(lambda k: k / 16)


def speed(name: str, r, p, r0, r_t, alpha0: float = math.radians(63)) -> float:
    return float(get_strategy(name)(r, p, r0, r_t, StrategyParams(alpha0_rad=alpha0)))


@given(st.sampled_from(NAMES), coord, coord, unit, unit, coord, coord, coord, coord, alpha0s)
def test_speed_is_between_zero_and_v_max(name, x, y, px, py, x0, y0, xt, yt, alpha0):
    assume((xt, yt) != (x0, y0))
    v = speed(name, [x, y], [px, py], [x0, y0], [xt, yt], alpha0)
    assert 0.0 <= v <= 0.2


@given(st.sampled_from(["onoff", "linscl"]), coord, coord, unit, unit, coord, coord,
       alpha0s, st.floats(0, 2 * math.pi), coord, coord)
def test_onoff_and_linscl_do_not_change_when_the_scene_rotates(
    name, x, y, px, py, xt, yt, alpha0, theta, cx, cy
):
    assume(math.hypot(xt - x, yt - y) > 1e-3 and math.hypot(px, py) > 1e-3)
    assume(math.hypot(xt, yt) > 1e-3)  # r0 = (0, 0) must differ from r_T
    alpha = float(angle(px, py, xt - x, yt - y))
    assume(abs(alpha - alpha0) > 1e-9)  # rounding may flip a decision exactly on the boundary
    c, s = math.cos(theta), math.sin(theta)

    def rot(vx: float, vy: float, about: bool = True) -> list[float]:
        ox, oy = (cx, cy) if about else (0.0, 0.0)
        dx, dy = vx - ox, vy - oy
        return [ox + c * dx - s * dy, oy + s * dx + c * dy]

    before = speed(name, [x, y], [px, py], [0, 0], [xt, yt], alpha0)
    after = speed(name, rot(x, y), rot(px, py, about=False), rot(0, 0), rot(xt, yt), alpha0)
    assert after == pytest.approx(before, abs=1e-9)


@given(dyadic, dyadic, unit, unit, dyadic, dyadic, st.integers(0, 7), st.integers(1, 1600),
       alpha0s)
def test_mindev_is_mirror_symmetric_about_the_path(x, y, px, py, x0, y0, octant, length, alpha0):
    """Reflect r and p about the line r0 -> r_T: the speed is the same.

    The line points along a multiple of 45 degrees, so the reflection is exact in floating point
    (components swap and change sign) and no rounding can move a point across a boundary.
    """
    ex, ey = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)][octant]
    xt, yt = x0 + ex * length / 16, y0 + ey * length / 16

    def mirror(dx: float, dy: float) -> tuple[float, float]:
        if ex == 0:
            return -dx, dy
        if ey == 0:
            return dx, -dy
        return (dy, dx) if ex == ey else (-dy, -dx)

    mx, my = mirror(x - x0, y - y0)
    mpx, mpy = mirror(px, py)
    before = speed("mindev", [x, y], [px, py], [x0, y0], [xt, yt], alpha0)
    after = speed("mindev", [x0 + mx, y0 + my], [mpx, mpy], [x0, y0], [xt, yt], alpha0)
    assert after == before


@given(st.sampled_from(["onoff", "linscl", "mindev", "always-on"]), coord, coord, coord, coord,
       coord, coord, st.floats(1e-3, 10), alpha0s)
def test_full_speed_when_p_points_straight_at_the_target(name, x, y, x0, y0, xt, yt, scale,
                                                         alpha0):
    assume(math.hypot(xt - x0, yt - y0) > 1e-3 and math.hypot(xt - x, yt - y) > 1e-3)
    p = [(xt - x) / math.hypot(xt - x, yt - y), (yt - y) / math.hypot(xt - x, yt - y)]
    v = speed(name, [x, y], p, [x0, y0], [xt, yt], alpha0)
    assert v == pytest.approx(0.2, rel=1e-9)


def test_off_never_propels():
    r = np.random.default_rng(1).uniform(-50, 50, (100, 2))
    assert np.all(get_strategy("off")(r, [1, 0], [0, 0], [30, 0], StrategyParams()) == 0.0)


@settings(max_examples=300)
@given(coord, coord, unit, unit, st.floats(5, 150), alpha0s)
def test_onoff_is_the_papers_law(x, y, px, py, length, alpha0):
    assume(math.hypot(px, py) > 1e-6 and math.hypot(length - x, y) > 1e-6)
    alpha = float(angle(px, py, length - x, -y))
    assume(abs(alpha - alpha0) > 1e-7)
    assert speed("onoff", [x, y], [px, py], [0, 0], [length, 0], alpha0) == paper_onoff(
        x, y, px, py, length, alpha0, 0.2)


@settings(max_examples=500)
@given(coord, coord.filter(lambda v: abs(v) > 1e-6), unit, unit, st.floats(5, 150), alpha0s)
def test_mindev_is_the_papers_equation(x, y, px, py, length, alpha0):
    """Off the line, navctl's MinDev equals eq. v_MinDev evaluated literally (arccos and all)."""
    assume(math.hypot(px, py) > 1e-6)
    s = math.copysign(1.0, y)
    b = (length - x, -y + s * 2.1)
    assume(math.hypot(*b) > 1e-6)
    beta1 = float(angle(0.0, -s, *b))
    margins = [abs(float(angle(0.0, -s, px, py)) - beta1), abs(float(angle(*b, px, py)) - beta1),
               abs(x - (length - 2.1)), abs(x - (length + 2.1)),
               abs(float(angle(px, py, length - x, -y)) - alpha0)]
    assume(min(margins) > 1e-7)  # arccos and atan2 may round differently on a boundary
    assert speed("mindev", [x, y], [px, py], [0, 0], [length, 0], alpha0) == paper_mindev(
        x, y, px, py, length, alpha0, 0.2)


def test_mindev_on_the_line_propels_only_into_the_target_circle():
    half_angle = math.atan2(2.1, 30.0)
    for theta, expected in [(0.0, 0.2), (0.9 * half_angle, 0.2), (1.1 * half_angle, 0.0),
                            (-1.1 * half_angle, 0.0), (math.pi / 2, 0.0)]:
        p = [math.cos(theta), math.sin(theta)]
        assert speed("mindev", [0, 0], p, [0, 0], [30, 0]) == expected, theta


def test_mindev_cases_at_a_glance():
    params = [[0, 0], [30, 0]]
    # Above the line (y < 0 in image axes is "up"; either side is fine): heading back, propel.
    assert speed("mindev", [10, 3], [0.3, -1], *params) == 0.2
    # Heading away from the line: stop, even though the target is ahead.
    assert speed("mindev", [10, 3], [1, 0.05], *params) == 0.0
    # Directly beside the target, far off the line: the OnOff case decides.
    assert speed("mindev", [30.5, 20], [0.1, -1], *params) == 0.2
    assert speed("mindev", [30.5, 20], [1, 0], *params) == 0.0


def test_unknown_direction_gives_zero_speed():
    for name in ("onoff", "linscl", "mindev"):
        assert speed(name, [5, 1], [0, 0], [0, 0], [30, 0]) == 0.0
        assert speed(name, [30, 0], [1, 0], [0, 0], [30, 0]) == 0.0  # sitting on the target


def test_vectorised_call_equals_one_call_per_particle(rng):
    n = 500
    r = rng.uniform(-40, 60, (n, 2))
    p = rng.uniform(-1, 1, (n, 2))
    alpha0 = rng.uniform(0.1, math.pi, n)
    for name, strategy in STRATEGIES.items():
        together = strategy(r, p, [0, 0], [30, 0], StrategyParams(alpha0_rad=alpha0))
        one_by_one = [float(strategy(r[i], p[i], [0, 0], [30, 0],
                                     StrategyParams(alpha0_rad=alpha0[i]))) for i in range(n)]
        assert together.shape == (n,)
        # the same numpy code, but a long array and a 0-d one may take different SIMD paths
        # of arctan2 (last-bit differences); see tests/controller/test_ensemble.py
        np.testing.assert_allclose(together, one_by_one, rtol=0, atol=1e-12, err_msg=name)


def test_linscl_scales_linearly():
    alpha0 = math.radians(60)
    for deg, expected in [(0, 0.2), (30, 0.1), (45, 0.05), (60, 0.0), (90, 0.0)]:
        p = [math.cos(math.radians(deg)), math.sin(math.radians(deg))]
        assert speed("linscl", [0, 0], p, [0, 0], [30, 0], alpha0) == pytest.approx(expected)


def test_get_strategy_names_the_choices():
    with pytest.raises(ValueError, match="onoff, linscl, mindev, always-on, off"):
        get_strategy("minidev")


def test_bad_shapes_and_degenerate_paths_are_refused():
    with pytest.raises(ValueError, match="shape"):
        get_strategy("onoff")([1, 2, 3], [1, 0], [0, 0], [30, 0], StrategyParams())
    with pytest.raises(ValueError, match="differ"):
        get_strategy("mindev")([1, 2], [1, 0], [3, 3], [3, 3], StrategyParams())
