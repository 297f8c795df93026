"""What a live view may ask of a run, handed over between the view's thread and the loop's.

The loop owns the run; the view may only *ask*: to stop (the run then ends as ``aborted``
with its usual safe-off, like SIGINT), or, while the run waits for one (``waiting``), to set
the target or a path of waypoints. Nothing else the view does reaches the devices.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence


class LiveControl:
    """Requests from the view to the loop; every method is safe from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stop: str | None = None
        self._targets: list[tuple[float, float]] | None = None
        self._waiting = False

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

    def offer_targets(self, points_um: Sequence[tuple[float, float]]) -> bool:
        """Hand the loop a target (one point) or waypoints; False unless it is waiting for
        them (and has not been given them already)."""
        with self._lock:
            if not self._waiting or self._targets is not None:
                return False
            self._targets = [(float(x), float(y)) for x, y in points_um]
            return True

    def take_targets(self) -> list[tuple[float, float]] | None:
        with self._lock:
            targets, self._targets = self._targets, None
            if targets is not None:
                self._waiting = False
            return targets
