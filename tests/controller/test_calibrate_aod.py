"""``navctl calibrate aod``: the beam spot imaged at a grid of frequencies on the simulated rig
recovers the simulated AOD's true map within the fit's residual; the file; bad input; and
every way out (the end, a device fault, SIGINT, SIGTERM) ends with RF and the laser off, read
back."""

from __future__ import annotations

import io
import json
import math
import os
import re
import signal
from pathlib import Path

import numpy as np
import pytest

from navctl.controller.calibration_files import read_aod_calibration
from navctl.controller.commands.calibrate import run_aod_calibration
from navctl.controller.commands.cli import main
from navctl.controller.live.calibration import aod_grid, bright_spot_px
from navctl.controller.logs import Console
from navctl.controller.offline.calibrate import CalibrationError, fit_aod_map
from navctl.controller.signals import RunAborted, SignalGuard
from navctl.hardware.errors import HardwareError
from navctl.sim_camera.devices import Fault
from navctl.sim_camera.spots import SimAOD
from tests.controller.helpers import small_config

#: a truth other than the default, turned by 8 degrees, for the small 256 x 192 px field
TRUTH = SimAOD(centre_px=(130.0, 94.0), px_per_mhz=((6.9, 1.0), (-0.9, 6.4)))
GRID = aod_grid((86.0, 104.0), (86.0, 104.0), 5)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_fit_recovers_the_true_map_within_its_residual(seed):
    points, report = run_aod_calibration(small_config(seed=seed), GRID, 0.001, 0.2,
                                         sim_aod=TRUTH)
    assert report.confirmed
    fit = fit_aod_map(points)
    assert sum(fit.used) >= 23  # at most two points on the particle or left out
    assert 0.02 < fit.residual_px < 0.5
    fx, fy = np.meshgrid(np.linspace(86, 104, 19), np.linspace(86, 104, 19))
    error = np.hypot(*(np.array(fit.calibration.position_px(fx, fy)) -
                       np.array(TRUTH.position_px(fx, fy))))
    assert float(np.sqrt(np.mean(error**2))) <= fit.residual_px  # the map, within it
    assert float(error.max()) <= 1.5 * fit.residual_px
    np.testing.assert_allclose(fit.calibration.x_px[1:], [6.9, 1.0], atol=0.02)
    np.testing.assert_allclose(fit.calibration.y_px[1:], [-0.9, 6.4], atol=0.02)


