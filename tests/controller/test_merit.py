"""Figures of merit on hand-made trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navctl.controller.merit import MeritAccumulator, from_trajectory


def test_straight_run_along_the_path():
    r = np.column_stack([np.linspace(0, 30, 61), np.zeros(61)])
    m = from_trajectory(r, [0, 0], [30, 0], 0.5, intensities_w_mm2=np.full(60, 0.68))
    assert m.time_s[0] == pytest.approx(30.0)
    assert m.deviation_um[0] == 0.0
    assert m.path_um[0] == pytest.approx(30.0)
    assert m.energy_j_mm2[0] == pytest.approx(60 * 0.68 * 0.5)
    assert m.steps[0] == 60


def test_deviation_is_the_rms_of_the_perpendicular_distance():
    # r_1..r_4 at y = 1, -1, 3, -3 (the start does not count): D = sqrt((1+1+9+9)/4) = sqrt(5)
    r = [[0, 0], [1, 1], [2, -1], [3, 3], [4, -3]]
    m = from_trajectory(r, [0, 0], [30, 0], 1.0)
    assert m.deviation_um[0] == pytest.approx(math.sqrt(5))
    assert np.isnan(m.energy_j_mm2[0])  # intensities unknown


def test_path_length_of_a_zigzag():
    r = [[0, 0], [3, 4], [6, 0], [6, 2]]
    assert from_trajectory(r, [0, 0], [30, 0], 1.0).path_um[0] == pytest.approx(5 + 5 + 2)


def test_energy_uses_the_commanded_intensity():
    r = np.zeros((5, 2))
    intensity = [0.68, 0.0, 0.5, 0.0]
    m = from_trajectory(r, [0, 0], [30, 0], 0.5, intensities_w_mm2=intensity)
    assert m.energy_j_mm2[0] == pytest.approx((0.68 + 0.5) * 0.5)


def test_figures_do_not_depend_on_the_direction_of_the_path():
    rng = np.random.default_rng(3)
    r = np.cumsum(rng.normal(size=(50, 2)), axis=0)
    r[0] = 0
    theta = 1.1
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    a = from_trajectory(r, [0, 0], [30, 0], 0.5)
    b = from_trajectory(r @ rot.T + [5, 7], [5, 7], rot @ [30, 0] + [5, 7], 0.5)
    np.testing.assert_allclose(b.deviation_um, a.deviation_um)
    np.testing.assert_allclose(b.path_um, a.path_um)


def test_accumulator_is_vectorised_and_honours_the_active_mask():
    acc = MeritAccumulator([0, 0], [[30, 0], [0, 30]], 0.5, n=2)
    acc.add_step([[0, 0], [0, 0]], [[1, 2], [2, 1]], [0.68, 0.68])
    acc.add_step([[1, 2], [2, 1]], [[1, 4], [5, 5]], [0.0, 0.68], active=np.array([True, False]))
    m = acc.result()
    np.testing.assert_array_equal(m.steps, [2, 1])
    np.testing.assert_allclose(m.deviation_um, [math.sqrt((4 + 16) / 2), 2.0])
    np.testing.assert_allclose(m.path_um, [math.sqrt(5) + 2, math.sqrt(5)])
    np.testing.assert_allclose(m.energy_j_mm2, [0.34, 0.34])


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="shape"):
        from_trajectory(np.zeros((4, 3)), [0, 0], [30, 0], 0.5)
    with pytest.raises(ValueError, match="intensities"):
        from_trajectory(np.zeros((4, 2)), [0, 0], [30, 0], 0.5, intensities_w_mm2=[1, 2])
    with pytest.raises(ValueError, match="differ"):
        from_trajectory(np.zeros((4, 2)), [1, 1], [1, 1], 0.5)
    assert np.isnan(MeritAccumulator([0, 0], [30, 0], 0.5).result().deviation_um[0])
