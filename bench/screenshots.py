"""Screenshots of the live view of a simulated run in progress, for the README.

    python bench/screenshots.py [--out docs/figures] [--after 12]

Starts ``navctl --view 127.0.0.1:0`` on the simulated rig (a small, fast field: the test
suite's FAST_RIG, with three waypoints), opens the printed URL in headless Chromium (Debian's
``chromium``, through Playwright), waits until the run has steered for ``--after`` seconds,
points the mouse at the particle (so the cursor read-out shows a value) and saves
``live_view_1280.png`` (1280x900) and ``live_view_1920.png`` (1920x1080). Then it stops the
run (SIGINT) and waits for it to exit. Not a test: it checks nothing but that it got there.
"""

from __future__ import annotations

import argparse
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NAVCTL = str(Path(sys.executable).with_name("navctl"))
RIG = """[sim]
width_px = 320
height_px = 256
start_px = [100.0, 128.0]
slope_um_s_per_w_mm2 = 10.0
d_r_1_s = 0.17

[target]
waypoints_um = [[42.0, 36.0], [52.0, 46.0], [64.0, 40.0]]
"""
SIZES = ((1280, 900), (1920, 1080))


def main() -> int:
    parser = argparse.ArgumentParser(description="Screenshots of the live view of a run.")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    parser.add_argument("--after", type=float, default=12.0,
                        help="seconds of steering before the screenshots (default 12)")
    args = parser.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("no chromium found (Debian's chromium package)", file=sys.stderr)
        return 1
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "rig.toml").write_text(RIG)
        proc = subprocess.Popen(
            [NAVCTL, "--strategy", "onoff", "--view", "127.0.0.1:0", "--period", "0.1",
             "--config", "rig.toml", "--max-duration", "300"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=tmp)
        found: list[str] = []
        ready = threading.Event()

        def read() -> None:
            for line in proc.stderr:  # type: ignore[union-attr]
                if line.startswith("view: ") and not found:
                    found.append(line.split(" ", 1)[1].strip())
                    ready.set()

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        try:
            if not ready.wait(60):
                print("navctl printed no view URL", file=sys.stderr)
                return 1
            url = found[0]
            assert re.match(r"http://127\.0\.0\.1:\d+/#token=\S+", url), url
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=chromium, args=[
                    "--headless", "--no-sandbox", "--disable-gpu",
                    "--disable-background-networking"])
                pages = []
                for width, height in SIZES:
                    page = browser.new_page(viewport={"width": width, "height": height})
                    page.goto(url)
                    pages.append(page)
                first = pages[0]
                first.wait_for_function("window.navctlView && window.navctlView.last && "
                                        "window.navctlView.last.state.state === 'running'",
                                        timeout=60000)
                first.wait_for_function(f"window.navctlView.last.state.t_s >= {args.after}",
                                        timeout=(args.after + 60) * 1000)
                args.out.mkdir(parents=True, exist_ok=True)
                for (width, _), page in zip(SIZES, pages, strict=True):
                    page.wait_for_function("window.navctlView.last.step.status === 'found'")
                    where = page.evaluate("""() => {
                      const v = window.navctlView, s = v.last.step;
                      const r = document.getElementById('frame').getBoundingClientRect();
                      return {x: r.left + (s.x_px + 12.5) * r.width / v.shape[1],
                              y: r.top + (s.y_px - 20.5) * r.height / v.shape[0]};
                    }""")
                    page.mouse.move(where["x"], where["y"])
                    time.sleep(0.3)  # a frame or two after the move, for the picture only
                    path = args.out / f"live_view_{width}.png"
                    page.screenshot(path=str(path))
                    print(path)
                browser.close()
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            proc.wait(timeout=30)
            reader.join(timeout=5)
            proc.stderr.close()  # type: ignore[union-attr]
    return 0


if __name__ == "__main__":
    sys.exit(main())
