"""Micro-Manager cameras through pymmcore-plus's UniMMCore: navctl's simulated rig as a Python
device adapter (the shipped configuration, in navctl and in pymmcore-plus's own MDA), and the
camera faults, through the real MMCore acquisition path, in real time."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from navctl.controller.commands.cli import main
from navctl.hardware.cameras import _release

SHIPPED = Path(__file__).resolve().parents[2] / "sim_camera" / "navctl-sim.cfg"
FAST = ("[sim]\nwidth_px = 320\nheight_px = 256\nstart_px = [100.0, 128.0]\n"
        "slope_um_s_per_w_mm2 = 10.0\n[camera]\nexposure_ms = 50.0\n")


def run_json(capsys, *argv: str) -> tuple[int, dict, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, json.loads(out.strip().splitlines()[-1]), err


def test_a_run_through_micromanager_reaches_a_near_target(capsys, tmp_path):
    (tmp_path / "rig.toml").write_text(FAST)
    code, summary, _ = run_json(capsys, "--strategy", "onoff", "--camera", f"mmcore:{SHIPPED}",
                                "--config", "rig.toml", "--distance", "6", "--period", "0.2",
                                "--max-duration", "60", "--record", "rec", "--json")
    assert code == 0 and summary["outcome"] == "reached", summary["reason"]
    assert summary["safe_off"]["confirmed"]
    header = json.loads(next((tmp_path / "rec").glob("*/run.json")).read_text())
    assert header["pixel_size_from"] == "the Micro-Manager configuration"
    assert header["pixel_size_um"] == pytest.approx(0.305)  # the shipped one, the sim's


@pytest.mark.parametrize("hardware_sequencing", [True, False])
def test_an_mda_of_pymmcore_plus_acquires_from_the_shipped_configuration(hardware_sequencing):
    """What a Micro-Manager user tries first: the shipped file, as shipped, in UniMMCore, and
    pymmcore-plus's MDA: three frames with the configured pixel size. Without hardware
    sequencing every frame is a snap, after which the MDA closes the shutter when AutoShutter
    is on: the path that failed with 'No device with label ""' before AutoShutter was off."""
    import useq
    from pymmcore_plus.experimental.unicore import UniMMCore

    core = UniMMCore()
    try:
        core.loadSystemConfiguration(str(SHIPPED))
        assert core.getCameraDevice() == "SimCam"
        assert core.getPixelSizeUm() == pytest.approx(0.305)
        core.mda.engine.use_hardware_sequencing = hardware_sequencing
        frames: list[tuple[tuple[int, ...], float]] = []
        core.mda.events.frameReady.connect(
            lambda image, event, meta: frames.append((image.shape, meta["pixel_size_um"])))
        core.mda.run(useq.MDASequence(time_plan={"interval": 0, "loops": 3}))
        assert len(frames) == 3
        for shape, pixel_size_um in frames:
            assert shape == (core.getImageHeight(), core.getImageWidth())
            assert pixel_size_um == pytest.approx(0.305)
        assert core.getPixelSizeUm() == pytest.approx(0.305)
    finally:
        _release(core)


def test_the_shipped_configuration_says_that_loading_it_runs_code():
    header = [line for line in SHIPPED.read_text().splitlines() if line.startswith("# ")]
    assert any("LOADING THIS FILE RUNS CODE" in line for line in header)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
@pytest.mark.parametrize("device, outcome", [("SilentCamera", "lost"),
                                             ("FailingCamera", "lost")])
def test_camera_faults_blank_then_end_lost_with_both_devices_off(capsys, tmp_path, device,
                                                                 outcome):
    cfg = tmp_path / "cam.cfg"
    cfg.write_text(f"#py pyDevice,Cam,tests.hardware.mm_devices,{device}\n"
                   "#py Property,Core,Camera,Cam\n")
    (tmp_path / "rig.toml").write_text(FAST + "[loop]\nlost_timeout_s = 2.0\n")
    code, summary, _ = run_json(capsys, "--strategy", "always-on", "--camera", f"mmcore:{cfg}",
                                "--config", "rig.toml", "--period", "0.2", "--max-duration",
                                "60", "--json")
    assert code == 1 and summary["outcome"] == outcome, summary["reason"]
    assert summary["safe_off"]["confirmed"]


def test_a_configuration_that_does_not_load_is_one_line(capsys, tmp_path):
    cfg = tmp_path / "bad.cfg"
    cfg.write_text("Device,Camera,NoSuchAdapter,NoSuchDevice\n")
    assert main(["--strategy", "onoff", "--camera", f"mmcore:{cfg}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not load" in err[0] and "mmcore install" in err[0]


def test_without_the_extra_mmcore_is_one_line_saying_how_to_install(tmp_path):
    script = ("import sys; sys.modules['pymmcore_plus'] = None\n"
              "from navctl.controller.commands.cli import main\n"
              f"sys.exit(main(['--strategy', 'onoff', '--camera', 'mmcore:{SHIPPED}']))\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=tmp_path, timeout=60, env=os.environ)
    assert proc.returncode == 2 and "pip install 'navctl[micromanager]'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("explicit", [False, True])
def test_the_configurations_pixel_size_is_used_unless_set_in_navctls(capsys, tmp_path,
                                                                    explicit):
    """A configuration with a pixel size (the shipped one with another size in its file) gives
    the run its pixel size, unless camera.pixel_size_um is set; run.json records which."""
    cfg = tmp_path / "sim-0.25.cfg"
    cfg.write_text(SHIPPED.read_text().replace("PixelSize_um,Res1x,0.305",
                                               "PixelSize_um,Res1x,0.25"))
    (tmp_path / "rig.toml").write_text(FAST + ("pixel_size_um = 0.305\n" if explicit else ""))
    code, _, _ = run_json(capsys, "--strategy", "onoff", "--camera", f"mmcore:{cfg}",
                          "--config", "rig.toml", "--distance", "6", "--period", "0.2",
                          "--max-duration", "2", "--record", "rec", "--json")
    header = json.loads(next((tmp_path / "rec").glob("*/run.json")).read_text())
    assert code in (0, 1)
    if explicit:
        assert header["pixel_size_um"] == 0.305
        assert header["pixel_size_from"] == "camera.pixel_size_um"
    else:
        assert header["pixel_size_um"] == 0.25
        assert header["pixel_size_from"] == "the Micro-Manager configuration"
