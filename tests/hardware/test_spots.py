"""Spot mode in hardware/: the planner (properties), the AOD map, the MPDS hop cycle on every
transport (virtual time in-process, real time through a pty), and the Illumination's spot
mode with its safe-off."""

from __future__ import annotations

import math
import re
import threading

import pytest
from hypothesis import given
from hypothesis import strategies as st

from navctl.hardware.aod import MPDSDeflector, MPDSScanner, wire_time_s
from navctl.hardware.calibration import AODCalibration
from navctl.hardware.errors import DeviceFaultError, HardwareError
from navctl.hardware.illumination import (
    Illumination,
    OpticalCalibration,
    SpotMode,
    SpotOptics,
    SpotTarget,
    max_spots,
    plan_spots,
)
from navctl.hardware.laser import CoboltLaser
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.devices import Fault, SimCobolt, SimMPDS, SimSerial
from navctl.sim_camera.spots import SimAOD
from tests.faults.spot_mode import moved_after_the_light_went_off

HOP = re.compile(r"L(\d)F([0-9.]+)")

# -- the planner --------------------------------------------------------------------------

requests = st.lists(st.one_of(st.just(0.0), st.floats(1e-4, 50.0)), min_size=1, max_size=40)
hops = st.floats(0.0, 0.01)
cycles = st.floats(0.05, 2.0)
peaks = st.floats(0.01, 1e4)
steps = st.one_of(st.just(0.0), st.floats(1e-3, 10.0))


@given(requests, hops, cycles, peaks, steps, st.floats(0.0, 0.02))
def test_the_plan_never_exceeds_the_laser_or_the_cycle(intensities, hop_s, cycle_s, max_peak,
                                                       step, confirm_s):
    n = sum(v > 0 for v in intensities)
    try:
        plan = plan_spots(intensities, max_peak_w_mm2=max_peak, hop_s=hop_s, cycle_s=cycle_s,
                          confirm_s=confirm_s, peak_step_w_mm2=step)
    except ValueError as exc:  # only when the hops alone do not fit
        assert (n + 1) * hop_s + confirm_s >= cycle_s, exc
        assert "spots do not fit" in str(exc)
        assert n > max_spots(hop_s=hop_s, cycle_s=cycle_s, confirm_s=confirm_s)
        return
    assert n <= max_spots(hop_s=hop_s, cycle_s=cycle_s, confirm_s=confirm_s)
    assert plan.peak_w_mm2 <= max_peak * (1 + 1e-12)  # never above the laser's maximum
    assert 0 < plan.scale <= 1.0
    busy = sum(plan.fractions) + plan.hops * hop_s / cycle_s + (confirm_s / cycle_s if n else 0)
    assert busy <= 1.0 + 1e-9  # the dwells, the hops and the confirmation fit in the cycle
    assert plan.park_s >= (confirm_s if n else 0.0) - 1e-9
    assert all(f >= 0 for f in plan.fractions)
    for request, got, f in zip(intensities, plan.achieved_w_mm2, plan.fractions, strict=True):
        assert got == pytest.approx(plan.scale * request, rel=1e-9, abs=1e-12)
        assert (f > 0) is (request > 0)
    if plan.scale < 1.0:  # cut only when even the maximum peak cannot deliver the set
        assert plan.peak_w_mm2 == pytest.approx(max_peak)
        available = 1 - (n + 1) * hop_s / cycle_s - confirm_s / cycle_s
        assert max_peak * available < sum(intensities) * (1 + 1e-9)


@given(st.floats(1e-3, 5.0), st.integers(1, 12), st.lists(st.floats(1e-3, 5.0), max_size=5),
       peaks, steps)
def test_equal_requests_get_equal_fractions(value, copies, others, max_peak, step):
    intensities = [value] * copies + others
    plan = plan_spots(intensities, max_peak_w_mm2=max_peak, hop_s=0.002, cycle_s=0.25,
                      confirm_s=0.01, peak_step_w_mm2=step)
    assert len(set(plan.fractions[:copies])) == 1


