"""SIGINT and SIGTERM, from the first line of a command to its exit: recorded, never raised.

A signal handler that raises lands wherever the main thread happens to be: inside a
``__del__`` (where Python prints "Exception ignored" and carries on), a ``finally`` block, or a
C library's callback. So the handler of :class:`SignalGuard` only records the signal (the first
one, and how many came), the way a run engine counts Ctrl-C presses, and the code that can stop
polls that record at *safe points*: :func:`check` raises :class:`RunAborted` there, from
ordinary code, where every ``finally`` and every teardown behind it runs as written.

Safe points: every tick of the loop and every wait of the run (:func:`sleep` waits in slices
of at most ``SLICE_S``), between the devices of a rig while it comes up, around the kernels'
warm-up (:func:`wait_for`), between the tasks of an ensemble, between the frames of a replay or
an analysis, and in every command's serving loop. Teardown never polls: a signal that arrives
then changes nothing but the exit code (130 for SIGINT, 143 for SIGTERM).

One guard covers a whole command; the console script installs it before anything else is
imported, and :func:`installed` finds it. Library calls (the Python API) install one for
their own duration when none is installed and they run in the main thread.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable
from types import FrameType, TracebackType
from typing import Any, Self

#: The longest a wait sleeps before it looks at the record again (s).
SLICE_S = 0.05

_installed: list[SignalGuard] = []


class RunAborted(BaseException):
    """The operator stopped the command (SIGINT or SIGTERM, or Stop in the live view). A
    BaseException, so no ``except Exception`` on the way swallows it. Raised only by
    :meth:`SignalGuard.check` (and by the loop for a Stop), never by a signal handler."""

    def __init__(self, signum: int, why: str | None = None) -> None:
        super().__init__(why or signal.Signals(signum).name)
        self.signum = signum


class SignalGuard:
    """Records SIGINT and SIGTERM while installed (``received``: the first; ``count``: how
    many); :meth:`check` turns the record into :class:`RunAborted` at a safe point.

    "The first" is the first to *arrive*: Python runs its handlers between bytecodes, in the
    order of the signals' numbers when several arrived during one long call into C (an import,
    a compilation), so SIGINT (2) would come before a SIGTERM (15) sent earlier. The guard
    therefore also listens on a wakeup descriptor (``signal.set_wakeup_fd``), to which the
    interpreter writes each signal's number the moment it arrives, in arrival order."""

    def __init__(self) -> None:
        self.received: int | None = None
        self.count = 0
        self._previous: dict[int, Any] = {}
        self._pipe: tuple[int, int] | None = None
        self._previous_fd = -1

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        # Nothing here may raise or take a lock: this runs between any two bytecodes.
        first = signum
        if self._pipe is not None:  # every signal's byte is there before its handler runs
            try:
                arrived = os.read(self._pipe[0], 64)
            except OSError:  # nothing there (an earlier handler read it), or no pipe
                arrived = b""
            ours = [n for n in arrived if n in (signal.SIGINT, signal.SIGTERM)]
            self.count += len(ours)
            first = ours[0] if ours else signum
        else:
            self.count += 1
        if self.received is None:
            self.received = first

    def check(self) -> None:
        """Raise :class:`RunAborted` if a signal has been recorded (a safe point)."""
        if self.received is not None:
            raise RunAborted(self.received)

    def __enter__(self) -> Self:
        try:  # the arrival order (main thread only; elsewhere the order is Python's)
            read, write = os.pipe()
            os.set_blocking(read, False)
            os.set_blocking(write, False)
            self._previous_fd = signal.set_wakeup_fd(write, warn_on_full_buffer=False)
            self._pipe = (read, write)
        except (ValueError, OSError):
            self._pipe = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        _installed.append(self)
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
        if self._pipe is not None:
            with contextlib.suppress(ValueError, OSError):
                signal.set_wakeup_fd(self._previous_fd)
            for fd in self._pipe:
                with contextlib.suppress(OSError):
                    os.close(fd)
            self._pipe = None
        if self in _installed:
            _installed.remove(self)


def installed() -> SignalGuard | None:
    """The guard of the running command, if one is installed."""
    return _installed[-1] if _installed else None


def check() -> None:
    """A safe point: raise :class:`RunAborted` if the installed guard recorded a signal."""
    if _installed:
        _installed[-1].check()


def sleep(seconds: float, pause: Callable[[float], None] = time.sleep,
          also: Callable[[], None] | None = None) -> None:
    """Wait ``seconds`` with ``pause`` in slices of at most :data:`SLICE_S`, calling
    :func:`check` (and ``also``, e.g. the live view's stop) between slices. With a virtual
    clock's ``pause`` the slices cost no wall-clock time."""
    remaining = seconds
    while True:
        check()
        if also is not None:
            also()
        if remaining <= 0:
            return
        step = min(remaining, SLICE_S)
        pause(step)
        remaining -= step


def wait_for(work: Callable[[], Any], name: str) -> Any:
    """``work()`` in a worker thread while the main thread polls :func:`check`: a signal ends
    the wait within :data:`SLICE_S` even while ``work`` is in compiled code that cannot be
    interrupted (a kernel's compilation). The worker is a daemon thread and is left to finish
    on its own when the wait is abandoned. Returns what ``work`` returns; re-raises what it
    raises."""
    result: list[Any] = []
    failure: list[BaseException] = []

    def run() -> None:
        try:
            result.append(work())
        except BaseException as exc:  # handed to the main thread
            failure.append(exc)

    worker = threading.Thread(target=run, name=name, daemon=True)
    worker.start()
    while worker.is_alive():
        check()
        worker.join(SLICE_S)
    if failure:
        raise failure[0]
    return result[0] if result else None
