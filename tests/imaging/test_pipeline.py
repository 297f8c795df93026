"""The image pipeline against rendered ground truth, and every kind of bad frame."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from navctl.imaging import ImagingSettings, Status, analyze
from navctl.sim_camera.render import Appearance, CameraModel, Dust, ParticleView, Renderer


def angle_error_deg(measured: float, truth_rad: float) -> float:
    d = math.radians(measured) - truth_rad
    return abs(math.degrees((d + math.pi) % (2 * math.pi) - math.pi))


def truth_frames(n: int, psi_max_deg: float, seed: int, size: int = 64):
    rng = np.random.default_rng(seed)
    renderer = Renderer(CameraModel(size, size), rng=rng)
    for _ in range(n):
        view = ParticleView(size / 2 + rng.uniform(-0.5, 0.5), size / 2 + rng.uniform(-0.5, 0.5),
                            rng.uniform(-math.pi, math.pi),
                            math.radians(rng.uniform(-psi_max_deg, psi_max_deg)))
        yield view, renderer.render([view])


def test_position_and_orientation_against_rendered_truth():
    """Noise sigma 5 DN on 200/90/35, |psi| <= 30 degrees: the issue's accuracy bounds."""
    pos, orient = [], []
    for view, frame in truth_frames(300, 30, seed=1):
        d = analyze(frame)
        assert d.found, d
        pos.append(math.hypot(d.x_px - view.x_px, d.y_px - view.y_px))
        orient.append(angle_error_deg(d.phi_deg, view.phi_rad))
    assert np.median(pos) <= 0.25
    assert np.median(orient) <= 3.0
    assert np.percentile(orient, 95) <= 10.0


def test_a_full_size_frame_gives_the_same_accuracy():
    rng = np.random.default_rng(2)
    renderer = Renderer(rng=rng)
    errors = []
    for _ in range(20):
        view = ParticleView(rng.uniform(50, 1230), rng.uniform(50, 970),
                            rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(-30, 30)))
        d = analyze(renderer.render([view]))
        assert d.found and d.candidates == 1
        assert math.hypot(d.x_px - view.x_px, d.y_px - view.y_px) < 0.5
        errors.append(angle_error_deg(d.phi_deg, view.phi_rad))
    assert np.median(errors) <= 4.0


def test_p_length_falls_as_the_cap_turns_up():
    """|p| falls with |psi| (faster than cos psi past 45 degrees: the last of the asymmetry sits
    in the blurred rim, which the intensity centroid leaves out) to the noise floor."""
    look = Appearance(read_noise_dn=1.0, electrons_per_dn=0.0)
    renderer = Renderer(CameraModel(64, 64), look, np.random.default_rng(4))

    def mean_p(tilt_deg: float) -> float:
        return float(np.mean([
            analyze(renderer.render([ParticleView(32.2, 31.7, phi, math.radians(tilt_deg))]))
            .p_len_px for phi in np.linspace(0, 2 * math.pi, 8, endpoint=False)]))

    in_plane, p30, p45, p60, p75, p90 = (mean_p(t) for t in (0, 30, 45, 60, 75, 90))
    assert min(in_plane, p30) > p45 > p60 > p75
    assert p45 < 0.7 * in_plane and p75 < 0.15 * in_plane and p90 < 0.15 * in_plane
    assert mean_p(-45) == pytest.approx(p45, rel=0.2)  # the sign of the tilt does not matter


def test_p_points_away_from_the_cap_in_the_image_axes():
    for phi_deg in (0, 90, 180, -90):
        view = ParticleView(40.3, 20.6, math.radians(phi_deg), 0.0)
        frame = Renderer(CameraModel(80, 48), rng=np.random.default_rng(5)).render([view])
        d = analyze(frame)
        assert angle_error_deg(d.phi_deg, view.phi_rad) < 8
        assert d.x_px == pytest.approx(40.3, abs=0.3) and d.y_px == pytest.approx(20.6, abs=0.3)


@pytest.mark.parametrize("frame", [
    np.full((64, 64), 200, np.uint8),
    np.zeros((64, 64), np.uint8),
    np.clip(np.random.default_rng(1).normal(200, 5, (64, 64)), 0, 255).astype(np.uint8),
    np.clip(np.random.default_rng(1).normal(200, 40, (64, 64)), 0, 255).astype(np.uint8),
])
def test_frames_without_a_particle_are_not_found(frame):
    d = analyze(frame)
    assert d.status is Status.NOT_FOUND and not d.found and math.isnan(d.x_px)


def test_saturated_frames_say_so():
    assert analyze(np.full((64, 64), 255, np.uint8)).status is Status.SATURATED
    over = Appearance(background_dn=262.0, body_dn=118.0, cap_dn=46.0)  # over-exposed
    frame = Renderer(CameraModel(64, 64), over, np.random.default_rng(6)).render(
        [ParticleView(32, 32)])
    d = analyze(frame)
    assert d.status is Status.SATURATED and not d.found
    assert d.x_px == pytest.approx(32, abs=1)  # the best guess is still reported


