"""What a live view may ask of a run, handed over between the view's thread and the loop's.

The loop owns the run; the view may only *ask*: to stop (the run then ends as ``aborted``
with its usual safe-off, like SIGINT), or, while the run waits for one (``waiting``), to set
the target or a path of waypoints. The loop checks an offered target itself (inside the
field, away from the particle, no two equal waypoints) and answers; the view's request waits
for that answer, so a refused target is refused by the request, with the loop's reason.
Nothing else the view does reaches the devices.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

#: What :meth:`LiveControl.offer_targets` says when the run is not waiting for a target.
NOT_WAITING = "the run is not waiting for a target"
#: ... and when the loop did not answer in time (the offer is withdrawn).
NO_ANSWER = "the run did not answer in time; try again"


class LiveControl:
    """Requests from the view to the loop; every method is safe from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stop: str | None = None
        self._targets: list[tuple[float, float]] | None = None
        self._waiting = False
        self._answered = threading.Event()
        self._verdict: str | None = None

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
                      timeout_s: float = 5.0) -> str | None:
        """Hand the loop a target (one point) or waypoints and wait for its verdict: None
        when it took them, else why not (:data:`NOT_WAITING`, :data:`NO_ANSWER`, or the
        loop's reason). Called from the view's worker thread, never the loop's."""
        with self._lock:
            if not self._waiting or self._targets is not None:
                return NOT_WAITING
            self._targets = [(float(x), float(y)) for x, y in points_um]
            self._answered.clear()
            self._verdict = None
        if not self._answered.wait(timeout_s):
            with self._lock:
                if self._targets is not None:  # not taken yet: withdraw it
                    self._targets = None
                    return NO_ANSWER
            self._answered.wait(timeout_s)  # taken meanwhile: the verdict is coming
        with self._lock:
            return self._verdict if self._answered.is_set() else NO_ANSWER

    def take_targets(self) -> list[tuple[float, float]] | None:
        """The loop's side: the offered targets, if any (answer with :meth:`answer`)."""
        with self._lock:
            targets, self._targets = self._targets, None
            return targets

    def answer(self, refused_because: str | None) -> None:
        """The loop's verdict on the targets it took: None accepts them (the run stops
        waiting), a reason refuses them (it waits for another offer)."""
        with self._lock:
            self._verdict = refused_because
            if refused_because is None:
                self._waiting = False
        self._answered.set()
