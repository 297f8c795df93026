"""Progress lines on stderr for long commands: live on a terminal, sparse in a log."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


class Progress:
    """Report ``done/total`` at most every ``interval_s`` (a terminal gets a live line)."""

    def __init__(
        self,
        label: str,
        stream: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
        start_after_s: float = 1.0,
    ) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        self.live = self.stream.isatty()
        self.interval_s = 0.2 if self.live else 10.0
        self._start = clock()
        self._next = self._start + start_after_s
        self._shown = False

    def __call__(self, done: int, total: int) -> None:
        now = self.clock()
        if now < self._next and done < total:
            return
        if not self._shown and done >= total and now < self._next:
            return  # finished before the first report was due: stay quiet
        self._next = now + self.interval_s
        self._shown = True
        text = f"{self.label}: {done}/{total} ({100 * done / max(total, 1):.0f} %), " \
               f"{now - self._start:.0f} s"
        end = "\r" if self.live and done < total else "\n"
        print(text, end=end, file=self.stream, flush=True)
