"""The Cobolt-compatible laser driver, run against the simulated laser on every transport."""

from __future__ import annotations

import math

import pytest

from navctl.hardware.errors import (
    ConfigError,
    DeviceFaultError,
    DeviceReplyError,
    DeviceTimeoutError,
    HardwareError,
    PortError,
)
from navctl.hardware.laser import CoboltLaser
from navctl.hardware.serial_port import SerialSettings, open_port
from navctl.sim_camera.devices import Fault, SimCobolt
from tests.hardware.conftest import TIMEOUT_S


def commands(link) -> list[str]:
    return [c for _, c in link.device.commands]


def test_off_at_connect_even_when_it_woke_up_emitting(link_factory):
    link = link_factory(SimCobolt, sim_fault="emitting")
    assert link.device.emitting
    laser = CoboltLaser(link.port, max_power_w=0.25)
    assert not link.device.emitting and link.device.power_w == 0.0
    assert commands(link)[:4] == ["@cobas 0", "l0", "p 0", "l?"]
    assert "@cob1" not in commands(link)
    laser.close()


def test_power_is_set_read_back_and_clamped(link_factory):
    link = link_factory(SimCobolt)
    laser = CoboltLaser(link.port, max_power_w=0.25)
    assert laser.set_power_w(0.1) == 0.1 and link.device.power_w == pytest.approx(0.1)
    assert laser.power_w() == pytest.approx(0.1)
    assert laser.set_power_w(5.0) == 0.25 and link.device.power_w == pytest.approx(0.25)
    assert "p 0.2500" in commands(link)
    laser.close()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, -0.01])
def test_nan_infinite_and_negative_never_reach_the_wire(link_factory, bad):
    link = link_factory(SimCobolt)
    laser = CoboltLaser(link.port, max_power_w=0.25)
    sent = len(link.device.commands)
    with pytest.raises(ValueError, match="finite number >= 0"):
        laser.set_power_w(bad)
    assert len(link.device.commands) == sent
    laser.close()


def test_emission_is_read_back(link_factory):
    link = link_factory(SimCobolt)
    laser = CoboltLaser(link.port, max_power_w=0.25)
    laser.set_emission(True)
    assert link.device.emitting and laser.emission()
    laser.set_emission(False)
    assert not link.device.emitting and not laser.emission()
    laser.close()


def test_a_configured_maximum_above_the_lasers_is_refused(link_factory):
    link = link_factory(SimCobolt, sim_max_power_w=0.1)
    with pytest.raises(ConfigError, match=r"exceeds what the laser allows \(gmlp\?"):
        CoboltLaser(link.port, max_power_w=0.25)


def test_a_refused_value_is_a_reply_error(link_factory):
    link = link_factory(SimCobolt)
    laser = CoboltLaser(link.port, max_power_w=0.25)
    link.device.max_power_w = 0.05  # the laser now refuses what navctl may still ask for
    with pytest.raises(DeviceReplyError, match="Syntax error: value out of range"):
        laser.set_power_w(0.2)
    laser.close()


@pytest.mark.parametrize("fault, error, message", [
    (Fault.SILENCE, DeviceTimeoutError, "no complete reply"),
    (Fault.SLOW, DeviceTimeoutError, "no complete reply"),
    (Fault.GARBAGE, DeviceReplyError, "expected"),
    (Fault.STALE, DeviceReplyError, "expected"),
    (Fault.SYNTAX, DeviceReplyError, "Syntax error"),
    (Fault.DISCONNECT, HardwareError, "serial port failed"),
])
def test_every_reply_fault_is_a_clear_error_within_its_timeout(link_factory, fault, error,
                                                               message):
    link = link_factory(SimCobolt)
    laser = CoboltLaser(link.port, max_power_w=0.25)
    link.device.set_fault(fault, delay_s=1.0)
    start = link.clock()
    with pytest.raises(error, match=message):
        laser.set_power_w(0.1)
        laser.set_emission(True)
    assert link.elapsed(start) <= 2 * TIMEOUT_S * 2 + 0.5  # two commands, one retry each
    laser.close()


def test_write_timeout_is_a_timeout_error():
    from navctl.sim_camera.clock import VirtualClock
    from navctl.sim_camera.devices import SimSerial

    clock = VirtualClock()
    device = SimCobolt(clock)
    laser = CoboltLaser(SimSerial(device, clock, clock.sleep), max_power_w=0.25)
    device.set_fault(Fault.WRITE_TIMEOUT)
    with pytest.raises(DeviceTimeoutError, match="write timed out"):
        laser.set_power_w(0.1)


@pytest.mark.parametrize("fault, message", [(Fault.FAULT_CODE, "fault code 1"),
                                            (Fault.INTERLOCK, "interlock is open")])
def test_a_fault_code_or_an_open_interlock_stops_emission(link_factory, fault, message):
    link = link_factory(SimCobolt)
    laser = CoboltLaser(link.port, max_power_w=0.25)
    laser.set_emission(True)
    link.device.set_fault(fault)
    assert not link.device.emitting
    with pytest.raises(DeviceFaultError, match=message):
        laser.set_emission(True)
    assert laser.fault_code() == (1 if fault is Fault.FAULT_CODE else 0)
    laser.close()


def test_close_is_idempotent_switches_off_and_works_as_a_context_manager(link_factory):
    link = link_factory(SimCobolt)
    with CoboltLaser(link.port, max_power_w=0.25) as laser:
        laser.set_emission(True)
    assert not link.device.emitting
    laser.close()
    laser.close()
    with pytest.raises(HardwareError, match="closed"):
        laser.set_power_w(0.1)


def test_the_port_is_exclusive(link_factory):
    link = link_factory(SimCobolt)
    if link.kind != "pty":
        pytest.skip("exclusivity is a property of real serial ports")
    with pytest.raises(PortError, match="cannot open serial port"):
        open_port(SerialSettings(url=link.url))


def test_a_port_that_does_not_exist_is_a_port_error():
    with pytest.raises(PortError, match="/dev/no-such-tty"):
        open_port(SerialSettings(url="/dev/no-such-tty"))
