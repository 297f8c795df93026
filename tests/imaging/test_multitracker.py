"""Every particle of a frame (analyze_all) and their ids from frame to frame (MultiTracker),
on rendered truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navctl.imaging import Detection, MultiTracker, Status, analyze, analyze_all
from navctl.imaging.pipeline import MAX_MERGED
from navctl.sim_camera.render import CameraModel, ParticleView, Renderer
from tests.imaging.scenes import D_PX, TOUCHING, angle_deg, crowd, score


def test_every_particle_of_a_frame_is_measured_as_one_alone_would_be():
    rng = np.random.default_rng(4)
    renderer = Renderer(CameraModel(320, 240), rng=np.random.default_rng(5))
    views = [ParticleView(40 + 60 * (k % 5) + rng.uniform(-3, 3),
                          50 + 70 * (k // 5) + rng.uniform(-3, 3), rng.uniform(-3, 3),
                          rng.uniform(-0.4, 0.4)) for k in range(15)]
    frame = renderer.render(views)
    found = analyze_all(frame)
    assert [d.status for d in found] == [Status.FOUND] * 15
    assert all(d.candidates == 15 for d in found)
    assert [(d.y_px, d.x_px) for d in found] == sorted((d.y_px, d.x_px) for d in found)
    for view in views:
        d = min(found, key=lambda d: math.hypot(d.x_px - view.x_px, d.y_px - view.y_px))
        assert math.hypot(d.x_px - view.x_px, d.y_px - view.y_px) < 0.4
        assert angle_deg(math.radians(d.phi_deg), view.phi_rad) < 12
        # the same numbers as the single-particle analysis of that particle's window
        alone = analyze(frame, near=(view.x_px, view.y_px))
        assert (d.x_px, d.y_px, d.px_px, d.py_px) == pytest.approx(
            (alone.x_px, alone.y_px, alone.px_px, alone.py_px), abs=1e-9)
    # the single-particle API is unchanged: several particles and nothing to choose by
    assert analyze(frame).status is Status.SEVERAL


@pytest.mark.parametrize("shift", [0.0, 0.25, 0.5, 0.75, 1.5, 2.25, 3.0, 3.5])
def test_two_touching_particles_stay_two(shift):
    """A blob of two touching particles is two MERGED detections, wherever it falls on the
    coarse grid (its two halves may be one coarse blob or two)."""
    renderer = Renderer(CameraModel(160, 120), rng=np.random.default_rng(int(shift * 4)))
    a = (60.0 + shift, 50.0 + shift / 2)
    angle = 0.4 + shift
    b = (a[0] + (D_PX + 0.3) * math.cos(angle), a[1] + (D_PX + 0.3) * math.sin(angle))
    found = analyze_all(renderer.render([ParticleView(*a, 1.0), ParticleView(*b, -2.0)]))
    assert [d.status for d in found] == [Status.MERGED, Status.MERGED]
    for truth in (a, b):
        gap = min(math.hypot(d.x_px - truth[0], d.y_px - truth[1]) for d in found)
        assert gap < 1.0
    assert all(math.isnan(d.px_px) and not d.found for d in found)


def test_a_clump_too_large_an_edge_and_a_blank_frame():
    renderer = Renderer(CameraModel(200, 120), rng=np.random.default_rng(6))
    chain = [ParticleView(30 + (D_PX + 0.2) * k, 40) for k in range(MAX_MERGED + 2)]
    cut = ParticleView(196, 95, 0.5)  # its centre 4 px from the right border
    found = analyze_all(renderer.render([*chain, cut]))
    assert [d.status for d in found] == [Status.EDGE]
    assert found[0].x_px == pytest.approx(196, abs=3)
    assert analyze_all(renderer.render([])) == []
    three = analyze_all(renderer.render(chain[:3]))
    assert [d.status for d in three] == [Status.MERGED] * 3
    assert sorted(d.x_px for d in three) == pytest.approx([v.x_px for v in chain[:3]], abs=1.5)


def test_a_video_of_ten_particles_keeps_every_id():
    """The goal of issue #25 on a rendered video: pairs passing within two diameters, a pair
    touching for five frames, one entering and one leaving: every particle one id, no id
    on two particles, positions and orientations as for one particle."""
    scene = crowd()
    assert scene.min_gap_px(0, 1) < 2 * D_PX and scene.min_gap_px(2, 3) < 2 * D_PX
    assert scene.min_gap_px(4, 5) < D_PX + 0.5  # touching
    assert not scene.inside(0, 6) and scene.inside(59, 6)  # enters
    assert scene.inside(0, 7) and not scene.inside(59, 7)  # leaves
    tracker = MultiTracker()
    rows = []
    for k, frame in enumerate(scene.frames):
        rows += [{"frame": k, "id": item.id} | item.detection.as_dict()
                 for item in tracker.update(frame)]
    result = score(scene, rows)
    assert result.swaps == 0 and result.unmatched == 0
    assert {i: len(ids) for i, ids in result.ids.items()} == {i: 1 for i in range(10)}
    assert np.median(result.position_px) <= 0.5
    assert np.median(result.orientation_deg) <= 5.0
    # the touching frames were seen as touching (both particles MERGED), and placed well
    touching = [r for r in rows if TOUCHING[0] <= r["frame"] < TOUCHING[1]
                and r["status"] == "merged"]
    assert len(touching) >= 2 * (TOUCHING[1] - TOUCHING[0] - 1)
    assert max(result.merged_position_px) < 1.5
    # the one that left: its track ends keep_frames frames after its last detection
    (left,) = result.ids[7]
    last_seen = max(r["frame"] for r in rows if r["id"] == left and r["status"] != "not_found")
    assert max(r["frame"] for r in rows if r["id"] == left) == last_seen + tracker.keep_frames


def _d(x: float, y: float, status: Status = Status.FOUND) -> Detection:
    return Detection(status, x, y, 1.0, 0.0, 150.0, 1, 200.0)


def _ids(tracked: list, detections: list[Detection]) -> list[int]:
    """The id each detection got (by position)."""
    by_place = {(t.detection.x_px, t.detection.y_px): t.id for t in tracked}
    return [by_place[(d.x_px, d.y_px)] for d in detections]


def test_constant_velocity_keeps_ids_where_the_nearest_last_position_would_swap():
    """Two particles pass on lines 10 px apart at 12 px a frame each: at the crossing, each
    is nearer the other's last position than its own; the prediction is not fooled."""
    tracker = MultiTracker()
    first = None
    for k in range(-4, 5):
        frame = [_d(12.0 * k, 0.0), _d(-12.0 * k, 10.0)]
        ids = _ids(tracker.link(frame), frame)
        first = first or ids
        assert ids == first
    # the nearest last position would have swapped them at the crossing
    a_last, b_last, a_now = (-6.0, 0.0), (6.0, 10.0), (6.0, 0.0)
    assert math.dist(a_now, b_last) < math.dist(a_now, a_last)


