"""Spot mode through real serial ports: the laser and the MPDS driver on ptys (the simulated
instruments the other fault tests use), the hop cycle in its background thread, the loop in
real time. Every way out — the end of the run, an exception in the loop, a fault of the AOD
(silent, garbage, its port going away) or of the laser, SIGINT, SIGTERM — ends with the cycle
halted (its thread gone, no hop after the RF went off), RF off on every channel and the laser
off, read back, as the instruments themselves say.

Each event comes at a set tick, from inside the loop (a step subscriber, the strategy), so the
outcome does not depend on how fast the machine is; nothing here asserts how long anything
took. The same paths in virtual time, every fault of the matrix: test_fault_matrix.py and
test_signal_record.py (mode "spot")."""

from __future__ import annotations

import os
import signal
import threading
from typing import Any

import pytest

from navctl.controller.live.loop import RunState
from navctl.controller.signals import SignalGuard
from navctl.hardware.illumination import SpotOptics
from navctl.sim_camera.devices import Fault, PtyServer, SimCobolt, SimMPDS
from tests.controller.helpers import make_run
from tests.faults.spot_mode import hops, moved_after_the_light_went_off, spot_mode_of

PERIOD_S = 0.1
AT_TICK = 3


def on_ptys(reply: str = "none") -> tuple[SimCobolt, SimMPDS, list[PtyServer]]:
    laser, aod = SimCobolt(), SimMPDS(sim_reply=reply)
    return laser, aod, [PtyServer(laser), PtyServer(aod)]


def run_on(laser: SimCobolt, aod: SimMPDS, servers: list[PtyServer], max_duration_s: float,
           on_step: Any = None, also: Any = None) -> Any:
    """A run in spot mode (one spot on the particle each tick) on the ptys; the servers are
    stopped afterwards, whatever happened."""
    prepare = spot_mode_of(SpotOptics(cycle_s=PERIOD_S / 2))

    def prepare_all(loop: Any, rig: Any) -> None:
        prepare(loop, rig)
        if also is not None:
            also(loop, rig)

    run = make_run(on_step=on_step, strategy={"name": "always-on"},
                   laser={"port": servers[0].path, "timeout_s": 0.2, "write_timeout_s": 0.2},
                   aod={"port": servers[1].path, "timeout_s": 0.2, "write_timeout_s": 0.2},
                   loop={"period_s": PERIOD_S, "max_duration_s": max_duration_s,
                         "lost_timeout_s": 1.0})
    try:
        return run.execute(prepare_all)
    finally:
        for server in servers:
            server.stop()


def assert_dark_and_halted(laser: SimCobolt, aod: SimMPDS, result: Any,
                           aod_answers: bool = True, laser_answers: bool = True) -> None:
    assert not any(t.name == "AOD spot cycle" and t.is_alive() for t in threading.enumerate())
    assert result.step_count >= AT_TICK and len(hops(aod)) >= result.step_count  # a cycle a tick
    if aod_answers:
        assert not any(aod.rf_on.values()) and result.safe_off.aod_rf_off is True
        assert not moved_after_the_light_went_off(aod)  # the cycle was halted before RF off
        assert aod.frequency_mhz == {1: 95.0, 2: 95.0}  # put back where the scan is centred
    else:  # a driver that takes no command any more: its state is not claimed
        assert result.safe_off.aod_rf_off is not True
    if laser_answers:
        assert not laser.emitting and result.safe_off.laser_off is True
    else:
        assert result.safe_off.laser_off is not True


def at_tick(tick: int, action: Any) -> Any:
    def on_step(step: Any) -> None:
        if step.tick == tick:
            action()

    return on_step


def test_a_spot_mode_run_ends_with_the_light_off_read_back():
    laser, aod, servers = on_ptys()
    result = run_on(laser, aod, servers, 0.5)
    assert result.outcome is RunState.TIMEOUT, result.reason
    assert result.safe_off.confirmed
    assert_dark_and_halted(laser, aod, result)
    # one confirmation (q + S) a tick, and the product id at connect: never one per hop
    assert sum(c == "q" for _, c in aod.commands) == result.step_count + 1


def test_an_exception_in_the_loop_in_spot_mode_ends_as_fault_with_the_light_off():
    laser, aod, servers = on_ptys()
    calls = {"n": 0}

    def break_the_strategy(loop: Any, rig: Any) -> None:
        original = loop.strategy.speed_one

        def failing(*args: Any, **kwargs: Any) -> Any:
            calls["n"] += 1
            if calls["n"] == AT_TICK + 1:
                raise ZeroDivisionError("bug in the strategy")
            return original(*args, **kwargs)

        object.__setattr__(loop.strategy, "speed_one", failing)

    result = run_on(laser, aod, servers, 10.0, also=break_the_strategy)
    assert result.outcome is RunState.FAULT and "bug in the strategy" in result.reason
    assert result.safe_off.confirmed
    assert_dark_and_halted(laser, aod, result)


@pytest.mark.parametrize("fault", [Fault.SILENCE, Fault.GARBAGE, Fault.DISCONNECT])
def test_a_fault_of_the_aod_in_spot_mode_ends_as_fault_with_the_laser_off(fault):
    """Silent or garbage: the confirmation the cycle's thread reads fails; the port going
    away (the pty server closes its end): a hop or the read fails, whichever comes first."""
    laser, aod, servers = on_ptys()
    result = run_on(laser, aod, servers, 10.0, at_tick(AT_TICK, lambda: aod.set_fault(fault)))
    assert result.outcome is RunState.FAULT, result.reason
    assert_dark_and_halted(laser, aod, result, aod_answers=False)


def test_a_fault_of_the_laser_in_spot_mode_halts_the_cycle_and_blanks_the_beam():
    laser, aod, servers = on_ptys()
    result = run_on(laser, aod, servers, 10.0,
                    at_tick(AT_TICK, lambda: laser.set_fault(Fault.SILENCE)))
    assert result.outcome is RunState.FAULT, result.reason
    assert_dark_and_halted(laser, aod, result, laser_answers=False)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_the_cycle_runs_ends_aborted_with_the_light_off_read_back(signum):
    """The signal is sent from inside tick AT_TICK (the cycle's thread hopping meanwhile);
    the handler only records it, and the run stops at its next safe point."""
    laser, aod, servers = on_ptys()
    with SignalGuard():
        result = run_on(laser, aod, servers, 30.0,
                        at_tick(AT_TICK, lambda: os.kill(os.getpid(), signum)))
    assert result.outcome is RunState.ABORTED and result.signal == signum
    assert result.step_count == AT_TICK + 1
    assert result.safe_off.confirmed
    assert_dark_and_halted(laser, aod, result)
