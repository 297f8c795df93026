"""Illumination: intensity to laser power and blanking, the clamp, refusals and safe-off."""

from __future__ import annotations

import math

import pytest

from navctl.hardware.aod import MPDSDeflector
from navctl.hardware.errors import ConfigError, HardwareError
from navctl.hardware.illumination import Illumination, OpticalCalibration
from navctl.hardware.laser import CoboltLaser
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.devices import Fault, SimCobolt, SimMPDS, SimSerial

OPTICS = OpticalCalibration(field_area_mm2=0.1209, transmission=0.5)


@pytest.fixture
def rig():
    clock = VirtualClock()
    laser_dev, aod_dev = SimCobolt(clock), SimMPDS(clock)
    laser = CoboltLaser(SimSerial(laser_dev, clock, clock.sleep), max_power_w=0.25)
    aod = MPDSDeflector(SimSerial(aod_dev, clock, clock.sleep))
    light = Illumination(laser, aod, OPTICS, max_intensity_w_mm2=0.68)
    return light, laser_dev, aod_dev


def test_arming_turns_emission_on_with_the_beam_blanked(rig):
    light, laser_dev, aod_dev = rig
    light.arm()
    assert laser_dev.emitting and laser_dev.power_w == 0.0 and not any(aod_dev.rf_on.values())


def test_intensity_becomes_laser_power_and_zero_blanks(rig):
    light, laser_dev, aod_dev = rig
    light.arm()
    assert light.set_intensity_w_mm2(0.5) == 0.5
    assert laser_dev.power_w == pytest.approx(0.5 * 0.1209 / 0.5, abs=1e-4)
    assert aod_dev.all_on
    light.set_intensity_w_mm2(0.0)
    assert not any(aod_dev.rf_on.values()) and laser_dev.emitting  # blanked, not switched off
    assert light.intensity_w_mm2 == 0.0


def test_intensity_above_the_maximum_is_clamped(rig):
    light, laser_dev, _ = rig
    light.arm()
    assert light.set_intensity_w_mm2(3.0) == 0.68
    assert laser_dev.power_w == pytest.approx(0.68 * 0.1209 / 0.5, abs=1e-4)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -0.1])
def test_bad_intensities_are_refused_before_any_device_sees_them(rig, bad):
    light, laser_dev, aod_dev = rig
    light.arm()
    before = (len(laser_dev.commands), len(aod_dev.commands))
    with pytest.raises(ValueError, match="finite number >= 0"):
        light.set_intensity_w_mm2(bad)
    assert (len(laser_dev.commands), len(aod_dev.commands)) == before


def test_no_light_before_arming(rig):
    light, _, _ = rig
    with pytest.raises(HardwareError, match="not armed"):
        light.set_intensity_w_mm2(0.5)


def test_unchanged_settings_are_not_sent_again(rig):
    light, laser_dev, aod_dev = rig
    light.arm()
    light.set_intensity_w_mm2(0.68)
    sent = (len(laser_dev.commands), len(aod_dev.commands))
    light.set_intensity_w_mm2(0.68)
    assert (len(laser_dev.commands), len(aod_dev.commands)) == sent


class TickClock(VirtualClock):
    """A virtual clock that also ticks 1 µs at every reading: a strict order of events."""

    def __call__(self) -> float:
        self.now_s += 1e-6
        return self.now_s


def test_safe_off_blanks_first_then_switches_the_laser_off_and_reads_both_back():
    clock = TickClock()
    laser_dev, aod_dev = SimCobolt(clock), SimMPDS(clock)
    light = Illumination(CoboltLaser(SimSerial(laser_dev, clock, clock.sleep), 0.25),
                         MPDSDeflector(SimSerial(aod_dev, clock, clock.sleep)), OPTICS, 0.68)
    light.arm()
    light.set_intensity_w_mm2(0.68)
    start = clock()
    report = light.safe_off()
    assert report.confirmed and not report.errors
    assert not laser_dev.emitting and not any(aod_dev.rf_on.values())
    aod = [(t, c) for t, c in aod_dev.commands if t > start]
    laser = [(t, c) for t, c in laser_dev.commands if t > start]
    rf_off = [t for t, c in aod if c in ("L1O0", "L2O0")]
    laser_off = [t for t, c in laser if c == "l0"]
    assert len(rf_off) == 2 and len(laser_off) == 1
    assert max(rf_off) < laser_off[0]  # blanked before the laser goes off
    assert [c for _, c in laser][-1] == "l?" and [c for _, c in aod][-1] == "S"  # read back


def test_safe_off_still_blanks_when_the_laser_is_gone(rig):
    light, laser_dev, aod_dev = rig
    light.arm()
    light.set_intensity_w_mm2(0.68)
    laser_dev.set_fault(Fault.DISCONNECT)
    report = light.safe_off()
    assert not any(aod_dev.rf_on.values()) and report.aod_rf_off is True
    assert report.laser_off is None and not report.confirmed
    assert any("laser" in e for e in report.errors)


def test_safe_off_still_switches_the_laser_off_when_the_aod_is_silent(rig):
    light, laser_dev, aod_dev = rig
    light.arm()
    light.set_intensity_w_mm2(0.68)
    aod_dev.set_fault(Fault.SILENCE)
    report = light.safe_off()
    assert not laser_dev.emitting and report.laser_off is True
    assert report.aod_rf_off is None and len(report.errors) == 3
    assert [e.split(":")[0] for e in report.errors] == ["AOD RF off", "AOD read-back", "AOD"]
    assert "not a confirmation" in report.errors[2]


def test_a_maximum_intensity_the_laser_cannot_deliver_is_refused():
    clock = VirtualClock()
    laser = CoboltLaser(SimSerial(SimCobolt(clock), clock, clock.sleep), max_power_w=0.1)
    aod = MPDSDeflector(SimSerial(SimMPDS(clock), clock, clock.sleep))
    with pytest.raises(ConfigError, match=r"needs 0\.1644 W of laser power"):
        Illumination(laser, aod, OPTICS, max_intensity_w_mm2=0.68)