def test_a_set_that_fits_is_delivered_as_asked_at_the_least_peak():
    plan = plan_spots([0.4, 0.2, 0.0], max_peak_w_mm2=100.0, hop_s=0.004, cycle_s=0.25,
                      confirm_s=0.015)
    available = 1 - (3 * 0.004 + 0.015) / 0.25
    assert plan.scale == 1.0 and plan.achieved_w_mm2 == pytest.approx((0.4, 0.2, 0.0))
    assert plan.peak_w_mm2 == pytest.approx(0.6 / available)  # the dwells fill the cycle
    assert plan.park_s == pytest.approx(0.015) and plan.active == (0, 1)


def test_a_set_beyond_the_laser_is_scaled_and_says_by_how_much():
    plan = plan_spots([8.0, 4.0], max_peak_w_mm2=6.0, hop_s=0.0, cycle_s=0.25)
    assert plan.scale == pytest.approx(0.5) and plan.achieved_w_mm2 == pytest.approx((4.0, 2.0))
    assert sum(plan.fractions) == pytest.approx(1.0)


def test_the_power_step_rounds_the_peak_up_and_parks_the_rest():
    plan = plan_spots([0.3], max_peak_w_mm2=1e4, hop_s=0.004, cycle_s=0.25, confirm_s=0.015,
                      peak_step_w_mm2=3.6)
    assert plan.peak_w_mm2 == pytest.approx(3.6) and plan.scale == 1.0
    assert plan.fractions[0] == pytest.approx(0.3 / 3.6)
    assert plan.park_s == pytest.approx(0.25 - 0.25 * 0.3 / 3.6 - 2 * 0.004)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -0.1])
def test_bad_requests_are_refused(bad):
    with pytest.raises(ValueError, match=r"spot 1: intensity must be a finite number >= 0"):
        plan_spots([0.2, bad], max_peak_w_mm2=10.0, hop_s=0.004, cycle_s=0.25)


def test_too_many_spots_for_the_cycle_say_how_many_fit():
    fit = max_spots(hop_s=0.004, cycle_s=0.1)
    with pytest.raises(ValueError, match=rf"30 spots do not fit .* at most {fit} spots"):
        plan_spots([0.3] * 30, max_peak_w_mm2=10.0, hop_s=0.004, cycle_s=0.1, confirm_s=0.0)
    plan = plan_spots([0.3] * fit, max_peak_w_mm2=10.0, hop_s=0.004, cycle_s=0.1)
    assert plan.hops == fit + 1 and fit in (23, 24)  # 25 hops fill 0.1 s exactly: not one more
    with pytest.raises(ValueError, match="do not fit"):
        plan_spots([0.3] * (fit + 1), max_peak_w_mm2=10.0, hop_s=0.004, cycle_s=0.1)
    # ten spots at the MPDS's 57600 baud fit the default 0.25 s cycle many times over
    assert max_spots(hop_s=3.83e-3, cycle_s=0.25, confirm_s=16.8e-3) == 59


def test_nothing_requested_is_an_empty_plan():
    plan = plan_spots([0.0, 0.0], max_peak_w_mm2=10.0, hop_s=0.004, cycle_s=0.25)
    assert plan.active == () and plan.hops == 0 and plan.scale == 1.0


# -- the map -------------------------------------------------------------------------------

@given(st.floats(-500, 2000), st.floats(-500, 2000))
def test_the_map_and_its_inverse_agree(x, y):
    cal = SimAOD(px_per_mhz=((40.0, 3.0), (-2.0, 44.0))).calibration()
    f_x, f_y = cal.frequencies_mhz(x, y)
    back = cal.position_px(f_x, f_y)
    assert float(back[0]) == pytest.approx(x, abs=1e-6)
    assert float(back[1]) == pytest.approx(y, abs=1e-6)


def test_a_singular_map_is_refused():
    with pytest.raises(ValueError, match="singular"):
        AODCalibration(x_px=(0.0, 1.0, 2.0), y_px=(0.0, 2.0, 4.0))


# -- the hop cycle on every transport ----------------------------------------------------------

