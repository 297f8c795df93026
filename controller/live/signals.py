"""SIGINT and SIGTERM, from the first line of a command to its exit.

One :class:`SignalGuard` covers a whole command (the console script installs it before it
imports anything else). While it is not ``shielded``, a signal raises :class:`RunAborted` in
the main thread: whatever is going on stops, and the command's teardown runs. While it is
shielded (during a run's teardown, and from then on until the command exits), a signal is only
remembered, so teardown is never cut short; the command's exit code still says that it was
stopped (130 for SIGINT, 143 for SIGTERM).
"""

from __future__ import annotations

import signal
from types import FrameType, TracebackType
from typing import Any, Self


class RunAborted(BaseException):
    """The operator stopped the command (SIGINT or SIGTERM, or Stop in the live view). A
    BaseException, so no ``except Exception`` on the way swallows it."""

    def __init__(self, signum: int, why: str | None = None) -> None:
        super().__init__(why or signal.Signals(signum).name)
        self.signum = signum


class SignalGuard:
    """Turns SIGINT and SIGTERM into :class:`RunAborted` in the main thread while active;
    while ``shielded`` it only remembers them (``received`` is the first one)."""

    def __init__(self) -> None:
        self.received: int | None = None
        self.shielded = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is None:
            self.received = signum
        if not self.shielded:
            self.shielded = True  # a second signal must not cut the teardown short
            raise RunAborted(signum)

    def __enter__(self) -> Self:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
