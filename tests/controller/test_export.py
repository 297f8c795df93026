"""``navctl export``: a run of any navctl, as OME-TIFF or OME-Zarr, opened by the lab's readers.

An earlier navctl's run (one TIFF a tick) exported to OME-TIFF replays with every decision
equal; exported to OME-Zarr it opens in bioio (the OME-Zarr plugin) and ome-zarr with the pixel
size, the period and every frame; damaged frames are left out and counted; bad requests exit 2
and write nothing.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import tifffile

from navctl.controller.commands.cli import main
from navctl.controller.live.frames import FrameFiles, FrameRef, written_files
from navctl.controller.live.recording import read_steps

DATA = Path(__file__).resolve().parents[1] / "data"
bioio = pytest.importorskip("bioio")


def navctl_json(capsys, *argv: str) -> tuple[int, dict]:
    code = main([*argv, "--json"])
    out = capsys.readouterr().out
    return code, json.loads(out.strip().splitlines()[-1]) if out.strip() else {}


def old_run(tmp_path: Path) -> Path:
    run = tmp_path / "run_onoff_v1"
    shutil.copytree(DATA / "run_onoff_v1", run)
    return run


def test_an_old_run_exported_to_ome_tiff_replays_with_every_decision(tmp_path, capsys):
    code, done = navctl_json(capsys, "export", str(old_run(tmp_path)), "--to", "ome-tiff",
                             str(tmp_path / "new"))
    assert code == 0 and done["frames"] == 81 and done["missing_frames"] == 0
    new = tmp_path / "new"
    assert [p.name for p in written_files(new)] == ["frames-000.ome.tif"]
    image = bioio.BioImage(written_files(new)[0])
    assert image.dims.T == 81
    assert pytest.approx(0.305) == image.physical_pixel_sizes.X
    # the pixels are the old files' pixels
    files = FrameFiles(new)
    try:
        for step in read_steps(new):
            old = tifffile.imread(tmp_path / "run_onoff_v1" / "frames" / f"{step.tick:06d}.tif")
            assert np.array_equal(files.read(step.tick, FrameRef(*step.frame_ref)), old)
    finally:
        files.close()
    code, summary = navctl_json(capsys, "replay", str(new))
    assert code == 0 and summary["frames"] == summary["found"] == 81
    assert summary["decisions"]["compared"] == 81 and summary["decisions"]["mismatched"] == 0


def test_a_run_exported_to_ome_zarr_opens_with_its_scale_and_every_frame(tmp_path, capsys):
    run = DATA / "run_onoff"
    out = tmp_path / "run.ome.zarr"
    code, done = navctl_json(capsys, "export", str(run), "--to", "ome-zarr", str(out))
    assert code == 0 and done["frames"] == 81
    image = bioio.BioImage(out)
    assert image.dims.T == 81
    assert pytest.approx(0.305) == image.physical_pixel_sizes.X
    assert pytest.approx(0.305) == image.physical_pixel_sizes.Y
    steps = read_steps(run)
    files = FrameFiles(run)
    data = image.get_image_data("TYX")
    try:
        for plane, step in zip(data, steps, strict=True):
            assert np.array_equal(plane, files.read(step.tick, FrameRef(*step.frame_ref)))
    finally:
        files.close()
    from ome_zarr.io import parse_url
    from ome_zarr.reader import Reader

    (node, *_) = Reader(parse_url(str(out)))()
    (scale, *_) = node.metadata["coordinateTransformations"][0]
    assert scale["scale"] == pytest.approx([0.5, 0.305, 0.305])
    attrs = json.loads((out / "zarr.json").read_text())["attributes"]["navctl"]
    assert attrs["ticks"] == [s.tick for s in steps]
    t0 = steps[0].times["t_grab"]
    assert attrs["times_s"] == pytest.approx([s.times["t_grab"] - t0 for s in steps])


def test_damaged_frames_are_left_out_and_counted(tmp_path, capsys):
    run = old_run(tmp_path)
    (run / "frames" / "000007.tif").write_bytes(b"II*\x00 not a tiff")
    (run / "frames" / "000008.tif").unlink()
    code, done = navctl_json(capsys, "export", str(run), "--to", "ome-tiff",
                             str(tmp_path / "new"))
    assert code == 0
    assert (done["frames"], done["missing_frames"], done["damaged_frames"]) == (79, 1, 1)
    steps = read_steps(tmp_path / "new")
    assert len(steps) == 81  # the steps stay whole
    assert [s.tick for s in steps if s.frame_ref is None] == [7, 8]


def exit_code(argv: list[str]) -> int:
    """main's return code, or argparse's (it exits)."""
    try:
        return main(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)


@pytest.mark.parametrize("argv, names", [
    (["--to", "ome-tiff", "{out}"], "exists already"),
    (["--to", "png", "{new}"], "--to"),
])
def test_bad_requests_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, argv, names):
    run = old_run(tmp_path)
    out, new = tmp_path / "out", tmp_path / "new"
    out.mkdir()
    before = sorted(p.name for p in tmp_path.rglob("*"))
    code = exit_code(["export", str(run), *[a.format(out=out, new=new) for a in argv]])
    err = capsys.readouterr().err
    assert code == 2
    assert names in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_a_directory_that_is_not_a_run_is_refused(tmp_path, capsys):
    code = main(["export", str(tmp_path), "--to", "ome-tiff", str(tmp_path / "new")])
    err = capsys.readouterr().err
    assert code == 2 and "not a navctl run directory" in err
    assert not (tmp_path / "new").exists()