def hops_of(device: SimMPDS, since: int = 0) -> list[tuple[float, float]]:
    """The (f_x, f_y) pairs the device received, in order."""
    pairs, pending = [], None
    for _, command in device.commands[since:]:
        match = HOP.fullmatch(command)
        if match and match.group(1) == "1":
            pending = float(match.group(2))
        elif match and pending is not None:
            pairs.append((pending, float(match.group(2))))
            pending = None
    return pairs


SPOTS = [(80.0 + i, 100.0 - i) for i in range(5)]


@pytest.mark.parametrize("reply", ["none", "empty", "echo"])
def test_the_cycle_hops_without_status_reads_and_is_confirmed_once(link_factory, reply):
    link = link_factory(SimMPDS, sim_reply=reply)
    aod = MPDSDeflector(link.port)
    threaded = link.kind == "pty"
    scanner = MPDSScanner(aod, threaded=threaded, clock=link.clock)
    sent = len(link.device.commands)
    scanner.set_spots(SPOTS, [0.002] * len(SPOTS))
    assert scanner.wait_first_cycle(2.0)
    status = scanner.confirm()  # one q + S, in the first slot
    assert status[1].on and status[2].on and status[1].frequency_mhz == SPOTS[0][0]
    pairs = hops_of(link.device, sent)
    assert pairs[0] == SPOTS[0]  # pre-positioned at the first spot, before RF on
    assert pairs[1:len(SPOTS) + 1] == SPOTS  # then the cycle
    assert set(pairs) == set(SPOTS)
    commands = [c for _, c in link.device.commands[sent:]]
    reads = [c for c in commands if c == "S"]
    # a status read to find the frequencies to restore, one for the pre-positioning, one for
    # RF on, one confirmation: never one per hop
    assert len(reads) == 4 and len(pairs) >= len(SPOTS)
    scanner.stop()
    assert link.device.rf_on == {1: False, 2: False}
    assert link.device.frequency_mhz == {1: 95.0, 2: 95.0}  # the homogeneous mode's, restored
    aod.close()


class CycleInVirtualTime:
    """A threaded cycle on the in-process driver, the thread advancing a virtual clock
    itself: the schedule it keeps is exact and can be checked to the nanosecond. ``then``
    is called at every wait of the thread with the number of the cycle's hops the driver
    has received (to inject something); ``enough`` is set once ``cycles`` full cycles
    were received."""

    def __init__(self, cycles: int = 4, then=None) -> None:
        self.clock = VirtualClock()
        self.device = SimMPDS(self.clock)
        self.aod = MPDSDeflector(SimSerial(self.device, self.clock, self.clock.sleep))
        self.enough = threading.Event()
        self.cycles, self.then = cycles, then
        self.scanner = MPDSScanner(self.aod, clock=self.clock, sleep=self.sleep)

    def sleep(self, seconds: float) -> None:
        self.clock.sleep(seconds)
        received = len(hops_of(self.device))
        if self.then is not None:
            self.then(received)
        if received >= 1 + self.cycles * 3:  # the pre-positioning, then the cycles
            self.enough.set()


def test_a_threaded_cycle_keeps_its_deadline_schedule_and_halts():
    run = CycleInVirtualTime()
    dwell = [0.004, 0.006, 0.010]
    run.scanner.set_spots(SPOTS[:3], dwell)
    assert run.enough.wait(10.0)
    run.scanner.halt()
    assert run.scanner.slots == () and run.scanner._thread is None  # joined: nothing more
    received = [(t, c) for t, c in run.device.commands if c.startswith("L1F")][1:]
    t0 = received[0][0]
    period = sum(dwell) + 3 * run.scanner.hop_s
    for k, (t, command) in enumerate(received):  # every hop at its deadline, in order
        cycle, slot = divmod(k, 3)
        due = t0 + cycle * period + sum(run.scanner.hop_s + d for d in dwell[:slot])
        assert t == pytest.approx(due, abs=1e-9), k
        assert command == f"L1F{SPOTS[slot][0]:.3f}"
    assert len(received) >= 4 * 3


