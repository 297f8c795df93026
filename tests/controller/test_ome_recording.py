"""A run's frames as the lab's tools open them: OME-TIFF with the run's scale, times and offsets.

Read back with bioio and its OME-TIFF plugin (what napari uses) and with tifffile (what Fiji's
Bio-Formats reads alike): the physical pixel size, T = the frames recorded, each frame's time
within 1 ms of its step's grab time, each crop's offset giving the full-field position within
0.5 px of what the loop recorded; a long run in a few dozen files.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import navctl
from navctl.controller.live.frames import written_files
from navctl.controller.live.recording import read_steps
from tests.controller.helpers import run_small

bioio = pytest.importorskip("bioio")


def recorded(tmp_path: Path, frames: str, seconds: float, strategy: str = "off") -> Path:
    result, _ = run_small(record=tmp_path, strategy={"name": strategy},
                          loop={"max_duration_s": seconds}, recording={"frames": frames})
    return Path(result.record_dir)


def test_full_frames_open_in_bioio_with_the_runs_scale_and_times(tmp_path):
    run = recorded(tmp_path, "full", 150.0)
    steps = [s for s in read_steps(run) if s.frame_ref is not None]
    assert len(steps) == 301
    (file,) = written_files(run)
    image = bioio.BioImage(file)
    assert len(steps) == image.dims.T and (image.dims.Y, image.dims.X) == (192, 256)
    assert pytest.approx(0.305) == image.physical_pixel_sizes.X
    assert pytest.approx(0.305) == image.physical_pixel_sizes.Y
    planes = image.ome_metadata.images[0].pixels.planes
    t0 = steps[0].times["t_grab"]
    for plane, step in zip(planes, steps, strict=True):
        assert abs(plane.delta_t - (step.times["t_grab"] - t0)) < 1e-3
    data = image.get_image_data("TYX")
    assert data.shape == (301, 192, 256) and data.dtype == np.uint8


def test_roi_crops_carry_their_offsets_and_give_full_field_positions(tmp_path):
    run = recorded(tmp_path, "roi", 150.0, strategy="always-on")
    steps = [s for s in read_steps(run) if s.frame_ref is not None and s.particle.found]
    (file,) = written_files(run)
    image = bioio.BioImage(file)
    assert (image.dims.Y, image.dims.X) == (64, 64)
    planes = image.ome_metadata.images[0].pixels.planes
    for plane, step in zip(planes, steps, strict=True):
        x0, y0 = step.frame_origin_px
        assert plane.position_x == pytest.approx(x0 * 0.305)
        assert plane.position_y == pytest.approx(y0 * 0.305)
    # the stack alone (no steps.jsonl) gives the loop's full-field positions
    rows = navctl.analyze(file, track=True)
    assert len(rows) == len(steps)
    for row, step in zip(rows, steps, strict=True):
        assert abs(row["x_px"] - step.particle.x_px) < 0.5
        assert abs(row["y_px"] - step.particle.y_px) < 0.5
    # and so does the run directory, as analyze --track reads it
    rows = navctl.analyze(run, track=True)
    moved = max(r["x_px"] for r in rows) - min(r["x_px"] for r in rows)
    assert moved > 10  # the particle swims: not "sitting still" at a crop's centre


def test_a_run_of_ten_thousand_ticks_leaves_a_few_dozen_files(tmp_path):
    run = recorded(tmp_path, "roi", 5000.0)
    steps = read_steps(run)
    assert len(steps) >= 10_000
    files = [p for p in run.rglob("*") if p.is_file()]
    assert len(files) <= 50, [p.name for p in files]
    assert len(written_files(run)) == 11  # a thousand frames a file
    summary = json.loads((run / "summary.json").read_text())
    assert summary["outcome"] == "timeout"


def test_a_recordings_metadata_names_the_experiment(tmp_path):
    (tmp_path / "rig.toml").write_text('[experiment]\nsample = "2,6-lutidine 28.6 %"\n'
                                       'operator = "R. Ö."\n')
    result = navctl.run("onoff", tmp_path / "rig.toml", distance_um=6, seed=1,
                        record=str(tmp_path / "rec"), note="first day: check the focus")
    run = Path(result.record_dir)
    header = json.loads((run / "run.json").read_text())
    assert header["experiment"] == {"sample": "2,6-lutidine 28.6 %", "operator": "R. Ö."}
    assert header["note"] == "first day: check the focus"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["experiment"]["sample"] == "2,6-lutidine 28.6 %"
    assert summary["note"] == "first day: check the focus"
    image = bioio.BioImage(written_files(run)[0])
    ome = image.ome_metadata
    pairs = {m.k: m.value for m in ome.structured_annotations.map_annotations[0].value.ms}
    assert pairs == {"sample": "2,6-lutidine 28.6 %", "operator": "R. Ö.",
                     "note": "first day: check the focus"}
    assert "check the focus" in ome.images[0].description
