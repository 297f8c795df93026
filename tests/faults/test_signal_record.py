"""A signal is recorded by the handler and acted on at the next safe point, never raised.

The failure this guards against (seen on a loaded machine): SIGINT arrived while a library
was inside an object's ``__del__``; a handler that raised had its exception swallowed there
("Exception ignored in ..."), and the run went on to ``reached``. Here the signal is sent from
inside a ``__del__`` in the middle of a run, and the run must end as aborted.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from navctl.controller import signals
from navctl.controller.live.loop import RunState
from navctl.controller.signals import RunAborted, SignalGuard
from tests.controller.helpers import run_small
from tests.faults.spot_mode import MODES, hops, moved_after_the_light_went_off, prepare_for


def test_the_handler_records_and_never_raises():
    with SignalGuard() as guard:
        os.kill(os.getpid(), signal.SIGTERM)  # delivered at once, to this (the main) thread
        os.kill(os.getpid(), signal.SIGINT)
        assert guard.received == signal.SIGTERM and guard.count == 2  # nothing raised here
        with pytest.raises(RunAborted) as stopped:
            signals.check()
        assert stopped.value.signum == signal.SIGTERM
    signals.check()  # uninstalled: nothing recorded any more


class SendsSigintWhenCollected:
    def __del__(self) -> None:
        os.kill(os.getpid(), signal.SIGINT)


@pytest.mark.parametrize("mode", MODES)
def test_a_signal_that_arrives_inside_a_del_still_ends_the_run_as_aborted(mode):
    def at_tick_5(step) -> None:
        if step.tick == 5:
            SendsSigintWhenCollected()  # collected at once: the signal lands in its __del__

    with SignalGuard():
        result, rig = run_small(on_step=at_tick_5, prepare=prepare_for(mode),
                                strategy={"name": "always-on"}, target={"distance_um": 20.0})
    assert result.outcome is RunState.ABORTED and result.signal == signal.SIGINT
    assert result.step_count == 6  # the tick in flight finished; the next safe point stopped it
    assert result.safe_off.confirmed
    assert not rig.sim.laser.emitting and not any(rig.sim.aod.rf_on.values())
    if mode == "spot":  # a cycle every tick, none after the safe-off
        assert len(hops(rig.sim.aod)) >= 2 * 6
        assert not moved_after_the_light_went_off(rig.sim.aod)


class SendsSigtermWhenCollected:
    def __del__(self) -> None:
        os.kill(os.getpid(), signal.SIGTERM)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_in_spot_mode_at_any_tick_ends_aborted_with_the_light_off(signum):
    """Spot mode at seeded ticks: a SIGINT or SIGTERM lands in the middle of a tick (in a
    __del__ while the step is published), the run stops at its next safe point."""
    import numpy as np

    ticks = sorted(int(t) for t in np.random.default_rng(20261215 + signum).integers(1, 30, 3))
    sender = SendsSigintWhenCollected if signum == signal.SIGINT else SendsSigtermWhenCollected
    for tick in ticks:
        def at(step, tick=tick) -> None:
            if step.tick == tick:
                sender()

        with SignalGuard():
            result, rig = run_small(on_step=at, prepare=prepare_for("spot"),
                                    strategy={"name": "onoff"}, target={"distance_um": 20.0})
        assert result.outcome is RunState.ABORTED and result.signal == signum, tick
        assert result.step_count == tick + 1
        assert result.safe_off.confirmed
        assert not rig.sim.laser.emitting and not any(rig.sim.aod.rf_on.values())


def send_soon(signum: int, after_s: float) -> threading.Timer:
    timer = threading.Timer(after_s, os.kill, (os.getpid(), signum))
    timer.start()
    return timer


def test_a_wait_for_uninterruptible_work_ends_within_a_slice_of_the_signal():
    """The kernels' warm-up (a compilation that cannot be interrupted) runs in a worker
    thread while the main thread polls: a signal ends the wait, not the compilation's end."""
    compiled = threading.Event()  # the compilation ends when the test says so
    try:
        with SignalGuard():
            send_soon(signal.SIGINT, 0.2)
            began = time.monotonic()
            with pytest.raises(RunAborted):
                signals.wait_for(lambda: compiled.wait(30.0), "a long compilation")
        assert time.monotonic() - began < 3.0
    finally:
        compiled.set()  # no worker left waiting behind the test


def test_a_long_sleep_of_the_loop_stops_within_a_slice():
    with SignalGuard():
        send_soon(signal.SIGTERM, 0.2)
        began = time.monotonic()
        with pytest.raises(RunAborted) as stopped:
            signals.sleep(60.0)
    assert stopped.value.signum == signal.SIGTERM and time.monotonic() - began < 3.0