def test_a_slow_hop_shortens_the_next_dwell_never_the_cycle():
    run = CycleInVirtualTime()
    write = run.aod.io.port.write
    writes = {"n": 0}

    def slow_second_hop(data: bytes) -> int:
        if b"L1F" in data and b"L2F" in data:  # a hop (both commands in one write)
            writes["n"] += 1
            if writes["n"] == 2:  # the cycle's second
                run.clock.sleep(0.003)  # 3 ms on the wire instead of 0
        return write(data)

    run.aod.io.port.write = slow_second_hop
    dwell = [0.004, 0.006, 0.010]
    run.scanner.set_spots(SPOTS[:3], dwell)
    assert run.enough.wait(10.0)
    run.scanner.halt()
    times = [t for t, c in run.device.commands if c.startswith("L1F")][1:]
    hop = run.scanner.hop_s
    assert times[1] - times[0] == pytest.approx(hop + dwell[0] + 0.003, abs=1e-9)  # late
    assert times[2] - times[0] == pytest.approx(2 * hop + dwell[0] + dwell[1], abs=1e-9)
    assert times[3] - times[0] == pytest.approx(3 * hop + sum(dwell), abs=1e-9)  # on time


def test_a_hop_that_fails_ends_the_cycle_and_the_confirmation_says_why():
    def disconnect(received: int) -> None:
        if received >= 1 + 2 * 3:  # two cycles, then the port goes away
            run.device.set_fault(Fault.DISCONNECT)

    run = CycleInVirtualTime(cycles=100, then=disconnect)
    run.scanner.set_spots(SPOTS, [0.002] * len(SPOTS))
    with pytest.raises(HardwareError, match=r"the spot cycle stopped: .*disconnected"):
        run.scanner.confirm()  # waiting for the next park, or the failure: it raises
    assert not run.aod.replies_trusted
    run.scanner.halt()
    assert not any(t.name == "AOD spot cycle" and t.is_alive() for t in threading.enumerate())


@pytest.mark.parametrize("bad", [(60.0, 95.0), (95.0, 130.0), (math.nan, 95.0)])
def test_a_spot_outside_the_range_is_refused_before_anything_is_sent(bad):
    clock = VirtualClock()
    device = SimMPDS(clock)
    aod = MPDSDeflector(SimSerial(device, clock, clock.sleep))
    scanner = MPDSScanner(aod, threaded=True, clock=clock)
    sent = len(device.commands)
    with pytest.raises(ValueError, match=r"spot 1: f_[xy] must be in \[70.0, 120.0\] MHz"):
        scanner.set_spots([(90.0, 90.0), bad], [0.01, 0.01])
    with pytest.raises(ValueError, match=r"spot 0: dwell must be a finite number >= 0"):
        scanner.set_spots([(90.0, 90.0)], [-1.0])
    assert len(device.commands) == sent and scanner._thread is None


@pytest.mark.parametrize("fault", [Fault.SILENCE, Fault.GARBAGE, Fault.SYNTAX, Fault.STALE])
def test_a_driver_that_stops_answering_fails_the_confirmation(link_factory, fault):
    link = link_factory(SimMPDS)
    aod = MPDSDeflector(link.port)
    scanner = MPDSScanner(aod, threaded=link.kind == "pty", clock=link.clock)
    scanner.set_spots(SPOTS, [0.001] * len(SPOTS))
    link.device.set_fault(fault, delay_s=1.0)
    with pytest.raises(HardwareError):
        scanner.confirm()
    scanner.halt()
    assert not aod.replies_trusted  # its read-backs are no confirmation from now on
    aod.io.close()


def test_a_driver_whose_rf_went_off_by_itself_fails_the_confirmation():
    clock = VirtualClock()
    device = SimMPDS(clock)
    aod = MPDSDeflector(SimSerial(device, clock, clock.sleep))
    scanner = MPDSScanner(aod, threaded=False, clock=clock)
    scanner.set_spots(SPOTS, [0.01] * len(SPOTS))
    device.rf_on[2] = False
    with pytest.raises(DeviceFaultError, match=r"channel\(s\) \[2\] are off in spot mode"):
        scanner.confirm()


