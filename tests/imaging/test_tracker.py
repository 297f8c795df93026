"""Tracking a particle along a rendered trajectory, with company."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navctl.imaging import Status, Tracker
from navctl.sim_camera.render import CameraModel, ParticleView, Renderer


def test_tracker_follows_a_moving_particle_past_a_neighbour():
    renderer = Renderer(CameraModel(320, 240), rng=np.random.default_rng(1))
    tracker = Tracker()
    # the particle crosses the frame; a second one sits 30 px below its path
    path = [(60 + 2.0 * k, 100 + 0.3 * k, 0.05 * k) for k in range(100)]
    first = tracker.update(renderer.render([ParticleView(*path[0])]))
    assert first.found
    for x, y, phi in path[1:]:
        d = tracker.update(renderer.render([ParticleView(x, y, phi), ParticleView(x, y + 30)]))
        assert d.found, d
        assert math.hypot(d.x_px - x, d.y_px - y) < 0.5
    assert tracker.last == pytest.approx(path[-1][:2], abs=0.5)


def test_tracker_falls_back_to_the_full_frame_and_keeps_the_last_position():
    renderer = Renderer(CameraModel(320, 240), rng=np.random.default_rng(2))
    tracker = Tracker()
    tracker.update(renderer.render([ParticleView(100, 100)]))
    # jumped 15 px (outside a 48 px window? no: within it) and then 40 px (beyond max_jump)
    assert tracker.update(renderer.render([ParticleView(112, 109)])).found
    lost = tracker.update(renderer.render([ParticleView(160, 140)]))
    assert lost.status is Status.NOT_FOUND
    assert tracker.last == pytest.approx((112, 109), abs=0.5)
    assert tracker.update(renderer.render([])).status is Status.NOT_FOUND
    tracker.reset()
    assert tracker.update(renderer.render([ParticleView(160, 140)])).found


def test_with_several_particles_the_first_frame_is_several_until_one_is_chosen():
    renderer = Renderer(CameraModel(320, 240), rng=np.random.default_rng(3))
    frame = renderer.render([ParticleView(80, 80), ParticleView(240, 160)])
    tracker = Tracker()
    assert tracker.update(frame).status is Status.SEVERAL
    tracker.follow(238, 161)
    d = tracker.update(frame)
    assert d.found and d.x_px == pytest.approx(240, abs=0.5)
