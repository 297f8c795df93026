"""The Janus renderer: geometry, grey levels, noise, bit depth, seeding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navctl.sim_camera.render import Appearance, CameraModel, Dust, ParticleView, Renderer

SMALL = CameraModel(64, 64)


def clean(view: ParticleView, camera: CameraModel = SMALL) -> np.ndarray:
    look = Appearance(read_noise_dn=0.0, electrons_per_dn=0.0)
    return Renderer(camera, look, np.random.default_rng(0)).render([view]).astype(float)


def test_default_camera_is_the_papers_field():
    cam = CameraModel()
    assert (cam.width_px, cam.height_px) == (1280, 1024)
    assert cam.width_px * cam.pixel_size_um == pytest.approx(390, rel=0.01)
    assert cam.height_px * cam.pixel_size_um == pytest.approx(310, rel=0.01)
    frame = Renderer(rng=np.random.default_rng(1)).render([ParticleView(640, 512)])
    assert frame.shape == (1024, 1280) and frame.dtype == np.uint8


def test_levels_are_background_body_and_cap():
    img = clean(ParticleView(32, 32, phi_rad=0.0, psi_rad=0.0))
    assert img[2, 2] == 200
    assert img[32, 35] == pytest.approx(90, abs=3)  # uncapped half (+x, where p points)
    assert img[32, 29] == pytest.approx(35, abs=3)  # capped half


def test_diameter_is_4_2_um_on_0_305_um_pixels():
    img = clean(ParticleView(32, 32))
    darkness = (200 - img) / 200
    # darkness integrates to area x mean depth; a row through the centre is 13.8 px wide
    row = img[32] < 150
    assert row.sum() == pytest.approx(4.2 / 0.305, abs=1.5)
    assert darkness.sum() > 0


def test_cap_pointing_up_gives_a_uniform_disc():
    """Every ray then crosses the semi-transparent cap once: sqrt(35 / 90) of the body level."""
    img = clean(ParticleView(32, 32, phi_rad=0.3, psi_rad=math.pi / 2))
    inside = img[26:39, 26:39][np.hypot(*np.mgrid[-6:7, -6:7]) < 4]
    assert inside.max() - inside.min() < 2
    assert inside.mean() == pytest.approx(90 * math.sqrt(35 / 90), abs=2)


def test_crescent_shrinks_as_the_cap_tilts():
    """The crescent's brightness above the once-crossed cap level, summed over the disc, falls
    as the cap turns up and vanishes when it points straight up."""
    sharp = Appearance(read_noise_dn=0.0, electrons_per_dn=0.0, blur_sigma_px=0.0)
    once = 90 * math.sqrt(35 / 90)
    disc = np.hypot(*np.mgrid[-32:32, -32:32]) < 6.0

    def crescent(tilt_deg: float) -> float:
        img = Renderer(SMALL, sharp).render([ParticleView(32, 32, 0.0, math.radians(tilt_deg))])
        return float(np.clip(img.astype(float) - once, 0, None)[disc].sum())

    values = [crescent(a) for a in (0, 30, 60, 85, 90)]
    assert values[0] > values[1] > values[2] >= values[3] >= values[4], values  # 85°: a rim sliver
    assert values[4] < 0.01 * values[0]


def test_sub_pixel_centre_shifts_the_image_smoothly():
    def centroid_x(x: float) -> float:
        d = 200 - clean(ParticleView(x, 32, psi_rad=math.pi / 2))
        return float((d * np.arange(64)).sum() / d.sum())

    for x in (31.0, 31.25, 31.5, 31.75):
        assert centroid_x(x) == pytest.approx(x, abs=0.02)


def test_noise_is_about_5_dn_on_the_background():
    frame = Renderer(CameraModel(256, 256), rng=np.random.default_rng(3)).render()
    assert frame.std() == pytest.approx(Appearance().background_noise_dn, rel=0.05)
    assert Appearance().background_noise_dn == pytest.approx(5.0)


def test_16_bit_frames_scale_levels_and_noise():
    cam16 = CameraModel(64, 64, bit_depth=16)
    frame = Renderer(cam16, rng=np.random.default_rng(2)).render([ParticleView(32, 32)])
    assert frame.dtype == np.uint16
    assert np.median(frame) == pytest.approx(200 * 256, rel=0.01)


def test_objects_multiply_and_may_leave_the_frame():
    r = Renderer(SMALL, Appearance(read_noise_dn=0.0, electrons_per_dn=0.0))
    frame = r.render([ParticleView(10, 10), ParticleView(62, 40)], [Dust(40, 50, 3.0, 0.8)])
    assert frame[10, 10] < 100 and frame[40, 63] < 150
    assert int(frame[50, 40]) == pytest.approx(160, abs=2)
    assert r.render([ParticleView(-100, -100)]).min() == 200


def test_many_particles_each_where_it_is_and_only_their_boxes_renoised():
    """Twenty particles across a full frame: each one drawn as it would be alone, overlapping
    ones multiplied, and the background between them left as the noise bank's."""
    rng = np.random.default_rng(3)
    views = [ParticleView(60 + 290 * (k % 5) + rng.uniform(-20, 20),
                          60 + 230 * (k // 5) + rng.uniform(-20, 20), rng.uniform(-3, 3), 0.2)
             for k in range(20)]
    views += [ParticleView(500, 400), ParticleView(513, 405)]  # an overlapping pair
    look = Appearance(read_noise_dn=0.0, electrons_per_dn=0.0)
    frame = Renderer(appearance=look).render(views).astype(float)
    for view in views[:20]:
        alone = Renderer(appearance=look).render([view]).astype(float)
        y, x = round(view.y_px), round(view.x_px)
        box = (slice(y - 10, y + 11), slice(x - 10, x + 11))
        if np.all(np.hypot(*(np.array([[v.x_px - x, v.y_px - y] for v in views
                                       if v is not view])).T) > 40):
            np.testing.assert_array_equal(frame[box], alone[box])
    pair = Renderer(appearance=look).render(views[20:]).astype(float)
    assert pair[402, 506] < 200 and frame[402, 506] == pair[402, 506]
    # with noise: pixels far from every particle are the bank's, as in an empty frame
    empty = Renderer(rng=np.random.default_rng(4)).render([])
    busy = Renderer(rng=np.random.default_rng(4)).render(views)
    yy, xx = np.mgrid[0:1024, 0:1280]
    far = np.all([np.hypot(xx - v.x_px, yy - v.y_px) > 30 for v in views], axis=0)
    np.testing.assert_array_equal(busy[far], empty[far])
    assert not np.array_equal(busy[~far], empty[~far])


def test_seeded_renderers_repeat_and_frames_differ():
    a = Renderer(SMALL, rng=np.random.default_rng(9))
    b = Renderer(SMALL, rng=np.random.default_rng(9))
    views = [ParticleView(30.3, 31.7, 1.0, 0.2)]
    fa, fb = a.render(views), b.render(views)
    np.testing.assert_array_equal(fa, fb)
    assert not np.array_equal(fa, a.render(views))


def test_bad_camera_is_refused():
    with pytest.raises(ValueError, match="bit_depth"):
        CameraModel(bit_depth=12)
