"""Whatever happens, no out-of-range command reaches the wire and the light is off unless running.

A hypothesis state machine drives the real drivers and Illumination against the simulated
instruments (virtual time) through arbitrary sequences of: arming, speeds (including NaN,
infinities, negative and huge values), spot sets (spot mode: positions anywhere, NaN and
infinite ones too, any intensities), injected faults, cleared faults, reconnects and stops.
"""

from __future__ import annotations

import re

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from navctl.hardware.aod import FREQUENCY_RANGE_MHZ, MPDSDeflector, MPDSScanner
from navctl.hardware.calibration import PropulsionCalibration
from navctl.hardware.errors import HardwareError
from navctl.hardware.illumination import Illumination, OpticalCalibration, SpotMode, SpotTarget
from navctl.hardware.laser import CoboltLaser
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.devices import Fault, SimCobolt, SimMPDS, SimSerial
from navctl.sim_camera.spots import SimAOD

MAX_POWER_W = 0.25
CALIBRATION = PropulsionCalibration()
#: Faults under which a device still carries out the commands it receives.
OBEYS = {Fault.NONE, Fault.STALE, Fault.SLOW}
INJECTABLE = [f for f in Fault if f is not Fault.EMITTING]  # waking up emitting is at power-up

speeds = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 0.05, 0.2, 0.2000001, 1e9, -0.0, -1e-12]),
)
#: a spot of a spot set: mostly sound (in or near the field, a speed the loop could ask for),
#: sometimes anything at all
sound_spot = st.tuples(st.floats(-200.0, 1500.0), st.floats(-200.0, 1300.0),
                       st.one_of(st.just(0.0), st.floats(0.0, 0.3)))
any_spot = st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                     st.floats(allow_nan=True, allow_infinity=True), speeds)
spot_sets = st.one_of(st.lists(sound_spot, max_size=12),
                      st.lists(st.one_of(sound_spot, any_spot), max_size=4))


class IlluminationMachine(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.clock = VirtualClock()
        self.laser = SimCobolt(self.clock)
        self.aod = SimMPDS(self.clock)
        self.light: Illumination | None = None
        self.running = False
        self.obeyed_at_stop = (True, True)
        self.connect()

    def connect(self) -> None:
        """Connect as navctl does: the connect sequence itself switches each device off, so
        it counts as a switch-off that each device did or did not obey."""
        self.light = None
        try:
            laser = CoboltLaser(SimSerial(self.laser, self.clock, self.clock.sleep), MAX_POWER_W)
        except HardwareError:
            self.obeyed_at_stop = (False, self.obeyed_at_stop[1])
            return
        try:
            aod = MPDSDeflector(SimSerial(self.aod, self.clock, self.clock.sleep))
        except HardwareError:
            laser.close()
            self.obeyed_at_stop = (True, False)
            return
        self.light = Illumination(laser, aod, OpticalCalibration(),
                                  CALIBRATION.max_intensity_w_mm2)
        self.light.enable_spots(SpotMode(MPDSScanner(aod, threaded=False, clock=self.clock),
                                         SimAOD().calibration()))

    def stop_safely(self) -> None:
        """What the loop does on any way out: safe-off (if navctl holds the devices at all;
        without a connection it can send nothing, and the last switch-off stands)."""
        if self.light is not None:
            self.obeyed_at_stop = (self.laser.fault in OBEYS, self.aod.fault in OBEYS)
            self.light.safe_off()
        self.running = False

    @rule()
    def start(self) -> None:
        if self.light is None or self.running:
            return
        try:
            self.light.arm()
            self.running = True
        except HardwareError:
            self.stop_safely()

    @precondition(lambda self: self.running)
    @rule(speed=speeds)
    def tick(self, speed: float) -> None:
        assert self.light is not None
        try:
            intensity = float(CALIBRATION.intensity_w_mm2(speed))
        except ValueError:  # NaN, infinite or negative speed: a FAULT
            self.stop_safely()
            return
        try:
            self.light.set_intensity_w_mm2(intensity)
            self.light.check()
        except HardwareError:
            self.stop_safely()

    @rule(spots=spot_sets)
    def spot_tick(self, spots: list[tuple[float, float, float]]) -> None:
        """A tick in spot mode (armed first when the run is not running): a spot set (speeds
        become intensities, as the loop's do), then the once-a-tick check."""
        self.start()
        if not self.running:
            return
        assert self.light is not None
        try:
            targets = [SpotTarget(x, y, float(CALIBRATION.intensity_w_mm2(v)))
                       for x, y, v in spots]
            self.light.set_spots(targets)
            self.light.check()
        except (ValueError, HardwareError):  # refused before the wire, or a device: a FAULT
            self.stop_safely()

    @rule(device=st.sampled_from(["laser", "aod"]), fault=st.sampled_from(INJECTABLE))
    def inject(self, device: str, fault: Fault) -> None:
        (self.laser if device == "laser" else self.aod).set_fault(fault, delay_s=1.0)

    @rule()
    def clear_faults(self) -> None:
        self.laser.set_fault(Fault.NONE)
        self.aod.set_fault(Fault.NONE)

    @rule()
    def reconnect(self) -> None:
        if self.running:
            self.stop_safely()
        self.connect()

    @rule()
    def stop(self) -> None:
        self.stop_safely()

    @invariant()
    def nothing_out_of_range_reaches_the_wire(self) -> None:
        for _, command in self.laser.commands:
            match = re.fullmatch(r"p\s+(\S+)", command)
            if match:
                assert 0.0 <= float(match.group(1)) <= MAX_POWER_W, command
            assert command != "@cob1"
        low, high = FREQUENCY_RANGE_MHZ
        for _, command in self.aod.commands:
            match = re.fullmatch(r"L\d+D(\S+)", command)
            if match:
                assert 0.0 <= float(match.group(1)) <= 22.0, command
            match = re.fullmatch(r"L\d+F(\S+)", command)
            if match:  # a hop or a restored centre frequency: within the deflectors' band
                assert low <= float(match.group(1)) <= high, command

    @invariant()
    def no_light_unless_running(self) -> None:
        if self.running:
            return
        laser_obeyed, aod_obeyed = self.obeyed_at_stop
        if laser_obeyed:
            assert not self.laser.emitting, "the laser is on while not running"
        if laser_obeyed or aod_obeyed:
            assert not (self.laser.emitting and self.aod.all_on), "light reaches the sample"


IlluminationMachine.TestCase.settings = settings(max_examples=60, stateful_step_count=30,
                                                 deadline=None)
TestIllumination = IlluminationMachine.TestCase