def test_a_particle_cut_by_the_border_is_edge():
    r = Renderer(CameraModel(64, 64), rng=np.random.default_rng(7))
    d = analyze(r.render([ParticleView(3.0, 30.0)]))
    assert d.status is Status.EDGE and not d.found


def test_two_particles_are_several_and_near_chooses():
    r = Renderer(CameraModel(128, 64), rng=np.random.default_rng(8))
    frame = r.render([ParticleView(30, 32), ParticleView(95, 30)])
    d = analyze(frame)
    assert d.status is Status.SEVERAL and d.candidates == 2
    near = analyze(frame, near=(97, 29))
    assert near.found and near.x_px == pytest.approx(95, abs=0.5)
    assert analyze(frame, near=(60, 5)).status is Status.NOT_FOUND  # both beyond max_jump


def test_dust_is_ignored():
    r = Renderer(CameraModel(128, 96), rng=np.random.default_rng(9))
    dust = [Dust(20, 20, 2.0, 0.6), Dust(100, 70, 3.0, 0.85), Dust(40, 80, 1.0, 0.3)]
    d = analyze(r.render([ParticleView(64.4, 47.2, 0.5)], dust))
    assert d.found and d.candidates == 1 and d.x_px == pytest.approx(64.4, abs=0.3)


def test_16_bit_frames_give_the_8_bit_answer():
    views = [ParticleView(31.6, 30.2, 2.0, 0.3)]
    look = Appearance(read_noise_dn=0.5, electrons_per_dn=0.0)
    d8 = analyze(Renderer(CameraModel(64, 64), look, np.random.default_rng(1)).render(views))
    d16 = analyze(Renderer(CameraModel(64, 64, bit_depth=16), look,
                           np.random.default_rng(1)).render(views))
    assert d16.found and d16.background == pytest.approx(200 * 256, rel=0.01)
    assert (d16.x_px, d16.y_px) == pytest.approx((d8.x_px, d8.y_px), abs=0.05)
    assert d16.phi_deg == pytest.approx(d8.phi_deg, abs=2)


def test_fixed_threshold():
    frame = Renderer(CameraModel(64, 64), rng=np.random.default_rng(3)).render(
        [ParticleView(32, 32)])
    assert analyze(frame, ImagingSettings(threshold_mode="fixed", fixed_threshold=150)).found
    assert not analyze(frame, ImagingSettings(threshold_mode="fixed", fixed_threshold=20)).found


def test_roi_mode_equals_full_frame_mode():
    r = Renderer(rng=np.random.default_rng(4))
    frame = r.render([ParticleView(700.3, 300.8, 1.0, 0.2)])
    full = analyze(frame)
    roi = analyze(frame, roi=(676, 276, 724, 324), near=(700, 301))
    assert (roi.x_px, roi.y_px, roi.px_px, roi.py_px) == pytest.approx(
        (full.x_px, full.y_px, full.px_px, full.py_px), abs=0.05)
    # not in the window: the whole frame is searched
    moved = analyze(frame, roi=(0, 0, 48, 48), near=(24, 24))
    assert moved.status is Status.NOT_FOUND
    assert analyze(frame, roi=(0, 0, 48, 48)).found


@pytest.mark.parametrize("bad, error, text", [
    (np.zeros((64, 64), np.float32), TypeError, "uint8 or uint16"),
    (np.zeros((64, 64), np.int16), TypeError, "uint8 or uint16"),
    (np.zeros((64, 64, 3), np.uint8), ValueError, "2-D"),
    (np.zeros((4, 64), np.uint8), ValueError, "8 x 8"),
    ([[1, 2], [3, 4]], TypeError, "numpy array"),
])
def test_wrong_type_or_shape_raises_a_clear_error(bad, error, text):
    with pytest.raises(error, match=text):
        analyze(bad)


def test_the_contract_test_image():
    f = np.full((240, 320), 200, np.uint8)
    cv2.circle(f, (120, 110), 7, 90, -1)
    cv2.ellipse(f, (120, 110), (7, 7), 0, 90, 270, 35, -1)
    d = analyze(cv2.GaussianBlur(f, (0, 0), 1.0))
    assert d.found and abs(d.x_px - 120) < 1 and abs(d.y_px - 110) < 1 and abs(d.phi_deg) < 5


def test_bad_settings_are_refused():
    with pytest.raises(ValueError):
        ImagingSettings(relative_threshold=1.5)
    with pytest.raises(ValueError):
        ImagingSettings(threshhold_mode="fixed")  # a typo


def test_warm_up_compiles_every_kernel_for_both_bit_depths():
    from navctl.imaging import _kernel, warm_up

    warm_up()
    for kernel in (_kernel.measure, _kernel.border_median):
        kinds = {str(sig[0].dtype) for sig in kernel.signatures}
        assert {"uint8", "uint16"} <= kinds, (kernel, kinds)
