"""The committed recordings are what tests/data/make_recordings.py makes today.

(tests/data/run_onoff_v1 is not regenerated: it is a run as an earlier navctl recorded it,
kept to prove that old recordings still replay.)

Regenerated into tmp_path and compared with the committed files: the same steps, frames and
summary, up to what may differ between machines and runs (measured compute times, library
versions, and rounding: a pixel may differ by 1 DN, a position by a millipixel)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import tifffile

from navctl.controller.live.frames import FrameFiles, FrameRef, written_files
from navctl.controller.live.recording import read_steps
from tests.data import make_recordings

HERE = Path(__file__).resolve().parent
TIMING = {"compute_ms", "stage_ms"}


def close_frames(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype
    diff = np.abs(a.astype(int) - b.astype(int))
    assert diff.max() <= 1 and np.mean(diff > 0) < 0.001


def test_the_committed_run_is_what_the_generator_makes(tmp_path):
    made = make_recordings.make_run(tmp_path)
    committed = HERE / "run_onoff"
    ours, theirs = (json.loads((d / "run.json").read_text()) for d in (made, committed))
    ours.pop("versions"), theirs.pop("versions")
    assert ours == theirs
    new = [s.to_json() for s in read_steps(made)]
    old = [s.to_json() for s in read_steps(committed)]
    assert len(new) == len(old)
    for a, b in zip(new, old, strict=True):
        assert set(a) == set(b)
        for key in set(a) - TIMING:
            if isinstance(a[key], float) and key.endswith(("_px", "_um", "_x", "_y")):
                assert a[key] == pytest.approx(b[key], abs=1e-3), key
            else:
                assert a[key] == b[key], key
    assert [p.name for p in written_files(made)] == [p.name for p in written_files(committed)]
    ours_files, theirs_files = FrameFiles(made), FrameFiles(committed)
    try:
        for a, b in zip(read_steps(made), read_steps(committed), strict=True):
            assert a.frame_ref == b.frame_ref
            if a.frame_ref is not None:
                close_frames(ours_files.read(a.tick, FrameRef(*a.frame_ref)),
                             theirs_files.read(b.tick, FrameRef(*b.frame_ref)))
    finally:
        ours_files.close()
        theirs_files.close()
    ours, theirs = (json.loads((d / "summary.json").read_text()) for d in (made, committed))
    assert set(ours) == set(theirs)
    for key in ("outcome", "steps", "record_dir", "start_um", "target_um"):
        assert ours[key] == pytest.approx(theirs[key], abs=1e-6) if key.endswith("_um") \
            else ours[key] == theirs[key]
    assert ours["S_um"] == pytest.approx(theirs["S_um"], rel=1e-4)


def test_the_committed_tiff_is_what_the_generator_makes(tmp_path):
    close_frames(tifffile.imread(make_recordings.make_drift(tmp_path)),
                 tifffile.imread(HERE / "drift.tif"))


def test_the_committed_three_particles_are_what_the_generator_makes(tmp_path):
    close_frames(tifffile.imread(make_recordings.make_three(tmp_path)),
                 tifffile.imread(HERE / "three_particles.tif"))
