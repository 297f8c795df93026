"""Micro-Manager's recordings offline: OME-TIFF written by pymmcore-plus's own writer from an
acquisition (UniMMCore, a Python camera that renders a particle moving by a known step each
frame), and OME-TIFF with per-plane times and a physical pixel size."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import tifffile

from navctl.controller.commands.cli import main
from navctl.sim_camera.render import CameraModel, ParticleView, Renderer

STEP = (2.0, 1.0)  # px per frame
START = (30.0, 40.0)


def moving_camera():  # a class made at call time: pymmcore-plus is an optional extra
    from pymmcore_plus.experimental.unicore import CameraDevice

    class Moving(CameraDevice):
        def __init__(self) -> None:
            super().__init__()
            self.k = 0
            self.renderer = Renderer(CameraModel(128, 96), rng=np.random.default_rng(0))

        def get_exposure(self) -> float:
            return 10.0

        def set_exposure(self, exposure: float) -> None:
            pass

        def shape(self) -> tuple[int, int]:
            return 96, 128

        def dtype(self):
            return np.uint8

        def start_sequence(self, n, get_buffer):
            for _ in range(n if n is not None else 10**6):
                x, y = START[0] + STEP[0] * self.k, START[1] + STEP[1] * self.k
                get_buffer(self.shape(), self.dtype())[:] = self.renderer.render(
                    [ParticleView(x, y, 0.3, 0.0)])
                self.k += 1
                yield {}

    return Moving()


@pytest.fixture
def acquired(tmp_path) -> Path:
    """An 8-frame time-lapse (0.1 s) through UniMMCore's MDA, written by OMETiffWriter."""
    useq = pytest.importorskip("useq")
    from pymmcore_plus.experimental.unicore import UniMMCore
    from pymmcore_plus.mda.handlers import OMETiffWriter

    core = UniMMCore()
    core.loadPyDevice("Cam", moving_camera())
    core.initializeDevice("Cam")
    core.setCameraDevice("Cam")
    core.setAutoShutter(False)
    path = tmp_path / "acquired.ome.tif"
    core.mda.run(useq.MDASequence(time_plan={"interval": 0.1, "loops": 8}),
                 output=OMETiffWriter(str(path)))
    return path


@pytest.mark.filterwarnings("ignore::FutureWarning")  # pymmcore-plus deprecates its handlers
def test_analyze_and_replay_read_pymmcore_plus_ome_tiff(capsys, tmp_path, acquired):
    assert main(["analyze", str(acquired), "--json"]) == 0
    out, err = capsys.readouterr()
    rows = [json.loads(line) for line in out.splitlines()]
    assert len(rows) == 8 and "frame times from the OME metadata (TimeIncrement)" in err
    errors = [math.hypot(r["x_px"] - (START[0] + STEP[0] * r["frame"]),
                         r["y_px"] - (START[1] + STEP[1] * r["frame"])) for r in rows]
    assert np.median(errors) <= 0.5
    assert [r["t_s"] for r in rows] == pytest.approx([0.1 * k for k in range(8)])
    assert main(["replay", str(acquired), "--out", str(tmp_path / "r"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["settings"]["period_from"] == "the OME metadata (TimeIncrement)"
    with open(tmp_path / "r" / "trajectory.csv") as fh:
        assert [float(r["t_s"]) for r in csv.DictReader(fh)] == pytest.approx(
            [0.1 * k for k in range(8)])


def test_plane_times_and_the_physical_size_are_used_when_there(capsys, tmp_path):
    renderer = Renderer(CameraModel(128, 96, pixel_size_um=0.5), rng=np.random.default_rng(1))
    frames = np.stack([renderer.render([ParticleView(30 + 2 * k, 40, 0.2, 0.0)])
                       for k in range(6)])
    times = [0.0, 0.2, 0.5, 0.6, 1.0, 1.1]  # not evenly spaced
    path = tmp_path / "planes.ome.tif"
    tifffile.imwrite(path, frames, ome=True, metadata={
        "axes": "TYX", "PhysicalSizeX": 500.0, "PhysicalSizeXUnit": "nm",
        "Plane": {"DeltaT": times, "DeltaTUnit": ["s"] * len(times)}})
    assert main(["replay", str(path), "--out", str(tmp_path / "r"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["settings"]["pixel_size_from"] == "the OME metadata (PhysicalSizeX)"
    assert summary["settings"]["pixel_size_um"] == pytest.approx(0.5)
    assert summary["settings"]["period_from"] == "the OME metadata (plane DeltaT)"
    assert summary["S_um"] == pytest.approx(5 * 2 * 0.5, rel=0.05)
    with open(tmp_path / "r" / "trajectory.csv") as fh:
        assert [float(r["t_s"]) for r in csv.DictReader(fh)] == pytest.approx(times)
    assert main(["replay", str(path), "--pixel-size-um", "0.3", "--out",
                 str(tmp_path / "r2"), "--json"]) == 0  # the flag wins
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["settings"][
        "pixel_size_from"] == "--pixel-size-um"
