"""``navctl view RUN_DIR``: the live view's page for a recorded run (a time slider, no
device controls)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from navctl.controller.offline.recorded import RecordedRun
from navctl.controller.output import EXIT_OK


def main(args: argparse.Namespace) -> int:
    from navctl.controller.view.server import ViewServer, is_loopback, parse_address

    run = RecordedRun(Path(args.path))
    host, port = parse_address(args.view)
    field = None
    if run.shape is not None:
        field = ((run.shape[1] - 1) * run.pixel_size_um, (run.shape[0] - 1) * run.pixel_size_um)
    server = ViewServer(host, port, None, lambda: "recorded", run.info, lambda: field,
                        recorded=run)
    server.start()
    if not is_loopback(host):
        print(f"navctl: warning: the view listens on {host}, not only on this machine",
              file=sys.stderr)
    print(f"view: {server.url}", file=sys.stderr, flush=True)
    try:
        while True:  # until SIGINT/SIGTERM (the command line's guard ends it, exit 130/143)
            time.sleep(0.2)
    finally:
        server.stop()
    return EXIT_OK  # not reached
