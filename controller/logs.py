"""Where navctl's log records go: one line per problem for the operator, tracebacks to files.

* stderr, by default: records at ERROR and above, each as one line (``navctl: ...``), never a
  traceback. The status line and the summary table say the rest.
* stderr with ``--debug``: every record from INFO up, with tracebacks.
* a run's ``navctl.log`` (when recording): every record from INFO up, with tracebacks.

An unexpected exception (a bug, not one of navctl's own errors) is written out whole: to the
run's log when there is one, else to a file in the temporary directory; its one line on stderr
says where.
"""

from __future__ import annotations

import logging
import sys
import tempfile
import traceback
from pathlib import Path
from typing import TextIO

from navctl.hardware.errors import NavctlError

_FULL = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")


class OneLine(logging.Formatter):
    """``navctl: MESSAGE``: the first line of the message, without the traceback."""

    def __init__(self) -> None:
        super().__init__()
        #: where full tracebacks go (a run's navctl.log), if anywhere
        self.traceback_file: Path | None = None

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage().splitlines()[0] if record.getMessage() else ""
        exc = record.exc_info[1] if record.exc_info else None
        if exc is not None and not isinstance(exc, NavctlError):
            text += f" (a bug: the traceback is in {self._keep(record)})"
        return f"navctl: {text}"

    def _keep(self, record: logging.LogRecord) -> Path:
        if self.traceback_file is not None:
            return self.traceback_file
        return write_traceback(record.exc_info[1])  # type: ignore[index, arg-type]


def write_traceback(exc: BaseException) -> Path:
    """Write the traceback of ``exc`` to a new file in the temporary directory; its path."""
    with tempfile.NamedTemporaryFile("w", prefix="navctl-traceback-", suffix=".txt",
                                     delete=False) as fh:
        fh.write("".join(traceback.format_exception(exc)))
    return Path(fh.name)


class Console:
    """The stderr handler of one command (installed by :func:`console`, removed by close)."""

    def __init__(self, debug: bool, stream: TextIO | None = None) -> None:
        self.debug = debug
        self.handler = logging.StreamHandler(stream if stream is not None else sys.stderr)
        self.one_line = OneLine()
        if debug:
            self.handler.setFormatter(_FULL)
            self.handler.setLevel(logging.INFO)
        else:
            self.handler.setFormatter(self.one_line)
            self.handler.setLevel(logging.ERROR)
        root = logging.getLogger()
        root.addHandler(self.handler)
        if root.level == logging.NOTSET or root.level > logging.INFO:
            root.setLevel(logging.INFO)

    def close(self) -> None:
        logging.getLogger().removeHandler(self.handler)


class KeptRecords(logging.Handler):
    """Keeps every record from INFO up in memory (at most ``capacity``, the oldest dropped)
    until a run's log exists: the devices' "connected" lines come before the recording does.
    """

    def __init__(self, capacity: int = 10_000) -> None:
        super().__init__(logging.INFO)
        self.capacity = capacity
        self.records: list[logging.LogRecord] = []
        logging.getLogger().addHandler(self)

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)
        if len(self.records) > self.capacity:
            del self.records[: len(self.records) - self.capacity]

    def hand_to(self, handler: logging.Handler) -> None:
        """Write what was kept to ``handler`` and keep no more."""
        logging.getLogger().removeHandler(self)
        for record in self.records:
            if record.levelno >= handler.level:
                handler.handle(record)
        self.records.clear()

    def close(self) -> None:
        logging.getLogger().removeHandler(self)
        self.records.clear()
        super().close()


def keep_records() -> KeptRecords:
    """Start keeping log records until :func:`run_log` writes them out (or ``close``)."""
    return KeptRecords()


def run_log(path: Path, console: Console | None = None,
            kept: KeptRecords | None = None) -> logging.Handler:
    """Log every record from INFO up, tracebacks included, to ``path`` (a run's navctl.log),
    starting with the ``kept`` ones; the console then names it as the home of tracebacks."""
    handler = logging.FileHandler(path)
    handler.setFormatter(_FULL)
    handler.setLevel(logging.INFO)
    if kept is not None:
        kept.hand_to(handler)
    logging.getLogger().addHandler(handler)
    if console is not None:
        console.one_line.traceback_file = path
    return handler


def close_run_log(handler: logging.Handler, console: Console | None = None) -> None:
    logging.getLogger().removeHandler(handler)
    handler.close()
    if console is not None:
        console.one_line.traceback_file = None
