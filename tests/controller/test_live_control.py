"""What the view may ask of a run (controller/live/control.py): one offer at a time, and each
request told its own verdict, never another's (an accepted pick may arm the light)."""

from __future__ import annotations

import threading
import time

from navctl.controller.live.control import BUSY, NO_ANSWER, NOT_WAITING, LiveControl


def offer_in_thread(control: LiveControl, particle: int, out: dict) -> threading.Thread:
    thread = threading.Thread(target=lambda: out.__setitem__(
        particle, control.offer_targets([(10.0, 10.0)], 5.0, particle)), daemon=True)
    thread.start()
    return thread


def wait_for(condition, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "never"
        time.sleep(0.001)


def test_a_pick_made_while_another_is_checked_is_busy_and_gets_no_verdict_of_its_own():
    control = LiveControl()
    control.set_waiting(True)
    out: dict = {}
    first = offer_in_thread(control, 0, out)
    wait_for(lambda: control.has_offer)
    taken = control.take_offer()  # the loop is checking particle 0's pick ...
    assert taken is not None and taken.particle == 0
    second = offer_in_thread(control, 1, out)  # ... when particle 1's arrives
    second.join(5)
    assert out[1] == BUSY and not control.has_offer  # refused at once, never offered
    control.answer(None, done=False)  # the loop accepts particle 0's
    first.join(5)
    assert out[0] is None and control.take_offer() is None
    # particle 1 again, now alone: the loop refuses it, and that request is told why
    third = offer_in_thread(control, 1, out)
    wait_for(lambda: control.has_offer)
    assert control.take_offer().particle == 1
    control.answer("particle 1: the target overlaps particle 0's")
    third.join(5)
    assert out[1] == "particle 1: the target overlaps particle 0's"
    assert control.waiting  # a refusal ends no waiting


def test_many_concurrent_picks_each_get_their_own_verdict():
    """Eight clients pick at once, again and again; the loop accepts even particles and
    refuses odd ones, naming them: every answer a client gets is BUSY or its own."""
    control = LiveControl()
    control.set_waiting(True)
    stop = threading.Event()
    answers: list[tuple[int, str | None]] = []

    def loop() -> None:
        while not stop.is_set():
            offer = control.take_offer()
            if offer is None:
                time.sleep(0.0005)
                continue
            assert offer.particle is not None
            time.sleep(0.001)  # checking it
            control.answer(None if offer.particle % 2 == 0 else f"refused {offer.particle}",
                           done=False)

    def client(particle: int) -> None:
        for _ in range(40):
            answers.append((particle, control.offer_targets([(1.0, 1.0)], 5.0, particle)))

    threads = [threading.Thread(target=loop, daemon=True)] + [
        threading.Thread(target=client, args=(k,), daemon=True) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads[1:]:
        t.join(60)
    stop.set()
    threads[0].join(5)
    assert len(answers) == 8 * 40
    own = 0
    for particle, verdict in answers:
        assert verdict in (BUSY, None if particle % 2 == 0 else f"refused {particle}"), \
            (particle, verdict)
        own += verdict != BUSY
    assert own > 0  # some got through


def test_an_offer_the_loop_never_takes_is_withdrawn_and_a_stopped_waiting_refuses():
    control = LiveControl()
    assert control.offer_targets([(1.0, 1.0)], 0.01) == NOT_WAITING
    control.set_waiting(True)
    assert control.offer_targets([(1.0, 1.0)], 0.05) == NO_ANSWER
    assert not control.has_offer and control.take_offer() is None
    out: dict = {}
    thread = offer_in_thread(control, 3, out)  # the slot is free again
    wait_for(lambda: control.has_offer)
    control.take_offer()
    control.answer(None)  # accepted, done: the waiting ends
    thread.join(5)
    assert out[3] is None and not control.waiting
