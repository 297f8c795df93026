"""What a live view may ask of a run, handed over between the view's thread and the loop's.

The loop owns the run; the view may only *ask*: to stop (the run then ends as ``aborted``
with its usual safe-off, like SIGINT), or, while the run waits for one (``waiting``), to set
the target or a path of waypoints; a run that steers several particles waits for one target
per particle, each pick naming its particle (:attr:`Offer.particle`, the track's id). The loop
checks an offered target itself (inside the field, away from the particle, no two equal
waypoints) and answers; the view's request waits for that answer, so a refused target is
refused by the request, with the loop's reason. Nothing else the view does reaches the
devices.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass

#: What :meth:`LiveControl.offer_targets` says when the run is not waiting for a target.
NOT_WAITING = "the run is not waiting for a target"
#: ... when another pick is being checked (one at a time: each gets its own verdict).
BUSY = "another pick is being checked; try again"
#: ... and when the loop did not answer in time (the offer is withdrawn).
NO_ANSWER = "the run did not answer in time; try again"


@dataclass(frozen=True)
class Offer:
    """What a pick offers the loop: its points (µm: one target, or waypoints in order) and the
    particle it is for (the track's id; None: the run's one particle)."""

    points_um: tuple[tuple[float, float], ...]
    particle: int | None = None


class _Ticket:
    """One offer's verdict, for the one request that made it."""

    def __init__(self) -> None:
        self.answered = threading.Event()
        self.verdict: str | None = None


class LiveControl:
    """Requests from the view to the loop; every method is safe from any thread.

    One offer at a time, from the moment it is made until the loop has answered it: a second
    request meanwhile gets :data:`BUSY` at once, so no request can ever be told another's
    verdict (an accepted pick may arm the light)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stop: str | None = None
        self._waiting = False
        self._offer: Offer | None = None  # made, not yet taken by the loop
        self._ticket: _Ticket | None = None  # the offer's, until the loop has answered it

    def request_stop(self, why: str) -> None:
        with self._lock:
            if self._stop is None:
                self._stop = why

    @property
    def stop_reason(self) -> str | None:
        with self._lock:
            return self._stop

    def set_waiting(self, waiting: bool) -> None:
        with self._lock:
            self._waiting = waiting

    @property
    def waiting(self) -> bool:
        with self._lock:
            return self._waiting

    def offer_targets(self, points_um: Sequence[tuple[float, float]],
                      timeout_s: float = 5.0, particle: int | None = None) -> str | None:
        """Hand the loop a target (one point) or waypoints, for ``particle`` (None: the run's
        one particle), and wait for its verdict: None when it took them, else why not
        (:data:`NOT_WAITING`, :data:`BUSY`, :data:`NO_ANSWER`, or the loop's reason). Called
        from the view's worker thread, never the loop's."""
        with self._lock:
            if not self._waiting:
                return NOT_WAITING
            if self._ticket is not None:
                return BUSY
            ticket = self._ticket = _Ticket()
            self._offer = Offer(tuple((float(x), float(y)) for x, y in points_um), particle)
        if not ticket.answered.wait(timeout_s):
            with self._lock:
                if self._offer is not None and self._ticket is ticket:  # not taken: withdraw
                    self._offer = self._ticket = None
                    return NO_ANSWER
            ticket.answered.wait(timeout_s)  # taken meanwhile: its verdict is coming
        return ticket.verdict if ticket.answered.is_set() else NO_ANSWER

    @property
    def has_offer(self) -> bool:
        """An offer is waiting for the loop to take it."""
        with self._lock:
            return self._offer is not None

    def take_offer(self) -> Offer | None:
        """The loop's side: the offer, if any; answer it with :meth:`answer` before taking
        another."""
        with self._lock:
            offer, self._offer = self._offer, None
            return offer

    def answer(self, refused_because: str | None, done: bool = True) -> None:
        """The loop's verdict on the offer it took: None accepts it, a reason refuses it (it
        waits for another offer). An accepted offer ends the waiting unless not ``done`` (a
        run of several particles waits until each has its target)."""
        with self._lock:
            ticket, self._ticket = self._ticket, None
            if refused_because is None and done:
                self._waiting = False
        if ticket is not None:
            ticket.verdict = refused_because
            ticket.answered.set()
