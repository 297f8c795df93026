"""The two halves of a live procedure's tick that every live procedure shares: the deadline
schedule and the newest fresh frame. The closed loop and the propulsion calibration both tick
on these, so they keep time, skip overruns and refuse stale frames the same way.

* :class:`Schedule`: tick k starts at t0 + k period on the run's clock (never
  ``sleep(period)``); a tick that ends after the next deadline is an overrun, counted, and the
  deadlines it missed are skipped, not queued up. Waits poll for signals (and the view's stop).
* :class:`FreshFrames`: the newest frame, or None when there is none to use: a camera
  timeout, a frame not newer than the last one used (out of order, or the same one again), or a
  frame older than one period (a late frame shows a state that is gone). Those are counted as
  stale.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator

from navctl.hardware.errors import CameraTimeoutError
from navctl.hardware.protocols import Camera, Frame

log = logging.getLogger(__name__)


class Schedule:
    """Deadlines every ``period_s`` on ``clock`` (see the module docstring). ``wait(s, poll)``
    sleeps on the run's clock, calling ``poll`` (which may raise to stop) between slices."""

    def __init__(self, clock: Callable[[], float],
                 wait: Callable[[float, Callable[[], None] | None], None], period_s: float,
                 poll: Callable[[], None] | None = None) -> None:
        self.clock, self.wait, self.period_s, self.poll = clock, wait, period_s, poll
        self.overruns = 0
        self.t0 = math.nan

    def ticks(self) -> Iterator[tuple[int, float]]:
        """(k, deadline) of every tick, from now on, each once its deadline has come."""
        period = self.period_s
        self.t0 = self.clock()
        k = 0
        while True:
            deadline = self.t0 + k * period
            now = self.clock()
            if now < deadline:
                self.wait(deadline - now, self.poll)
            if self.poll is not None:
                self.poll()
            yield k, deadline
            k += 1
            now = self.clock()
            if now > self.t0 + k * period:
                self.overruns += 1
                skipped = math.floor((now - self.t0) / period) + 1 - k
                log.warning("tick %d overran its period; %d deadline(s) skipped", k - 1, skipped)
                k += skipped


class FreshFrames:
    """The newest usable frame of ``camera`` (see the module docstring)."""

    def __init__(self, camera: Camera, clock: Callable[[], float], period_s: float,
                 timeout_s: float) -> None:
        self.camera, self.clock = camera, clock
        self.period_s, self.timeout_s = period_s, timeout_s
        self.stale = 0
        self._last_index = -1
        self._last_t: float | None = None

    def grab(self) -> Frame | None:
        try:
            frame = self.camera.grab(self.timeout_s)
        except CameraTimeoutError as exc:
            log.warning("camera: %s", exc)
            return None
        if frame.index <= self._last_index or (
                self._last_t is not None and frame.timestamp_s < self._last_t):
            self.stale += 1
            return None
        if self.clock() - frame.timestamp_s > self.period_s:  # late: an old state
            self.stale += 1
            self._last_index = frame.index
            return None
        self._last_index, self._last_t = frame.index, frame.timestamp_s
        return frame