def test_the_hop_time_is_the_access_time_plus_two_commands_on_the_wire():
    clock = VirtualClock()
    aod = MPDSDeflector(SimSerial(SimMPDS(clock), clock, clock.sleep))
    scanner = MPDSScanner(aod, baudrate=57600, threaded=False, clock=clock)
    assert scanner.hop_s == pytest.approx(10e-6 + wire_time_s(22, 57600))  # "L1F120.000\r" x 2
    assert scanner.hop_s == pytest.approx(3.83e-3, abs=1e-5)
    assert 0.010 < scanner.confirm_s < 0.020


# -- the illumination in spot mode ------------------------------------------------------------

OPTICS = OpticalCalibration(field_area_mm2=0.1209, transmission=0.5)


@pytest.fixture
def spot_rig():
    clock = VirtualClock()
    laser_dev, aod_dev = SimCobolt(clock), SimMPDS(clock)
    laser = CoboltLaser(SimSerial(laser_dev, clock, clock.sleep), max_power_w=0.25)
    aod = MPDSDeflector(SimSerial(aod_dev, clock, clock.sleep))
    light = Illumination(laser, aod, OPTICS, max_intensity_w_mm2=0.68)
    scanner = MPDSScanner(aod, threaded=False, clock=clock)
    light.enable_spots(SpotMode(scanner, SimAOD().calibration()))
    return light, laser_dev, aod_dev, scanner


TARGETS = [SpotTarget(100.0 + 30 * i, 200.0, 0.3 + 0.035 * i) for i in range(10)]


def test_a_spot_set_becomes_a_cycle_a_laser_power_and_a_plan(spot_rig):
    light, laser_dev, aod_dev, scanner = spot_rig
    light.arm()
    plan = light.set_spots(TARGETS)
    assert plan.scale == 1.0 and plan.achieved_w_mm2 == pytest.approx(
        [t.intensity_w_mm2 for t in TARGETS])
    spot = SpotOptics()
    assert laser_dev.power_w == pytest.approx(spot.power_w(plan.peak_w_mm2, 0.5), abs=1e-9)
    assert laser_dev.emitting and aod_dev.all_on
    truth = SimAOD().calibration()
    (park_fx, park_fy), park_s = scanner.slots[0]
    assert [float(v) for v in truth.position_px(park_fx, park_fy)] == pytest.approx([-50, -50])
    assert park_s == pytest.approx(plan.park_s)
    for ((f_x, f_y), dwell), target, d in zip(scanner.slots[1:], TARGETS, plan.dwell_s,
                                              strict=True):
        x, y = truth.position_px(f_x, f_y)
        assert (float(x), float(y)) == pytest.approx((target.x_px, target.y_px), abs=1e-6)
        assert dwell == pytest.approx(d)
    light.check()  # the once-a-tick confirmation
    report = light.safe_off()
    assert report.confirmed and not laser_dev.emitting and not any(aod_dev.rf_on.values())
    assert scanner.slots == ()


def test_a_spot_set_is_checked_before_any_device_changes(spot_rig):
    light, laser_dev, aod_dev, _ = spot_rig
    light.arm()
    before = (len(laser_dev.commands), len(aod_dev.commands))
    for bad in ([SpotTarget(10.0, 10.0, math.nan)], [SpotTarget(math.inf, 10.0, 0.3)],
                [SpotTarget(5000.0, 10.0, 0.3)]):  # the last: beyond the AOD's range
        with pytest.raises(ValueError):
            light.set_spots(bad)
    assert (len(laser_dev.commands), len(aod_dev.commands)) == before


def test_requests_above_the_maximum_are_clamped_and_zero_blanks(spot_rig):
    light, _, aod_dev, scanner = spot_rig
    light.arm()
    plan = light.set_spots([SpotTarget(100.0, 100.0, 5.0), SpotTarget(150.0, 100.0, 0.34)])
    assert plan.requested_w_mm2 == (0.68, 0.34)
    plan = light.set_spots([SpotTarget(100.0, 100.0, 0.0)])
    assert plan.active == () and not any(aod_dev.rf_on.values()) and scanner.slots == ()
    assert aod_dev.frequency_mhz == {1: 95.0, 2: 95.0}


