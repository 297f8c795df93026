"""``navctl analyze``: one JSON line per frame, the contract's axes, clear errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import tifffile

from navctl.controller.commands.cli import main
from navctl.sim_camera.render import CameraModel, ParticleView, Renderer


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