def test_the_command_writes_the_calibration_file_and_ends_off(tmp_path, capsys):
    out = tmp_path / "aod-calibration.json"
    code = main(["calibrate", "aod", "--out", str(out), "--json", "--grid", "4"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["safe_off"]["confirmed"] and summary["rig"] == "simulated"
    data = json.loads(out.read_text())
    assert data["format"] == "navctl-calibration/1" and data["kind"] == "aod"
    for key in ("created_utc", "rig", "navctl_version", "x_px", "y_px", "residual_px", "grid"):
        assert key in data, key
    assert len(data["grid"]["points"]) == 16 and data["channels"] == {"x": 1, "y": 2}
    cal = read_aod_calibration(out)
    truth = SimAOD().calibration()
    centre = [float(v) for v in cal.position_px(95.0, 95.0)]
    assert centre == pytest.approx([float(v) for v in truth.position_px(95.0, 95.0)], abs=0.5)
    assert cal.residual_px == pytest.approx(summary["residual_px"])
    # the file in use: aod_calibration in rig.toml (relative to it) is the map spot mode uses
    from navctl.controller.config import load_config
    from navctl.controller.live.rig import open_rig

    (tmp_path / "rig.toml").write_text(f'aod_calibration = "{out.name}"\n')
    with open_rig(load_config(tmp_path / "rig.toml"), warm_up=False) as rig:
        rig.spot_mode()
        assert rig.illumination.spots.aod_map == cal


@pytest.mark.parametrize("argv, says", [
    (["--fx", "100", "90"], "--fx 100 90: give two frequencies"),
    (["--fy", "60", "100"], "outside the AOD's range [70, 120] MHz"),
    (["--fx", "90"], "--fx 90: give two frequencies"),
    (["--grid", "2"], "'2': must be a whole number in [3, 21]"),
    (["--power-w", "0"], "'0': must be a number in (0, 1]"),
    (["--power-w", "0.9"], "more than laser.max_power_w"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, says):
    code = main(["calibrate", "aod", "--out", str(tmp_path / "a.json"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and says in err[0], err
    assert not (tmp_path / "a.json").exists()


def test_an_output_that_is_not_a_calibration_file_is_refused(tmp_path, capsys):
    precious = tmp_path / "notes.json"
    precious.write_text("{}")
    assert main(["calibrate", "aod", "--out", str(precious)]) == 2
    assert "not a navctl calibration file" in capsys.readouterr().err
    assert precious.read_text() == "{}"


class Interrupting:
    """The rig's camera, with something done at its n-th grab (a fault, a signal)."""

    def __init__(self, rig, at: int, action) -> None:
        self.rig, self.inner, self.at, self.action = rig, rig.camera, at, action
        self.grabs = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def grab(self, timeout_s=None):
        self.grabs += 1
        if self.grabs == self.at:
            self.action(self.rig)
        return self.inner.grab(timeout_s)


def run_interrupted(at: int, action):
    seen = {}

    def prepare(rig):
        seen["rig"] = rig
        rig.camera = Interrupting(rig, at, action)

    return seen, prepare


@pytest.mark.parametrize("device, fault", [("aod", Fault.SILENCE), ("aod", Fault.GARBAGE),
                                           ("laser", Fault.SILENCE), ("laser", Fault.INTERLOCK)])
def test_a_device_fault_mid_grid_ends_with_the_light_off(device, fault):
    def inject(rig):
        getattr(rig.sim, device).set_fault(fault)

    seen, prepare = run_interrupted(11, inject)  # the sixth point's lit frame
    with pytest.raises(HardwareError):
        run_aod_calibration(small_config(), GRID, 0.001, 0.2, sim_aod=TRUTH, prepare=prepare)
    rig = seen["rig"]
    laser, aod = rig.sim.laser, rig.sim.aod
    assert not (laser.emitting and aod.all_on), "light still reaches the sample"
    if device == "aod":  # the laser, still answering, is off; the AOD cannot be known
        assert not laser.emitting and rig.safe_off.laser_off is True
    else:
        assert not any(aod.rf_on.values()) and rig.safe_off.aod_rf_off is True


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_mid_grid_ends_with_the_light_off_read_back(signum):
    seen, prepare = run_interrupted(8, lambda rig: os.kill(os.getpid(), signum))
    with SignalGuard(), pytest.raises(RunAborted) as stopped:
        run_aod_calibration(small_config(), GRID, 0.001, 0.2, sim_aod=TRUTH, prepare=prepare)
    assert stopped.value.signum == signum
    rig = seen["rig"]
    assert rig.safe_off.confirmed
    assert not rig.sim.laser.emitting and not any(rig.sim.aod.rf_on.values())


def test_a_signal_through_the_command_is_exit_130_and_one_line(tmp_path, monkeypatch):
    import navctl.controller.commands.calibrate as command

    real = command.measure_aod_grid

    def interrupted(camera, *args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        return real(camera, *args, **kwargs)

    monkeypatch.setattr(command, "measure_aod_grid", interrupted)
    stderr = io.StringIO()
    console = Console(debug=False, stream=stderr)
    try:
        with SignalGuard() as guard:
            code = main(["calibrate", "aod", "--out", str(tmp_path / "a.json"), "--grid", "3"],
                        guard)
    finally:
        console.close()
    assert code == 130
    assert not (tmp_path / "a.json").exists()


def test_a_grid_off_the_field_is_a_calibration_error_not_a_map():
    far = aod_grid((70.0, 72.0), (70.0, 72.0), 3)  # all left of and above the small field
    points, report = run_aod_calibration(small_config(), far, 0.001, 0.05, sim_aod=TRUTH)
    assert report.confirmed and not any(p.found for p in points)
    with pytest.raises(CalibrationError, match="found at 0 of 9 grid points"):
        fit_aod_map(points)


def test_the_spot_finder_passes_over_what_moved_and_finds_a_faint_spot():
    rng = np.random.default_rng(7)
    diff = rng.normal(0.0, 4.0, (80, 100)).astype(np.float32)
    yy, xx = np.mgrid[0:80, 0:100]
    diff += 30.0 * np.exp(-((xx - 70.3) ** 2 + (yy - 20.6) ** 2) / (2 * 2.0**2))
    # an edge that moved: bright on one side, as dark on the other, brighter than the spot
    diff += 60.0 * (np.exp(-((xx - 20) ** 2 + (yy - 50) ** 2) / 8.0)
                    - np.exp(-((xx - 24) ** 2 + (yy - 50) ** 2) / 8.0))
    x, y, snr = bright_spot_px(diff)
    assert math.hypot(x - 70.3, y - 20.6) < 0.3 and snr > 8
    assert bright_spot_px(rng.normal(0.0, 4.0, (80, 100))) is None  # noise alone


def test_a_damaged_aod_calibration_file_is_one_line(tmp_path):
    path = tmp_path / "aod.json"
    path.write_text(json.dumps({"format": "navctl-calibration/1", "kind": "aod",
                                "x_px": [1, 2], "y_px": [0, 0, 1]}))
    from navctl.hardware.errors import ConfigError

    with pytest.raises(ConfigError, match="not a usable AOD calibration") as failed:
        read_aod_calibration(Path(path))
    assert "\n" not in str(failed.value)


# -- the map in use: Rig.spot_mode --------------------------------------------------------------

def test_spot_mode_on_the_simulated_rig_uses_its_true_map_and_lights_the_particle():
    from navctl.controller.live.rig import open_rig
    from navctl.hardware.illumination import SpotTarget

    with open_rig(small_config(), warm_up=False) as rig:
        scanner = rig.spot_mode()  # no aod_calibration: the simulated AOD's own map
        light = rig.illumination
        assert light.spots.aod_map == SimAOD().calibration() and not scanner.threaded
        light.arm()
        x, y = rig.sim.position_px
        plan = light.set_spots([SpotTarget(x, y, 0.5), SpotTarget(x + 40.0, y, 0.3)])
        assert plan.scale == 1.0
        at = rig.sim.particle_truth().r_um
        assert rig.sim.intensity_of(at)[0] == pytest.approx(0.5, rel=1e-6)  # its spot's light
        light.set_spots([SpotTarget(x + 40.0, y, 0.6)])  # only a spot beside it
        assert rig.sim.intensity_of(at)[0] == 0.0
    assert rig.safe_off.confirmed and rig.sim.aod.frequency_mhz == {1: 95.0, 2: 95.0}


@pytest.mark.parametrize("settings, says", [
    ({"loop": {"period_s": 0.5}, "spots": {"cycle_s": 0.3}}, "must divide the loop's period"),
    ({"spots": {"park_px": [-5000.0, 10.0]}}, "spots.park_px [-5000.0, 10.0]: the AOD map"),
])
def test_spot_mode_refuses_a_cycle_or_a_park_that_cannot_work(settings, says):
    from navctl.controller.live.rig import open_rig
    from navctl.hardware.errors import ConfigError

    with open_rig(small_config(**settings), warm_up=False) as rig:
        with pytest.raises(ConfigError, match=re.escape(says)):
            rig.spot_mode()
        assert rig.illumination.spots is None


def test_a_real_aod_without_its_map_is_refused():
    from navctl.controller.live.rig import open_rig
    from navctl.hardware.errors import ConfigError
    from navctl.sim_camera.devices import PtyServer, SimMPDS

    server = PtyServer(SimMPDS())
    try:
        with open_rig(small_config(aod={"port": server.path}), warm_up=False) as rig:
            with pytest.raises(ConfigError, match="run navctl calibrate aod, then set "
                               "aod_calibration"):
                rig.spot_mode()
            rig.spot_mode(SimAOD().calibration())  # a map given: spot mode, threaded
            assert rig.illumination.spots.scanner.threaded
    finally:
        server.stop()


def test_the_mixed_mode_particle_gets_what_the_plan_promised_at_its_place():
    from navctl.controller.live.rig import planned_intensity_of
    from navctl.hardware.aod import MPDSDeflector, MPDSScanner
    from navctl.hardware.illumination import (
        Illumination,
        OpticalCalibration,
        SpotMode,
        SpotTarget,
    )
    from navctl.hardware.laser import CoboltLaser
    from navctl.sim_camera.clock import VirtualClock
    from navctl.sim_camera.devices import SimCobolt, SimMPDS, SimSerial

    clock = VirtualClock()
    light = Illumination(CoboltLaser(SimSerial(SimCobolt(clock), clock, clock.sleep), 0.25),
                         MPDSDeflector(SimSerial(SimMPDS(clock), clock, clock.sleep)),
                         OpticalCalibration(), 0.68)
    light.enable_spots(SpotMode(MPDSScanner(light.deflector, threaded=False, clock=clock),
                                SimAOD().calibration()))
    light.arm()
    light.set_intensity_w_mm2(0.4)
    np.testing.assert_allclose(planned_intensity_of(light, [(5.0, 5.0)], 6.9), [0.4])
    light.set_spots([SpotTarget(100.0, 100.0, 0.5), SpotTarget(200.0, 100.0, 0.0)])
    got = planned_intensity_of(light, [(103.0, 100.0), (200.0, 100.0), (150.0, 100.0)], 6.9)
    np.testing.assert_allclose(got, [0.5, 0.0, 0.0], atol=1e-12)


def test_the_adapter_hands_an_n_particle_rig_its_light_in_micrometres():
    """The seam of the N-particle rig (another change): ``intensity_of(positions_um (N, 2))
    -> (N,)``; a rig that has it gets spot mode's light through it."""
    from navctl.controller.live.rig import _drive_the_simulated_particles
    from navctl.sim_camera.rig import SimRig, SimRigSettings

    sim = SimRig(SimRigSettings(width_px=256, height_px=192))
    sim.intensity_of = None  # what that rig declares
    seen = []

    def of_px(positions_px):
        seen.append(np.asarray(positions_px))
        return np.full(len(seen[-1]), 0.25)

    _drive_the_simulated_particles(sim, of_px)
    got = sim.intensity_of(np.array([[30.5, 61.0], [3.05, 0.0]]))
    np.testing.assert_allclose(got, [0.25, 0.25])
    np.testing.assert_allclose(seen[-1], [[100.0, 200.0], [10.0, 0.0]])  # / 0.305 µm per px
    assert sim.commanded_intensity is None  # the one-particle path is left alone