def test_a_missing_track_keeps_its_id_for_keep_frames_then_ends():
    tracker = MultiTracker(keep_frames=3)
    (a,) = tracker.link([_d(50, 50)])
    (gone,) = tracker.link([])  # missing in two frames, and one frame not recorded at all
    assert gone.id == a.id and gone.detection.status is Status.NOT_FOUND
    tracker.link([])
    tracker.skip()
    assert list(tracker.tracks) == [a.id] and tracker.tracks[a.id].missed == 3
    (back,) = tracker.link([_d(53, 50)])
    assert back.id == a.id and back.detection.found
    for _ in range(3):
        assert [t.id for t in tracker.link([])] == [a.id]
    assert tracker.link([]) == [] and tracker.tracks == {}  # a fourth frame missing: ended
    (new,) = tracker.link([_d(53, 50)])
    assert new.id == a.id + 1  # a new id, none reused


def test_a_coasting_track_does_not_take_a_particle_its_own_track_sees():
    tracker = MultiTracker(keep_frames=5)
    for k in range(4):  # A moves right fast, B sits 60 px below its path
        tracker.link([_d(100 + 10 * k, 100), _d(150, 160)])
    ids = {t.id: (t.x_px, t.y_px) for t in tracker.tracks.values()}
    for k in range(5):  # A is gone; its bound has grown past B
        items = tracker.link([_d(150, 160 + 0.2 * k)])
        b = next(i for i in items if i.detection.found)
        assert ids[b.id] == (150, 160)


def test_new_tracks_get_ids_in_reading_order_and_merged_detections_link():
    tracker = MultiTracker()
    items = tracker.link([_d(10, 90), _d(90, 10), _d(50, 10)])
    assert [(i.id, i.detection.x_px) for i in items] == [(0, 50), (1, 90), (2, 10)]
    items = tracker.link([_d(51, 11, Status.MERGED), _d(89, 11, Status.MERGED),
                          _d(11, 90, Status.EDGE), Detection(Status.NOT_FOUND)])
    assert [(i.id, i.detection.status) for i in items] == [
        (0, Status.MERGED), (1, Status.MERGED), (2, Status.EDGE)]
    # a merged or edge position does not teach a velocity: none was learnt
    assert all((t.vx_px, t.vy_px) == (0.0, 0.0) for t in tracker.tracks.values())


def test_update_places_crops_by_their_origin():
    renderer = Renderer(CameraModel(64, 64), rng=np.random.default_rng(7))
    tracker = MultiTracker()
    (item,) = tracker.update(renderer.render([ParticleView(30, 34)]), origin_px=(100, 200))
    assert (item.detection.x_px, item.detection.y_px) == pytest.approx((130, 234), abs=0.3)
    (item,) = tracker.update(renderer.render([ParticleView(32, 34)]), origin_px=(100, 200))
    assert item.id == 0 and tracker.tracks[0].vx_px == pytest.approx(2, abs=0.3)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="keep_frames"):
        MultiTracker(keep_frames=-1)
    with pytest.raises(ValueError, match="velocity_smoothing"):
        MultiTracker(velocity_smoothing=0)
