"""The simulated rig: light from the simulated devices drives the particle, the camera sees it."""

from __future__ import annotations

import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from navctl.hardware.aod import MPDSDeflector
from navctl.hardware.illumination import Illumination, OpticalCalibration
from navctl.hardware.laser import CoboltLaser
from navctl.hardware.serial_port import SerialSettings, open_port
from navctl.imaging import analyze
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.physics import min_separation_um, orientation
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


# -- many particles ------------------------------------------------------------------------------

def many_rig(n: int, seed: int = 4, **settings):
    clock = VirtualClock()
    rig = SimRig(SimRigSettings(particles=n, **settings), seed=seed, clock=clock,
                 sleep=clock.sleep)
    return rig, clock


def blobs(image: np.ndarray) -> list[tuple[float, float]]:
    """Centroids (x, y px) of the dark blobs of a frame, by a plain threshold (half-way from
    the background to the particle's body: 145 DN), blobs of at least 50 px."""
    count, _, stats, centroids = cv2.connectedComponentsWithStats(
        (image < 145).astype(np.uint8), connectivity=8)
    return [tuple(centroids[i]) for i in range(1, count) if stats[i, cv2.CC_STAT_AREA] >= 50]


@pytest.mark.parametrize("n", [2, 10, 25])
def test_a_frame_shows_every_particle_where_it_is(n):
    rig, _ = many_rig(n)
    with rig.camera() as camera:
        found = blobs(camera.grab().image)
    truth = rig.particle_truth()
    assert len(found) == n
    for x, y in truth.r_px:  # each true centre has a blob within half a pixel
        assert min(math.hypot(x - bx, y - by) for bx, by in found) < 0.5


def test_the_seed_places_them_apart_inside_the_field_each_with_its_own_orientation():
    rig, _ = many_rig(20)
    s = rig.settings
    truth = rig.particle_truth()
    assert truth.ids == tuple(range(20))
    assert min_separation_um(truth.r_um) >= s.diameter_um
    width, height = s.field_um
    assert np.all(truth.r_um >= s.diameter_um)
    assert np.all(truth.r_um <= np.array([width, height]) - s.diameter_um)
    assert np.all(truth.psi_rad == 0.0) and np.std(truth.phi_rad) > 1.0
    np.testing.assert_allclose(truth.p, orientation(truth.phi_rad, truth.psi_rad))
    np.testing.assert_allclose(truth.r_px, truth.r_um / s.pixel_size_um)
    again, _ = many_rig(20)
    np.testing.assert_array_equal(again.particle_truth().r_um, truth.r_um)
    other, _ = many_rig(20, seed=5)
    assert not np.array_equal(other.particle_truth().r_um, truth.r_um)


def test_lit_particles_never_overlap_and_keep_their_ids():
    rig, clock = many_rig(40, seed=1, width_px=256, height_px=256)  # 78 µm: a crowd
    rig.commanded_intensity = lambda: 0.68
    seen = rig.particle_truth().r_um
    for _ in range(400):
        clock.sleep(0.5)
        rig.sync()
        now = rig.particle_truth()
        assert min_separation_um(now.r_um) >= rig.settings.diameter_um
        # one step moves a particle by a few tenths of a µm (collisions included), so
        # particle i is still the one that was i
        assert np.max(np.hypot(*(now.r_um - seen).T)) < 2.0
        seen = now.r_um
    assert rig.light_s == pytest.approx(200.0)


def test_each_particle_gets_the_light_intensity_of_gives_it():
    """The seam for a spot pattern: light on particle 2 only moves particle 2, along its p."""
    rig, clock = many_rig(5, d_t_um2_s=0.0, d_r_1_s=0.0)
    start = rig.particle_truth()
    rig.intensity_of = lambda r_um: np.where(np.arange(len(r_um)) == 2, 0.68, 0.0)
    clock.sleep(50.0)
    rig.sync()
    moved = rig.particle_truth().r_um - start.r_um
    np.testing.assert_allclose(moved[2], math.sqrt(2) * 0.2 * 50.0 * start.p[2], rtol=1e-9)
    np.testing.assert_array_equal(np.delete(moved, 2, axis=0), 0.0)
    rig.intensity_of = lambda r_um: np.zeros(len(r_um) + 1)
    clock.sleep(1.0)
    with pytest.raises(ValueError, match="one intensity"):
        rig.sync()


def test_homogeneous_light_drives_every_particle_alike():
    rig, light, clock = rig_with_light(particles=3, d_t_um2_s=0.0, d_r_1_s=0.0)
    start = rig.particle_truth()
    light.arm()
    light.set_intensity_w_mm2(0.48)  # 0.1 µm/s
    clock.sleep(40.0)
    rig.sync()
    moved = rig.particle_truth().r_um - start.r_um
    np.testing.assert_allclose(moved, math.sqrt(2) * 0.1 * 40.0 * start.p, rtol=3e-3)


def test_one_particle_by_the_vectorised_step_is_the_one_particle_rig():
    """The rig's single-particle path (plain numbers, exactly the rig of before) and the
    vectorised one (physics.step, taken when intensity_of is set) give the same track from
    the same seed, to rounding."""
    tracks = []
    for plugged in (False, True):
        clock = VirtualClock()
        rig = SimRig(SimRigSettings(**SMALL), seed=9, clock=clock, sleep=clock.sleep,
                     commanded_intensity=lambda: 0.6)
        if plugged:
            rig.intensity_of = lambda r_um: np.full(len(r_um), 0.6)
        track = []
        for _ in range(300):
            clock.sleep(0.5)
            rig.sync()
            track.append([*rig.state.r_um[0], rig.state.phi_rad[0], rig.state.psi_rad[0]])
        tracks.append(np.array(track))
    np.testing.assert_allclose(tracks[1], tracks[0], rtol=0, atol=1e-9)
    assert np.ptp(tracks[0][:, 0]) > 10.0  # it did swim


def test_settings_refuse_what_several_particles_cannot_do():
    with pytest.raises(ValueError, match="start_px places the one particle"):
        SimRigSettings(particles=3, start_px=(10.0, 10.0))
    with pytest.raises(ValueError, match="do not fit"):
        SimRigSettings(particles=5, width_px=64, height_px=64)
    with pytest.raises(ValueError, match="less than or equal to 500"):
        SimRigSettings(particles=501)
