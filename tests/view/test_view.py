"""The live view, against a real run on the simulated rig (real time), in headless Chromium.

Browser tests skip, saying why, only where no Chromium is found (.ci/run installs Debian's).
"""

from __future__ import annotations

import http.client
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import pytest

NAVCTL = str(Path(sys.executable).with_name("navctl"))
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
#: a small field, and a particle 20x as responsive as navctl believes, turning 20x as fast
#: by rotational diffusion: legs take seconds
FAST_RIG = ("[sim]\nwidth_px = 320\nheight_px = 256\nstart_px = [100.0, 128.0]\n"
            "slope_um_s_per_w_mm2 = 10.0\nd_r_1_s = 0.17\n")


@dataclass
class Run:
    proc: subprocess.Popen[str]
    url: str
    token: str
    stderr: list[str] = field(default_factory=list)

    @property
    def netloc(self) -> str:
        return urlsplit(self.url).netloc

    def request(self, method: str, path: str, token: str | None = "", body: object = None,
                headers: dict[str, str] | None = None) -> tuple[int, bytes]:
        conn = http.client.HTTPConnection(self.netloc, timeout=5)
        sent = {"Host": self.netloc} | (headers or {})
        if token is not None:
            sent["Authorization"] = f"Bearer {token or self.token}"
        data = json.dumps(body).encode() if body is not None else None
        if data is not None:
            sent["Content-Type"] = "application/json"
        try:
            conn.request(method, path, body=data, headers=sent)
            response = conn.getresponse()
            if path == "/api/events" and response.status == 200:
                return response.status, b""  # a stream: its first byte is enough
            return response.status, response.read()
        finally:
            conn.close()

    def state(self) -> dict:
        status, body = self.request("GET", "/api/state")
        assert status == 200
        return json.loads(body)

    def wait_state(self, wanted: str, timeout_s: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.state()
            if state["state"] == wanted:
                return state
            time.sleep(0.05)
        raise AssertionError(f"never {wanted}: {self.state()}")

    def result(self, timeout_s: float = 30.0) -> tuple[int, dict]:
        self.proc.wait(timeout=timeout_s)
        out = self.proc.stdout.read()  # type: ignore[union-attr]
        return self.proc.returncode, json.loads(out.strip().splitlines()[-1])


@pytest.fixture
def start_run(tmp_path) -> Iterator:
    runs: list[Run] = []
    readers: list[threading.Thread] = []

    def start(*extra: str, rig: str = FAST_RIG) -> Run:
        (tmp_path / "rig.toml").write_text(rig)
        proc = subprocess.Popen(
            [NAVCTL, "--strategy", "onoff", "--view", "127.0.0.1:0", "--period", "0.1",
             "--config", "rig.toml", "--json", "--record", "rec", *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        lines: list[str] = []
        found = threading.Event()

        def read() -> None:
            for line in proc.stderr:  # type: ignore[union-attr]
                lines.append(line)
                if line.startswith("view: "):
                    found.set()

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        readers.append(reader)
        assert found.wait(30), "".join(lines)
        match = re.search(r"view: (http://\S+)/#token=(\S+)", "".join(lines))
        assert match is not None
        run = Run(proc, match.group(1), match.group(2), lines)
        runs.append(run)
        return run

    yield start
    for run in runs:
        if run.proc.poll() is None:
            run.proc.send_signal(signal.SIGTERM)
            run.proc.wait(timeout=30)
    for reader in readers:
        reader.join(timeout=5)
    for run in runs:
        run.proc.stdout.close()  # type: ignore[union-attr]
        run.proc.stderr.close()  # type: ignore[union-attr]


@pytest.fixture(scope="module")
def browser() -> Iterator:
    if CHROMIUM is None:
        pytest.skip("no Chromium found (Debian's chromium package); .ci/run installs it")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"])
        yield chromium
        chromium.close()


def open_page(browser, run: Run, width: int = 1200, height: int = 800):
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(f"{run.url}/#token={run.token}")
    page.wait_for_function("window.navctlView && window.navctlView.last && "
                           "document.getElementById('frame').naturalWidth > 0", timeout=20000)
    return page


DRAWN = """() => {
  const v = window.navctlView, img = document.getElementById('frame').getBoundingClientRect();
  const c = document.getElementById('centre').getBoundingClientRect();
  const s = v.last.step, scale = img.width / v.shape[1];
  return {dx: (c.left + c.width / 2) - (img.left + (s.x_px + 0.5) * scale),
          dy: (c.top + c.height / 2) - (img.top + (s.y_px + 0.5) * img.height / v.shape[0]),
          scale: scale, found: s.status === 'found'};
}"""


def test_the_frame_appears_with_the_detection_drawn_to_scale(browser, start_run):
    run = start_run("--max-duration", "60")
    for width, height in ((1200, 800), (700, 500)):  # scaled to the window
        page = open_page(browser, run, width, height)
        page.wait_for_function("window.navctlView.last.step.status === 'found'")
        drawn = page.evaluate(DRAWN)
        assert drawn["found"] and abs(drawn["dx"]) <= 2 and abs(drawn["dy"]) <= 2, drawn
        assert page.locator("#panel").inner_text().count("running") >= 1
        page.close()
    assert run.proc.poll() is None  # watching changed nothing


def test_the_panel_names_a_policy(browser, start_run):
    run = start_run("--max-duration", "60", "--strategy", "policy:front-30um-w40")
    page = open_page(browser, run)
    page.wait_for_function("document.getElementById('panel').innerText.includes('policy')")
    assert "policy front-30um-w40" in page.locator("#panel").inner_text()
    page.close()


def test_stop_ends_the_run_within_a_period_with_both_devices_off(browser, start_run):
    run = start_run("--max-duration", "60")
    page = open_page(browser, run)
    run.wait_state("running")
    before = run.state()["steps"]
    page.click("#stop")
    code, summary = run.result()
    assert code == 130 and summary["outcome"] == "aborted"
    assert "live view" in summary["reason"] and summary["safe_off"]["confirmed"]
    assert summary["steps"] - before <= 3  # the next tick or the one after (0.1 s each)


def test_escape_stops_too(browser, start_run):
    run = start_run("--max-duration", "60")
    page = open_page(browser, run)
    run.wait_state("running")
    page.keyboard.press("Escape")
    code, summary = run.result()
    assert code == 130 and summary["outcome"] == "aborted"


def click_at_um(page, x_um: float, y_um: float) -> None:
    """Click where the point (µm) is drawn on the image."""
    box = page.evaluate("""() => {
      const v = window.navctlView, r = document.getElementById('frame').getBoundingClientRect();
      return {left: r.left, top: r.top, sx: r.width / v.shape[1], sy: r.height / v.shape[0],
              pixel: v.pixel};
    }""")
    page.mouse.click(box["left"] + (x_um / box["pixel"] + 0.5) * box["sx"],
                     box["top"] + (y_um / box["pixel"] + 0.5) * box["sy"])


def test_a_picked_target_starts_the_run_towards_it(browser, start_run):
    run = start_run("--pick-target", "--max-duration", "3")
    page = open_page(browser, run)
    state = run.wait_state("waiting")
    assert state["intensity_w_mm2"] == 0.0
    time.sleep(0.3)  # three ticks
    assert run.state()["state"] == "waiting"  # nothing happens until the pick
    x, y = state["position_um"][0] + 12.0, state["position_um"][1] - 5.0
    click_at_um(page, x, y)
    page.click("#confirm")
    code, summary = run.result()
    assert code == 0 and summary["outcome"] in ("timeout", "reached")
    assert abs(summary["target_um"][0] - x) <= 0.5 and abs(summary["target_um"][1] - y) <= 0.5
    assert summary["E_J_mm2"] > 0  # the light was armed after the pick


def test_a_path_of_three_waypoints_is_followed_in_order(browser, start_run):
    # the view keeps real time: the three legs took 39-86 s of rig time on an idle machine
    # (mostly waiting for p to turn into the cone at each bend) and once ran out of 120 s
    # under CI's load; the test is about the order of the legs, not their speed
    run = start_run("--pick-target", "--max-duration", "300")
    page = open_page(browser, run)
    x0, y0 = run.wait_state("waiting")["position_um"]
    points = [(x0 + 8, y0), (x0 + 14, y0 + 5), (x0 + 18, y0 + 12)]  # a bend at each
    for point in points:
        click_at_um(page, *point)
    page.click("#confirm")
    code, summary = run.result(timeout_s=330)
    assert code == 0 and summary["outcome"] == "reached", summary["reason"]
    legs = summary["legs"]
    assert len(legs) == 3
    for leg, point in zip(legs, points, strict=True):
        assert abs(leg["target_um"][0] - point[0]) <= 0.5 and leg["T_s"] > 0
    assert legs[1]["r0_um"] != legs[0]["r0_um"]  # each leg starts where the last ended


ENDPOINTS = [("GET", "/api/state", None), ("GET", "/api/events", None),
             ("POST", "/api/stop", {}), ("POST", "/api/target", {"x_um": 10, "y_um": 10})]


def test_without_the_token_or_from_elsewhere_every_endpoint_refuses(start_run):
    run = start_run("--pick-target", "--max-duration", "60")
    run.wait_state("waiting")
    for method, path, body in ENDPOINTS:
        assert run.request(method, path, token=None, body=body)[0] == 401, path
        assert run.request(method, path, token="wrong", body=body)[0] == 401, path
        assert run.request(method, path, body=body,
                           headers={"Origin": "http://evil.example"})[0] == 403, path
        assert run.request(method, path, body=body,
                           headers={"Host": "evil.example:80"})[0] == 403, path  # rebinding
    assert run.request("GET", "/", token=None, headers={"Host": "evil.example"})[0] == 403
    assert run.request("GET", "/", token=None)[0] == 200
    state = run.state()
    assert state["state"] == "waiting" and state["intensity_w_mm2"] == 0.0  # untouched
    assert run.request("POST", "/api/target", body={"x_um": 1e6, "y_um": 0})[0] == 422
    run.proc.send_signal(signal.SIGINT)
    assert run.result()[0] == 130


def test_a_client_that_never_reads_does_not_slow_the_loop(start_run, tmp_path):
    run = start_run("--max-duration", "4")
    host, port = run.netloc.split(":")
    stalled = socket.create_connection((host, int(port)))
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.sendall(f"GET /api/events HTTP/1.1\r\nHost: {run.netloc}\r\nAuthorization: "
                    f"Bearer {run.token}\r\n\r\n".encode())  # and never read a byte
    try:
        code, summary = run.result()
    finally:
        stalled.close()
    assert code == 0 and summary["outcome"] == "timeout"
    assert summary["steps"] >= 38 and summary["overruns"] <= 1  # 40 ticks of 0.1 s


def test_a_broken_install_without_the_views_server_is_one_line_saying_how_to_mend(tmp_path):
    """starlette and uvicorn are core dependencies; a broken environment says what to do."""
    script = ("import sys; sys.modules['starlette'] = None\n"
              "from navctl.controller.commands.cli import main\n"
              "sys.exit(main(['--strategy', 'onoff', '--view', '0']))\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=tmp_path, timeout=60, env=os.environ)
    assert proc.returncode == 2 and "pip install starlette uvicorn" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_recorded_run_in_the_view_with_its_time_slider(browser, tmp_path):
    data = Path(__file__).resolve().parents[1] / "data" / "run_onoff"
    proc = subprocess.Popen([NAVCTL, "view", str(data)], stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path)
    try:
        line = proc.stderr.readline()  # type: ignore[union-attr]
        match = re.search(r"view: (\S+)", line)
        assert match is not None, line
        page = browser.new_page(viewport={"width": 1100, "height": 700})
        page.goto(match.group(1))
        page.wait_for_function("window.navctlView.recorded && window.navctlView.last")
        assert not page.locator("#stop").is_visible()  # nothing here reaches a device
        first = page.evaluate("window.navctlView.last.step.tick")
        page.locator("#tick").fill("60")  # the slider
        page.wait_for_function("window.navctlView.last.step.tick === 60")
        drawn = page.evaluate(DRAWN)
        assert first == 0 and abs(drawn["dx"]) <= 2 and abs(drawn["dy"]) <= 2
        page.locator("#tick").fill("80")
        page.wait_for_function("window.navctlView.last.summary !== null")
        assert "timeout" in page.locator("#summary").inner_text()
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 130
        proc.stderr.close()  # type: ignore[union-attr]


def test_after_stop_with_stalled_clients_the_process_exits_within_2_s(start_run):
    run = start_run("--max-duration", "600")
    run.wait_state("running")
    host, port = run.netloc.split(":")
    stalled = []
    for _ in range(3):  # stream clients that never read a byte
        s = socket.create_connection((host, int(port)))
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.sendall(f"GET /api/events HTTP/1.1\r\nHost: {run.netloc}\r\nAuthorization: "
                  f"Bearer {run.token}\r\n\r\n".encode())
        stalled.append(s)
    time.sleep(1.0)  # let their buffers fill
    try:
        status, _ = run.request("POST", "/api/stop", body={})
        stopped = time.monotonic()
        assert status == 200
        code, summary = run.result(timeout_s=30)
        took_s = time.monotonic() - stopped
    finally:
        for s in stalled:
            s.close()
    assert code == 130 and summary["outcome"] == "aborted"
    assert summary["safe_off"]["confirmed"]
    assert took_s < 2.0, f"{took_s:.1f} s from Stop to the exit"
