"""The MPDS-compatible AOD driver, against the simulated driver on every transport."""

from __future__ import annotations

import math

import pytest

from navctl.hardware.aod import MPDSDeflector
from navctl.hardware.errors import DeviceReplyError, DeviceTimeoutError, HardwareError
from navctl.sim_camera.devices import Fault, SimMPDS
from tests.hardware.conftest import TIMEOUT_S


@pytest.mark.parametrize("reply", ["none", "empty", "echo"])
def test_every_firmware_flavour_is_confirmed_from_the_status(link_factory, reply):
    link = link_factory(SimMPDS, sim_reply=reply)
    aod = MPDSDeflector(link.port)
    assert link.device.rf_on == {1: False, 2: False}  # off at connect
    aod.set_rf(True)
    assert link.device.rf_on == {1: True, 2: True}
    aod.set_rf_power_dbm(2, 12.5)
    assert link.device.power_dbm[2] == 12.5
    status = aod.status()
    assert status[1].on and status[2].power_dbm == 12.5 and status[1].frequency_mhz == 95.0
    aod.close()
    assert link.device.rf_on == {1: False, 2: False}


@pytest.mark.parametrize("bad", [-0.1, 22.01, math.nan, math.inf])
def test_rf_power_outside_0_to_22_dbm_is_refused_before_sending(link_factory, bad):
    link = link_factory(SimMPDS)
    aod = MPDSDeflector(link.port)
    sent = len(link.device.commands)
    with pytest.raises(ValueError, match=r"\[0, 22.0\] dBm"):
        aod.set_rf_power_dbm(1, bad)
    assert len(link.device.commands) == sent
    aod.close()


def test_a_question_mark_is_a_refusal(link_factory):
    link = link_factory(SimMPDS, sim_channels=2)
    aod = MPDSDeflector(link.port, channels=(1, 2))
    link.device.rf_on.pop(2)  # the driver lost channel 2: it answers ? to L2O1
    with pytest.raises(DeviceReplyError, match=r"answered '\?'"):
        aod.set_rf(True)


def test_unknown_channels_are_refused():
    from navctl.sim_camera.devices import SimSerial

    aod = MPDSDeflector(SimSerial(SimMPDS()))
    with pytest.raises(ValueError, match=r"channel\(s\) \[3\] not configured"):
        aod.set_rf(True, channels=(3,))


@pytest.mark.parametrize("fault, error", [
    (Fault.SILENCE, DeviceTimeoutError), (Fault.SLOW, DeviceTimeoutError),
    (Fault.GARBAGE, DeviceReplyError), (Fault.SYNTAX, DeviceReplyError),
    (Fault.STALE, DeviceReplyError), (Fault.DISCONNECT, HardwareError),
])
def test_every_reply_fault_is_a_clear_error_within_its_timeout(link_factory, fault, error):
    link = link_factory(SimMPDS)
    aod = MPDSDeflector(link.port)
    link.device.set_fault(fault, delay_s=1.0)
    start = link.clock()
    with pytest.raises(error):
        aod.set_rf(True)
        aod.set_rf(False)
    assert link.elapsed(start) <= 2 * TIMEOUT_S * 2 + 0.5


def test_a_four_channel_driver_with_two_configured(link_factory):
    link = link_factory(SimMPDS, sim_channels=4)
    aod = MPDSDeflector(link.port, channels=(1, 2))
    aod.set_rf(True)
    assert link.device.rf_on == {1: True, 2: True, 3: False, 4: False}
    aod.close()
    aod.close()  # idempotent
    with pytest.raises(HardwareError, match="closed"):
        aod.set_rf(True)
