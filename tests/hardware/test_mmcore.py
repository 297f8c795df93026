"""Micro-Manager cameras through pymmcore-plus's UniMMCore: navctl's simulated rig as a Python
device adapter (the shipped configuration), and the camera faults, through the real MMCore
acquisition path, in real time."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from navctl.controller.commands.cli import main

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
    assert header["pixel_size_from"] == "camera.pixel_size_um"  # the shipped one sets none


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
                                                                    monkeypatch, explicit):
    """A configuration with a pixel size (defined here through the API: a Python camera's
    preset cannot be declared in a file that UniMMCore matches) gives the run its pixel size,
    unless camera.pixel_size_um is set; run.json records which."""
    from navctl.hardware import cameras as mmcore

    made = mmcore.unimmcore

    def with_a_pixel_size():
        core = made()
        load = core.loadSystemConfiguration

        def load_and_define(path: str) -> None:
            load(path)
            core.definePixelSizeConfig("Res0")
            core.setPixelSizeUm("Res0", 0.25)

        core.loadSystemConfiguration = load_and_define
        return core

    monkeypatch.setattr(mmcore, "unimmcore", with_a_pixel_size)
    (tmp_path / "rig.toml").write_text(FAST + ("pixel_size_um = 0.305\n" if explicit else ""))
    code, _, _ = run_json(capsys, "--strategy", "onoff", "--camera", f"mmcore:{SHIPPED}",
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
