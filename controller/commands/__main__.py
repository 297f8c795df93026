"""The ``navctl`` console script (and ``python -m navctl.controller.commands``): SIGINT and
SIGTERM are recorded from its first line on.

This module imports only :mod:`navctl.controller.signals` (the standard library's ``signal``
and ``threading``) before it installs the guard, so that a signal during the imports of the
command line, the parser or the command itself is recorded and ends the command at its next
safe point with one line and exit 130/143, never a KeyboardInterrupt traceback or death by
the signal. (What no Python code can cover: the interpreter's own start, some tens of
milliseconds before this module runs.)
"""

from __future__ import annotations

import signal
import sys

from navctl.controller.signals import RunAborted, SignalGuard


def main() -> int:
    # Installed for the rest of the process and never put back: a signal that arrives while
    # the interpreter shuts down must not kill it (it is only recorded by then).
    guard = SignalGuard().__enter__()
    try:
        from navctl.controller.commands.cli import main as command_line

        return command_line(guard=guard)
    except RunAborted as exc:  # a safe point before the command line took over
        print(f"navctl: interrupted by {exc}", file=sys.stderr)
        return 143 if exc.signum == signal.SIGTERM else 130
    finally:
        # From here on a signal changes nothing: the exit code is decided. Ignore it, so that
        # one arriving while the interpreter shuts down (which puts back the default handlers)
        # does not kill the process on its way out.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(main())