def test_from_spot_mode_back_to_the_scanned_field(spot_rig):
    light, laser_dev, aod_dev, scanner = spot_rig
    light.arm()
    light.set_spots(TARGETS[:3])
    light.set_intensity_w_mm2(0.5)
    assert scanner.slots == () and aod_dev.all_on
    assert aod_dev.frequency_mhz == {1: 95.0, 2: 95.0}
    assert laser_dev.power_w == pytest.approx(0.5 * 0.1209 / 0.5, abs=1e-4)
    light.check()


def test_spot_mode_needs_enabling_and_arming():
    clock = VirtualClock()
    laser = CoboltLaser(SimSerial(SimCobolt(clock), clock, clock.sleep), max_power_w=0.25)
    aod = MPDSDeflector(SimSerial(SimMPDS(clock), clock, clock.sleep))
    light = Illumination(laser, aod, OPTICS, max_intensity_w_mm2=0.68)
    with pytest.raises(HardwareError, match="not enabled"):
        light.set_spots(TARGETS)
    light.enable_spots(SpotMode(MPDSScanner(aod, threaded=False, clock=clock),
                                SimAOD().calibration()))
    with pytest.raises(HardwareError, match="not armed"):
        light.set_spots(TARGETS)


@pytest.mark.parametrize("reply", ["none", "empty", "echo"])
def test_the_safe_off_in_spot_mode_halts_the_cycle_rf_off_laser_off_read_back(link_factory,
                                                                              reply):
    laser_link = link_factory(SimCobolt)
    aod_link = link_factory(SimMPDS, sim_reply=reply)
    laser = CoboltLaser(laser_link.port, max_power_w=0.25)
    aod = MPDSDeflector(aod_link.port)
    light = Illumination(laser, aod, OPTICS, max_intensity_w_mm2=0.68)
    threaded = aod_link.kind == "pty"
    scanner = MPDSScanner(aod, threaded=threaded, clock=aod_link.clock)
    light.enable_spots(SpotMode(scanner, SimAOD().calibration()))
    light.arm()
    light.set_spots(TARGETS)
    light.check()
    assert scanner.wait_first_cycle(5.0)  # the whole cycle was sent at least once
    report = light.safe_off()
    assert report.confirmed, report.errors
    assert not laser_link.device.emitting and not any(aod_link.device.rf_on.values())
    # the cycle's thread is gone, and after the RF off the only frequencies the driver got
    # put it back where it was (the read-backs came after them: nothing is still in flight)
    assert not any(t.name == "AOD spot cycle" and t.is_alive() for t in threading.enumerate())
    assert not moved_after_the_light_went_off(aod_link.device)
    assert aod_link.device.frequency_mhz == {1: 95.0, 2: 95.0}
    assert len(hops_of(aod_link.device)) >= len(TARGETS) + 2
    laser.close()
    aod.close()


def test_a_safe_off_that_cannot_confirm_the_aod_off_leaves_its_frequencies_alone(spot_rig):
    light, laser_dev, aod_dev, _ = spot_rig
    light.arm()
    light.set_spots(TARGETS[:2])
    aod_dev.set_fault(Fault.SILENCE)
    sent = len(aod_dev.commands)
    report = light.safe_off()
    assert report.aod_rf_off is None and report.laser_off is True and not laser_dev.emitting
    assert not [c for _, c in aod_dev.commands[sent:] if "F" in c]  # no restore attempted


def test_after_a_safe_off_spot_mode_arms_again_with_rf_confirmed_on(spot_rig):
    light, laser_dev, aod_dev, _ = spot_rig
    light.arm()
    light.set_spots(TARGETS[:2])
    assert light.safe_off().confirmed and not any(aod_dev.rf_on.values())
    light.arm()
    light.set_spots(TARGETS[:2])
    assert aod_dev.all_on and laser_dev.emitting
    light.check()
