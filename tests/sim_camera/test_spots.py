"""Spot mode on the simulated rig: the light of a spot cycle at each particle, the particle it
drives, and the camera that shows the beam spot."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from navctl.hardware.aod import MPDSDeflector, MPDSScanner
from navctl.hardware.illumination import (
    Illumination,
    OpticalCalibration,
    SpotMode,
    SpotOptics,
    SpotTarget,
)
from navctl.hardware.laser import CoboltLaser
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.rig import SimRig, SimRigSettings
from navctl.sim_camera.spots import SimAOD, SpotCamera, SpotLight, add_spot, spot_intensities

PIXEL_UM = 0.305


def test_each_particle_gets_the_fractions_of_the_spots_it_is_inside():
    spots = [(10.0, 10.0), (40.0, 10.0), (41.0, 12.0)]  # the last two overlap
    fractions = [0.2, 0.1, 0.3]
    positions = [(10.5, 9.0), (40.5, 11.0), (100.0, 100.0), (10.0, 16.9)]
    got = spot_intensities(positions, spots, fractions, peak_w_mm2=5.0, radius_px=7.0)
    np.testing.assert_allclose(got, [5.0 * 0.2, 5.0 * (0.1 + 0.3), 0.0, 5.0 * 0.2])
    edge = spot_intensities([(10.0, 17.01)], spots, fractions, 5.0, 7.0)
    assert edge[0] == 0.0  # just outside the top hat


@given(st.lists(st.tuples(st.floats(0, 200), st.floats(0, 200)), min_size=1, max_size=12),
       st.floats(0.1, 50.0), st.floats(0.5, 20.0))
def test_no_particle_ever_gets_more_than_the_peak(spots, peak, radius):
    fractions = np.full(len(spots), 1.0 / len(spots))
    rng = np.random.default_rng(len(spots))
    positions = rng.uniform(0, 200, (50, 2))
    got = spot_intensities(positions, spots, fractions, peak, radius)
    assert np.all(got >= 0) and np.all(got <= peak * (1 + 1e-12))


def test_fractions_beyond_the_cycle_are_refused():
    with pytest.raises(ValueError, match="sum to at most 1"):
        spot_intensities([(0.0, 0.0)], [(0.0, 0.0), (1.0, 1.0)], [0.7, 0.5], 1.0, 2.0)


def spot_rig(**settings):
    clock = VirtualClock()
    rig = SimRig(SimRigSettings(width_px=256, height_px=192, **settings), seed=3, clock=clock,
                 sleep=clock.sleep)
    laser = CoboltLaser(rig.laser_port(), 0.25)
    aod = MPDSDeflector(rig.aod_port())
    light = Illumination(laser, aod, OpticalCalibration(), 0.68, before_change=rig.sync)
    scanner = MPDSScanner(aod, threaded=False, clock=clock)
    truth = SimAOD()
    light.enable_spots(SpotMode(scanner, truth.calibration()))
    spot_light = SpotLight(rig.laser, rig.aod, scanner, rig.settings.optics, PIXEL_UM, truth)
    return rig, light, spot_light, clock


def test_the_light_of_a_cycle_is_what_the_plan_promised_where_the_spots_are():
    rig, light, spot_light, _ = spot_rig()
    light.arm()
    targets = [SpotTarget(50.0 + 20 * i, 80.0, 0.3 + 0.04 * i) for i in range(10)]
    plan = light.set_spots(targets)
    got = spot_light.intensity_of([(t.x_px, t.y_px) for t in targets])
    np.testing.assert_allclose(got, plan.achieved_w_mm2, rtol=1e-6)  # the laser as set
    np.testing.assert_allclose(got, [t.intensity_w_mm2 for t in targets], rtol=1e-6)
    # between the spots (farther than the radius, 6.9 px, from each) there is no light
    between = spot_light.intensity_of([(60.0, 80.0), (50.0, 90.0)])
    np.testing.assert_array_equal(between, [0.0, 0.0])
    rig.laser.set_fault("interlock")  # the laser stopped: no light, whatever was commanded
    assert spot_light.intensity_of([(50.0, 80.0)])[0] == 0.0


def test_without_a_cycle_the_light_is_the_scanned_fields():
    rig, light, spot_light, _ = spot_rig()
    light.arm()
    light.set_intensity_w_mm2(0.5)
    assert spot_light.intensity_of([(10.0, 10.0)])[0] == pytest.approx(rig.intensity_w_mm2())
    light.set_intensity_w_mm2(0.0)
    assert spot_light.intensity_of([(10.0, 10.0)])[0] == 0.0


def test_a_spot_on_the_particle_drives_it_and_one_beside_it_does_not():
    speeds = {}
    for offset in (0.0, 12.0):  # on it, and 12 px (3.7 µm) beside it: outside the 2.1 µm spot
        rig, light, spot_light, clock = spot_rig(d_t_um2_s=0.0, d_r_1_s=0.0)
        rig.commanded_intensity = lambda rig=rig, sl=spot_light: float(
            sl.intensity_of(rig.position_px)[0])
        light.arm()
        x0, y0 = rig.position_px
        light.set_spots([SpotTarget(x0 + offset, y0, 0.68)])
        clock.sleep(20.0)
        rig.sync()
        speeds[offset] = (rig.position_px[0] - x0) * PIXEL_UM / 20.0
    # the model's step is sqrt(2) v dt along p (physics.advance), v = 0.2 µm/s at 0.68 W/mm²
    assert speeds[0.0] == pytest.approx(math.sqrt(2) * rig.truth.speed_um_s(0.68), rel=1e-6)
    assert speeds[12.0] == 0.0


def test_the_camera_shows_the_spot_where_the_true_map_puts_the_frequencies():
    rig, light, _, _ = spot_rig()
    truth = SimAOD()
    camera = SpotCamera(rig.camera(), rig.laser, rig.aod, truth)
    camera.camera.open()
    dark = camera.grab().image.astype(float)
    assert camera.spot_px() is None  # blanked: no spot
    light.arm()
    light.set_intensity_w_mm2(OpticalCalibration().intensity_w_mm2(0.001))  # 1 mW, RF on
    f_x, f_y = (round(float(f), 3) for f in truth.calibration().frequencies_mhz(120.3, 90.6))
    light.deflector.set_frequencies_mhz({1: f_x, 2: f_y})
    x, y = (float(v) for v in truth.position_px(f_x, f_y))
    assert camera.spot_px() == pytest.approx((x, y))
    lit = camera.grab().image.astype(float)
    diff = lit - dark
    row, col = np.unravel_index(np.argmax(diff), diff.shape)
    assert math.hypot(col - x, row - y) <= 1.5
    assert diff[row, col] > 25  # 40 DN a mW, less the noise


def test_a_spot_off_the_image_leaves_it_alone_and_clips_at_the_sensor():
    image = np.full((20, 30), 240, np.uint8)
    np.testing.assert_array_equal(add_spot(image, (-40.0, 5.0), 2.0, 50.0), image)
    bright = add_spot(image, (15.0, 10.0), 2.0, 50.0)
    assert bright.max() == 255 and bright.dtype == np.uint8
    deep = add_spot(np.full((20, 30), 100 * 256, np.uint16), (15.0, 10.0), 2.0, 50.0)
    assert deep[10, 15] == 150 * 256  # 16 bits: the 8-bit levels times 256


def test_the_default_spot_optics_match_the_simulated_spot():
    assert SpotOptics().spot_radius_um == SimAOD().spot_radius_um == 2.1
