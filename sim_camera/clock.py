"""A virtual monotonic clock: time passes only when someone sleeps."""

from __future__ import annotations


class VirtualClock:
    """``clock()`` reads the time (s); ``clock.sleep(dt)`` advances it by dt at once."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.now_s = float(start_s)

    def __call__(self) -> float:
        return self.now_s

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.now_s += seconds
