"""``navctl view RUN_DIR``: the live view's page for a recorded run (a time slider, no
device controls)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from navctl.controller import signals
from navctl.controller.offline.recorded import RecordedRun
from navctl.controller.output import EXIT_OK


def main(args: argparse.Namespace) -> int:
    from navctl.controller.view.server import ViewServer, is_loopback, parse_address

    host, port = parse_address(args.view)
    run = RecordedRun(Path(args.path))
    server = ViewServer(host, port, None, recorded=run)
    server.start()
    if not is_loopback(host):
        print(f"navctl: warning: the view listens on {host}, not only on this machine",
              file=sys.stderr)
    print(f"view: {server.url}", file=sys.stderr, flush=True)
    try:
        while True:  # until SIGINT/SIGTERM: the guard's record ends the wait (exit 130/143)
            signals.sleep(0.2, time.sleep)
    finally:
        server.stop()
    return EXIT_OK  # not reached
