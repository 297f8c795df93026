"""The simulated rig: light from the simulated devices drives the particle, the camera sees it."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from navctl.hardware.aod import MPDSDeflector
from navctl.hardware.illumination import Illumination, OpticalCalibration
from navctl.hardware.laser import CoboltLaser
from navctl.hardware.serial_port import SerialSettings, open_port
from navctl.imaging import analyze
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.rig import SimRig, SimRigSettings

SMALL = dict(width_px=256, height_px=192)


def rig_with_light(**settings):
    clock = VirtualClock()
    rig = SimRig(SimRigSettings(**(SMALL | settings)), seed=3, clock=clock, sleep=clock.sleep)
    light = Illumination(CoboltLaser(rig.laser_port(), 0.25), MPDSDeflector(rig.aod_port()),
                         OpticalCalibration(), 0.68, before_change=rig.sync)
    return rig, light, clock


def test_with_the_laser_off_the_particle_only_diffuses():
    rig, _, clock = rig_with_light()
    track = []
    for _ in range(8000):
        clock.sleep(0.5)
        rig.sync()
        track.append(rig.state.r_um[0].copy())
    track = np.array(track)
    for lag in (1, 10):
        msd = np.mean(np.sum((track[lag:] - track[:-lag]) ** 2, axis=1))
        assert msd == pytest.approx(4 * 0.027 * 0.5 * lag, rel=0.1)
    assert rig.light_s == 0.0


@pytest.mark.parametrize("intensity, speed", [(0.68, 0.2), (0.48, 0.1), (0.2, 0.0)])
def test_with_the_laser_on_it_moves_along_p_at_v_of_i(intensity, speed):
    rig, light, clock = rig_with_light(d_t_um2_s=0.0, d_r_1_s=0.0, start_phi_deg=30.0)
    start = rig.state.r_um[0].copy()
    light.arm()
    light.set_intensity_w_mm2(intensity)
    clock.sleep(50.0)
    rig.sync()
    moved = rig.state.r_um[0] - start
    p = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    # the laser takes powers to 0.1 mW (p 0.1644): the speed is right to about 1e-3
    np.testing.assert_allclose(moved, math.sqrt(2) * speed * 50.0 * p, rtol=2e-3, atol=1e-9)


def test_light_reaches_the_sample_only_with_the_laser_emitting_and_the_aod_on():
    rig, light, _ = rig_with_light()
    assert rig.intensity_w_mm2() == 0.0
    light.arm()
    light.set_intensity_w_mm2(0.68)
    assert rig.intensity_w_mm2() == pytest.approx(0.68, abs=1e-3)
    light.blank()
    assert rig.intensity_w_mm2() == 0.0  # laser still emitting, beam blanked
    light.set_intensity_w_mm2(0.68)
    rig.laser.emitting = False
    assert rig.intensity_w_mm2() == 0.0


def test_mixed_mode_follows_the_commanded_intensity():
    clock = VirtualClock()
    commanded = {"I": 0.68}
    rig = SimRig(SimRigSettings(**SMALL, d_t_um2_s=0.0, d_r_1_s=0.0), clock=clock,
                 sleep=clock.sleep, commanded_intensity=lambda: commanded["I"])
    x0 = rig.state.r_um[0, 0]
    clock.sleep(10.0)
    rig.sync()
    assert rig.state.r_um[0, 0] - x0 == pytest.approx(math.sqrt(2) * 0.2 * 10.0)


def test_the_camera_shows_the_particle_where_it_is():
    rig, light, clock = rig_with_light()
    light.arm()
    light.set_intensity_w_mm2(0.68)
    with rig.camera() as camera:
        for _ in range(5):
            clock.sleep(20.0)
            frame = camera.grab()
            d = analyze(frame.image)
            assert d.found
            x, y = rig.position_px
            assert math.hypot(d.x_px - x, d.y_px - y) < 0.5
            assert frame.timestamp_s == clock()


def test_the_pty_server_runs_as_a_module():
    with subprocess.Popen([sys.executable, "-m", "navctl.sim_camera.devices", "laser"],
                          stdout=subprocess.PIPE, text=True) as proc:
        try:
            path = proc.stdout.readline().strip()
            assert path.startswith("/dev/")
            laser = CoboltLaser(open_port(SerialSettings(url=path, timeout_s=1.0)), 0.25)
            laser.set_emission(True)
            assert laser.emission()
            laser.close()
        finally:
            proc.terminate()
            assert proc.wait(timeout=5) == 0
