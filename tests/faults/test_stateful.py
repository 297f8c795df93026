"""Whatever happens, no out-of-range command reaches the wire and the light is off unless running.

A hypothesis state machine drives the real drivers and Illumination against the simulated
instruments (virtual time) through arbitrary sequences of: arming, speeds (including NaN,
infinities, negative and huge values), injected faults, cleared faults, reconnects and stops.
"""

from __future__ import annotations

import re

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from navctl.hardware.aod import MPDSDeflector
from navctl.hardware.calibration import PropulsionCalibration
from navctl.hardware.errors import HardwareError
from navctl.hardware.illumination import Illumination, OpticalCalibration
from navctl.hardware.laser import CoboltLaser
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.devices import Fault, SimCobolt, SimMPDS, SimSerial

MAX_POWER_W = 0.25
CALIBRATION = PropulsionCalibration()
#: Faults under which a device still carries out the commands it receives.
OBEYS = {Fault.NONE, Fault.STALE, Fault.SLOW}
INJECTABLE = [f for f in Fault if f is not Fault.EMITTING]  # waking up emitting is at power-up

speeds = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 0.05, 0.2, 0.2000001, 1e9, -0.0, -1e-12]),
)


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
        for _, command in self.aod.commands:
            match = re.fullmatch(r"L\d+D(\S+)", command)
            if match:
                assert 0.0 <= float(match.group(1)) <= 22.0, command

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
