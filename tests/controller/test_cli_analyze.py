"""``navctl analyze``: one JSON line per frame, the contract's axes, clear errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import tifffile

from navctl.controller.commands.cli import main
from navctl.sim_camera.render import CameraModel, ParticleView, Renderer

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture
def stack(tmp_path):
    renderer = Renderer(CameraModel(160, 120), rng=np.random.default_rng(1))
    views = [ParticleView(40 + 10 * k, 60.5, math.radians(30), 0.0) for k in range(3)]
    path = tmp_path / "stack.tif"
    tifffile.imwrite(path, np.stack([renderer.render([v]) for v in views]
                                    + [renderer.render([])]), photometric="minisblack")
    return path, views


def test_json_lines_per_frame(capsys, stack):
    path, views = stack
    assert main(["analyze", str(path), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["frame"] for r in rows] == [0, 1, 2, 3]
    for row, view in zip(rows, views, strict=False):
        assert row["found"] is True
        assert row["x_px"] == pytest.approx(view.x_px, abs=0.3)
        assert row["y_px"] == pytest.approx(view.y_px, abs=0.3)
        assert row["phi_deg"] == pytest.approx(30, abs=8)
        assert row["p_len_px"] == pytest.approx(math.hypot(row["px_px"], row["py_px"]))
    assert rows[3]["found"] is False and rows[3]["x_px"] is None


def test_table_and_tracking(capsys, stack):
    path, _ = stack
    assert main(["analyze", str(path), "--track"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:2] == ["frame", "status"] and len(out) == 5
    assert "not_found" in out[4]


def test_not_an_image_exits_2(capsys, tmp_path):
    junk = tmp_path / "junk.tif"
    junk.write_text("not an image")
    assert main(["analyze", str(junk)]) == 2
    err = capsys.readouterr().err
    assert "junk.tif" in err and len(err.strip().splitlines()) == 1


def test_bad_threshold_exits_2(capsys, stack):
    assert main(["analyze", str(stack[0]), "--threshold", "1.5"]) == 2
    assert "--threshold '1.5': must be less than 1, in (0, 1)" in capsys.readouterr().err


# -- every particle, with an id (--particles) -------------------------------------------------

@pytest.fixture(scope="module")
def crowd_tiff(tmp_path_factory):
    from tests.imaging.scenes import crowd

    scene = crowd()
    path = tmp_path_factory.mktemp("crowd") / "crowd.tif"
    tifffile.imwrite(path, np.stack(scene.frames), photometric="minisblack")
    return path, scene


def _rows(capsys, *argv):
    assert main(["analyze", *map(str, argv)]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_particles_all_one_line_per_particle_per_frame_with_its_id(capsys, crowd_tiff):
    from tests.imaging.scenes import score

    path, scene = crowd_tiff
    rows = _rows(capsys, path, "--track", "--particles", "all", "--json")
    assert {"frame", "id", "found", "status", "x_px", "y_px", "px_px", "py_px", "p_len_px",
            "phi_deg"} <= set(rows[0])
    for k in range(len(scene.frames)):  # each id once per frame, in order
        ids = [r["id"] for r in rows if r["frame"] == k]
        assert ids == sorted(set(ids))
    result = score(scene, rows)
    assert result.swaps == 0 and len(result.owners) == 10
    assert np.median(result.position_px) <= 0.5 and np.median(result.orientation_deg) <= 5
    # --track is implied; without --particles the rows are per frame, as ever
    assert _rows(capsys, path, "--particles", "all", "--json") == rows
    single = _rows(capsys, path, "--json")
    assert len(single) == len(scene.frames) and "id" not in single[0]
    assert single[0]["status"] == "several"


def test_particles_n_are_the_tracks_seen_in_the_most_frames(capsys, crowd_tiff):
    path, _ = crowd_tiff
    every = _rows(capsys, path, "--particles", "all", "--json")
    seen: dict[int, int] = {}
    for row in every:
        seen[row["id"]] = seen.get(row["id"], 0) + (row["status"] != "not_found")
    ranked = sorted(seen, key=lambda i: (-seen[i], i))
    assert seen[ranked[2]] > seen[ranked[-1]]  # the rule has something to choose by
    three = _rows(capsys, path, "--particles", "3", "--json")
    assert {r["id"] for r in three} == set(ranked[:3])
    assert three == [r for r in every if r["id"] in set(ranked[:3])]


def test_particles_table_has_an_id_column(capsys):
    from tests.data.make_recordings import THREE_FRAMES

    assert main(["analyze", str(DATA / "three_particles.tif"), "--particles", "all"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:3] == ["frame", "id", "status"]
    assert len(out) == 1 + 3 * THREE_FRAMES
    assert {line.split()[1] for line in out[1:]} == {"0", "1", "2"}


def test_the_sample_of_three_particles_keeps_three_ids(capsys):
    from tests.data.make_recordings import THREE_FRAMES, three_truth

    x, y = three_truth()
    rows = _rows(capsys, DATA / "three_particles.tif", "--particles", "all", "--json")
    assert len(rows) == 3 * THREE_FRAMES and all(r["found"] for r in rows)
    for row in rows:  # each id stays on one particle (the truth's order: by first y)
        truth = {0: 0, 1: 1, 2: 2}[row["id"]]
        assert math.hypot(row["x_px"] - x[row["frame"], truth],
                          row["y_px"] - y[row["frame"], truth]) < 0.5


@pytest.mark.parametrize("value", ["0", "x", "-2", "1.5", ""])
def test_bad_particles_exit_2_with_one_line(capsys, stack, value):
    assert main(["analyze", str(stack[0]), "--particles", value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--particles" in err[0] and "all or a whole number" in err[0]


def test_a_run_directory_with_particles(capsys):
    tracked = _rows(capsys, DATA / "run_onoff", "--track", "--json")
    rows = _rows(capsys, DATA / "run_onoff", "--track", "--particles", "all", "--json")
    assert {r["id"] for r in rows} == {0} and len(rows) == len(tracked)
    for row, one in zip(rows, tracked, strict=True):  # the crops placed in the full field
        assert row["found"] == one["found"]
        if row["found"]:  # a crop's background level: its sparse grid's, not its border's
            assert (row["x_px"], row["y_px"]) == pytest.approx((one["x_px"], one["y_px"]),
                                                               abs=0.2)


def test_the_api_takes_particles(crowd_tiff):
    import navctl

    rows = navctl.analyze(crowd_tiff[0], particles=2)
    assert len({r["id"] for r in rows}) == 2 and "id" in rows[0]
