"""The live view, against a real run on the simulated rig (real time), in headless Chromium.

Browser tests skip, saying why, only where no Chromium is found (.ci/run installs Debian's).
"""

from __future__ import annotations

import contextlib
import http.client
import json
import math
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
#: the same field with the rig's own (slow) particle: always-on keeps it in view for minutes
SLOW_RIG = "[sim]\nwidth_px = 320\nheight_px = 256\nstart_px = [100.0, 128.0]\n"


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

    def wait_steps(self, steps: int, timeout_s: float = 30.0) -> dict:
        """The state once the run has made ``steps`` ticks (a condition, not a sleep)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.state()
            if state["steps"] >= steps:
                return state
            time.sleep(0.02)
        raise AssertionError(f"never {steps} steps: {self.state()}")

    def result(self, timeout_s: float = 30.0) -> tuple[int, dict]:
        self.proc.wait(timeout=timeout_s)
        out = self.proc.stdout.read()  # type: ignore[union-attr]
        return self.proc.returncode, json.loads(out.strip().splitlines()[-1])


def launch(cwd: Path, *extra: str, rig: str = FAST_RIG,
           command: str = "run") -> tuple[Run, threading.Thread]:
    """``navctl COMMAND --view`` (a run, or a campaign) on the simulated rig in ``cwd``, once
    its view URL is printed."""
    (cwd / "rig.toml").write_text(rig)
    proc = subprocess.Popen(
        [NAVCTL, command, "--strategy", "onoff", "--view", "127.0.0.1:0", "--period", "0.1",
         "--config", "rig.toml", "--json", "--record", "rec", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd)
    lines: list[str] = []
    found = threading.Event()

    def read() -> None:
        for line in proc.stderr:  # type: ignore[union-attr]
            lines.append(line)
            if line.startswith("view: "):
                found.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    assert found.wait(30), "".join(lines)
    match = re.search(r"view: (http://\S+)/#token=(\S+)", "".join(lines))
    assert match is not None
    return Run(proc, match.group(1), match.group(2), lines), reader


def finish(run: Run, reader: threading.Thread) -> None:
    if run.proc.poll() is None:
        run.proc.send_signal(signal.SIGCONT)  # in case a test left it stopped
        run.proc.send_signal(signal.SIGTERM)
        run.proc.wait(timeout=30)
    reader.join(timeout=5)
    run.proc.stdout.close()  # type: ignore[union-attr]
    run.proc.stderr.close()  # type: ignore[union-attr]


@pytest.fixture
def start_run(tmp_path) -> Iterator:
    started: list[tuple[Run, threading.Thread]] = []

    def start(*extra: str, rig: str = FAST_RIG) -> Run:
        started.append(launch(tmp_path, *extra, rig=rig))
        return started[-1][0]

    yield start
    for run, reader in started:
        finish(run, reader)


@pytest.fixture(scope="module")
def steering(tmp_path_factory) -> Iterator[Run]:
    """One run for the tests that only watch: always-on (the light on, steadily) on a slow
    rig (the particle stays in the field for minutes), running when handed over."""
    run, reader = launch(tmp_path_factory.mktemp("steering"), "--strategy", "always-on",
                         "--max-duration", "300", rig=SLOW_RIG)
    try:
        run.wait_state("running")
        yield run
    finally:
        finish(run, reader)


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


def open_page(browser, run: Run, width: int = 1200, height: int = 800,
              requests: list[str] | None = None):
    """The run's page, once it shows a frame (``requests``: every URL the page asks for)."""
    page = browser.new_page(viewport={"width": width, "height": height})
    if requests is not None:
        page.on("request", lambda request: requests.append(request.url))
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


def test_the_frame_appears_with_the_detection_drawn_to_scale(browser, steering):
    run = steering
    for width, height in ((1200, 800), (700, 500)):  # scaled to the window
        page = open_page(browser, run, width, height)
        page.wait_for_function("window.navctlView.last.step.status === 'found'")
        drawn = page.evaluate(DRAWN)
        assert drawn["found"] and abs(drawn["dx"]) <= 2 and abs(drawn["dy"]) <= 2, drawn
        assert page.locator("#panel").inner_text().count("running") >= 1
        page.close()
    assert run.proc.poll() is None  # watching changed nothing


def test_the_panel_names_a_policy(browser, start_run):
    run = start_run("--max-duration", "60", "--strategy", "policy:front-100um-w600")
    page = open_page(browser, run)
    page.wait_for_function("document.getElementById('panel').innerText.includes('policy')")
    assert "policy front-100um-w600" in page.locator("#panel").inner_text()
    page.close()


def screen_of_um(page, x_um: float, y_um: float) -> tuple[float, float]:
    """Where the point (image µm) is drawn on the screen: x = column, y = row, µm = px x
    pixel size, px from the centre of pixel (0, 0) (the image's corner is at -0.5 px)."""
    box = page.evaluate("""() => {
      const v = window.navctlView, r = document.getElementById('frame').getBoundingClientRect();
      return {left: r.left, top: r.top, sx: r.width / v.shape[1], sy: r.height / v.shape[0],
              pixel: v.last.info.pixel_size_um};
    }""")
    return (box["left"] + (x_um / box["pixel"] + 0.5) * box["sx"],
            box["top"] + (y_um / box["pixel"] + 0.5) * box["sy"])


def click_at_um(page, x_um: float, y_um: float) -> None:
    """Click where the point (µm) is drawn on the image."""
    page.mouse.click(*screen_of_um(page, x_um, y_um))


def light_shown(page) -> dict:
    """The page's light indicators and device rows, as shown."""
    return page.evaluate("""() => {
      const on = document.getElementById('light-on'), off = document.getElementById('light-off');
      const row = (role) =>
        (document.querySelector(`#devices [data-role=${role}]`) || {}).innerText;
      return {on: on.offsetParent !== null, on_class: on.className, on_text: on.innerText,
              off: off.offsetParent !== null, off_text: off.innerText,
              laser: row('laser'), aod: row('aod')};
    }""")


def assert_the_end_is_shown(page, outcome: str) -> None:
    """After the run: the outcome, the light off as the teardown read it back, no LIGHT ON, no
    "emitting" anywhere, and a Stop button that is disabled and looks it."""
    page.wait_for_function("window.navctlView.last.summary !== null", timeout=20000)
    summary = page.evaluate("window.navctlView.last.summary")
    assert summary["outcome"] == outcome and summary["safe_off"]["confirmed"]
    shown = light_shown(page)
    assert not shown["on"] and shown["off"], shown
    assert shown["off_text"] == "light off, read back at the teardown"
    assert shown["laser"].endswith("emission off (read back at the teardown)"), shown
    assert shown["aod"].endswith("RF off (read back at the teardown)"), shown
    text = page.locator("body").inner_text()
    assert "emitting" not in text.lower() and "LIGHT ON" not in text
    final = page.locator("[data-testid=final]").inner_text()
    assert f"run ended: {outcome}" in final and "light off, read back" in final
    stop = page.locator("#stop")
    assert stop.is_disabled()
    looks = page.evaluate("""() => {
      const s = getComputedStyle(document.getElementById('stop'));
      return {background: s.backgroundColor, cursor: s.cursor, line: s.textDecorationLine};
    }""")
    assert looks == {"background": "rgb(58, 61, 66)", "cursor": "not-allowed",
                     "line": "line-through"}, looks  # grey, struck through: not the red one
    page.keyboard.press("Escape")  # after the end: nothing to stop, nothing breaks
    assert page.evaluate("window.navctlView.last.summary.outcome") == outcome


def test_stop_ends_the_run_within_a_period_with_both_devices_off(browser, start_run):
    run = start_run("--max-duration", "60", "--strategy", "always-on", rig=SLOW_RIG)
    page = open_page(browser, run)
    run.wait_state("running")
    page.wait_for_function("window.navctlView.last.state.devices.aod.rf === 'on'")
    shown = light_shown(page)  # steering with the light on: LIGHT ON, as read back
    assert shown["on"] and shown["on_class"] == "on" and "LIGHT ON" in shown["on_text"], shown
    assert not shown["off"]
    before = run.state()["steps"]
    page.click("#stop")
    code, summary = run.result()
    assert code == 130 and summary["outcome"] == "aborted"
    assert "live view" in summary["reason"] and summary["safe_off"]["confirmed"]
    assert summary["steps"] - before <= 3  # the next tick or the one after (0.1 s each)
    assert_the_end_is_shown(page, "aborted")


#: several fast particles (no start_px: the seed places them), spot cycles of 0.1 s
MANY_RIG = ("[sim]\nwidth_px = 320\nheight_px = 256\nslope_um_s_per_w_mm2 = 10.0\n"
            "d_r_1_s = 0.17\n[spots]\ncycle_s = 0.1\n[many]\nmargin_um = 8.4\n")


def test_a_campaign_in_the_view_shows_every_particle_and_its_legs_and_stop_ends_it_dark(
        browser, tmp_path):
    run, reader = launch(tmp_path, "--distance", "6", "--runs", "500", "--particles", "2",
                         rig=MANY_RIG, command="campaign")
    try:
        page = open_page(browser, run)
        page.wait_for_function(
            "document.querySelectorAll('#many circle[data-testid=particle]').length === 2",
            timeout=20000)
        page.wait_for_function("document.getElementById('panel').innerText"
                               ".includes('of 500 complete')", timeout=20000)
        page.click("#stop")
        code, result = run.result()
        assert code == 130, "".join(run.stderr)[-500:]
        assert result["runs"] < 500 and result["predicted"] is None
        assert_the_end_is_shown(page, "aborted")
        assert "of 500 legs" in page.locator("#final").inner_text()
    finally:
        finish(run, reader)


def test_several_particles_each_get_the_target_picked_for_it(browser, tmp_path):
    """--pick-target --particles 3: click a particle, then its target; a refused pick says
    why beside the image; the light is armed once each has one, and each leg goes to its
    pick."""
    run, reader = launch(tmp_path, "--particles", "3", "--pick-target", "--distance", "6",
                         "--max-duration", "120", rig=MANY_RIG)
    try:
        page = open_page(browser, run)
        run.wait_state("waiting")
        page.wait_for_function(
            "document.querySelectorAll('#many circle[data-testid=particle]').length === 3",
            timeout=20000)
        assert page.locator("#pick-many").is_visible()
        assert not page.locator("#confirm").is_visible()
        particles = page.evaluate("window.navctlView.last.step.particles")
        where = {q["id"]: (q["x_um"], q["y_um"]) for q in particles}
        plan = {}
        for pid, (x, y) in where.items():  # 9 µm towards the field's centre (49, 39 µm)
            dx, dy = 49.0 - x, 39.0 - y
            n = max((dx * dx + dy * dy) ** 0.5, 1e-9)
            plan[pid] = (x + 9 * dx / n, y + 9 * dy / n)
        first, *others = sorted(where)
        page.wait_for_function("window.navctlView.last.step.particles.every("
                               "(q) => q.x_um !== undefined)")
        click_at_um(page, *plan[first])  # no particle chosen yet: nothing is sent
        assert "click a particle first" in page.locator("#pick-note").inner_text()

        def pick(pid: int, target: tuple[float, float]) -> None:
            now = {q["id"]: (q["x_um"], q["y_um"])
                   for q in page.evaluate("window.navctlView.last.step.particles")}
            click_at_um(page, *now[pid])  # select it
            page.wait_for_function(f"window.navctlView.selected === {pid}")
            assert page.locator(f"#many circle[data-id='{pid}'][data-selected=true]").count()
            click_at_um(page, *target)
            page.wait_for_function(f"window.navctlView.selected !== {pid} || "
                                   "document.getElementById('pick-note').innerText !== ''")

        pick(first, plan[first])
        page.wait_for_function("document.getElementById('pick-status').innerText"
                               f".includes('without a target: {others[0]}, {others[1]}')")
        pick(others[0], plan[first])  # on the first one's target: refused, with the reason
        note = page.locator("#pick-note").inner_text()
        assert f"particle {others[0]}: the target was refused (422" in note and \
            "overlaps" in note, note
        assert run.state()["state"] == "waiting" and run.state()["intensity_w_mm2"] == 0.0
        for pid in others:
            pick(pid, plan[pid])
        code, summary = run.result(timeout_s=150)
        assert code == 0, "".join(run.stderr)[-800:]
        assert summary["outcome"] == "reached", summary["reason"]
        for part in summary["particles"]:
            (leg,) = part["legs"]
            x, y = plan[part["id"]]
            assert abs(leg["target_um"][0] - x) <= 0.5 and abs(leg["target_um"][1] - y) <= 0.5
            assert leg["E_J_mm2"] > 0  # lit only after the last pick
    finally:
        finish(run, reader)


def test_escape_stops_too(browser, start_run):
    run = start_run("--max-duration", "60")
    page = open_page(browser, run)
    run.wait_state("running")
    page.keyboard.press("Escape")
    code, summary = run.result()
    assert code == 130 and summary["outcome"] == "aborted"
    assert_the_end_is_shown(page, "aborted")


def test_while_the_light_is_on_the_page_says_so_per_device_as_read_back(browser, steering):
    requests: list[str] = []
    page = open_page(browser, steering, requests=requests)
    page.wait_for_function("window.navctlView.last.state.devices.aod.rf === 'on'")
    shown = light_shown(page)
    assert shown["on"] and shown["on_class"] == "on" and not shown["off"], shown
    assert shown["on_text"].startswith("LIGHT ON") and "UNCONFIRMED" not in shown["on_text"]
    assert shown["laser"] == "laser (simulated, SN SIM-COBOLT-0001): emission on (read back)"
    assert shown["aod"] == "AOD (simulated, MPDS2C-SIM): RF on (read back)"
    assert steering.state()["devices"] == {"laser": {"real": False, "emission": "on"},
                                           "aod": {"real": False, "rf": "on"}}
    # one self-contained page: nothing fetched from elsewhere (it works offline), and the
    # token never in a URL (it stays in the fragment and goes in a header)
    assert requests and all(url.startswith(steering.url + "/") for url in requests), requests
    assert not any(steering.token in url.split("#")[0] for url in requests)
    page.close()


SCALE_BAR = """() => {
  const v = window.navctlView, frame = document.getElementById('frame').getBoundingClientRect();
  const bar = document.querySelector('[data-testid=scale-bar]');
  const um = parseFloat(bar.innerText), perPx = frame.width / v.shape[1];
  const expected = um / v.last.info.pixel_size_um * perPx;
  return {label: bar.innerText, um: um, width: bar.getBoundingClientRect().width,
          expected: expected, error: bar.getBoundingClientRect().width / expected - 1,
          per_px: perPx};
}"""


def test_the_scale_bar_is_a_round_length_to_scale_at_every_zoom(browser, steering):
    page = open_page(browser, steering)
    seen = []
    for zoom in ("fit", "+", "+", "+", "wheel", "-", "0"):
        if zoom == "wheel":
            box = page.locator("#viewport").bounding_box()
            page.mouse.move(box["x"] + box["width"] / 3, box["y"] + box["height"] / 3)
            page.mouse.wheel(0, -300)
        elif zoom in "+-0":
            page.keyboard.press(zoom)
        bar = page.evaluate(SCALE_BAR)
        seen.append(bar)
        print(f"scale bar at {zoom}: {bar['label']}, {bar['width']:.2f} px on screen, "
              f"expected {bar['expected']:.2f} px ({100 * bar['error']:+.3f} %), "
              f"{bar['per_px']:.2f} screen px per image px")
        assert abs(bar["error"]) <= 0.02, bar
        mantissa = bar["um"] / 10 ** math.floor(math.log10(bar["um"]))
        assert round(mantissa, 6) in (1, 2, 5) and bar["label"].endswith(" µm"), bar
        assert 60 <= bar["width"] <= 161, bar  # a bar one can read, whatever the zoom
    assert len({b["label"] for b in seen}) >= 3  # chosen anew for the zoom
    assert seen[-1]["per_px"] == pytest.approx(seen[0]["per_px"])  # "0": back to the fit
    page.close()


INSET = """() => {
  const inset = document.querySelector('[data-testid=inset]').getBoundingClientRect();
  const c = document.querySelector('[data-testid=inset-particle]').getBoundingClientRect();
  return {inset: inset.width, diameter: c.width, fraction: c.width / inset.width,
          off_x: (c.left + c.width / 2 - inset.left - inset.width / 2) / inset.width,
          off_y: (c.top + c.height / 2 - inset.top - inset.height / 2) / inset.height,
          r_px: c.width / 2, cx: c.left + c.width / 2 - inset.left,
          cy: c.top + c.height / 2 - inset.top};
}"""


def test_the_inset_follows_the_particle_at_a_quarter_of_its_width_or_more(browser, steering):
    import cv2
    import numpy as np

    page = open_page(browser, steering)
    page.wait_for_function("window.navctlView.last.step.status === 'found' && "
                           "document.getElementById('inset-particle').getAttribute('r')")
    got = page.evaluate(INSET)
    print(f"inset: particle circle {got['diameter']:.1f} px across in a {got['inset']:.1f} px "
          f"inset: {got['fraction']:.3f} of its width")
    assert got["fraction"] >= 0.25, got
    assert abs(got["off_x"]) < 0.01 and abs(got["off_y"]) < 0.01, got  # centred on it
    # and what is drawn there is the particle: dark inside the circle, bright around it (as
    # soon as the inset's image is decoded: polled)
    deadline = time.monotonic() + 10
    while True:
        got = page.evaluate(INSET)
        png = page.locator("[data-testid=inset]").screenshot()
        image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE).astype(float)
        yy, xx = np.indices(image.shape)
        r = np.hypot(xx - got["cx"], yy - got["cy"]) / got["r_px"]
        inside, around = np.median(image[r < 0.5]), np.median(image[(r > 1.2) & (r < 1.45)])
        if inside < around - 60 or time.monotonic() > deadline:
            break
    print(f"inset grey levels: {inside:.0f} inside the circle, {around:.0f} around it")
    assert inside < around - 60, (inside, around)
    page.close()


def test_the_cursor_reads_image_um_at_any_zoom(browser, steering):
    page = open_page(browser, steering)
    page.wait_for_function("window.navctlView.last.state.position_um !== null")
    for zoom in (None, "+", "+"):
        if zoom:
            page.keyboard.press(zoom)
        x, y = steering.state()["position_um"]
        x, y = x + 3.0, y - 2.0
        page.mouse.move(*screen_of_um(page, x, y))
        text = page.locator("#cursor").inner_text()
        match = re.match(r"x (-?[\d.]+), y (-?[\d.]+) µm", text)
        assert match is not None, text
        per_px = page.evaluate("document.getElementById('frame').getBoundingClientRect().width"
                               " / window.navctlView.shape[1]")
        tolerance = 0.305 / per_px + 0.01  # a screen pixel (events land on whole pixels)
        errors = abs(float(match.group(1)) - x), abs(float(match.group(2)) - y)
        print(f"cursor at zoom {zoom or 'fit'}: {text!r} for ({x:.2f}, {y:.2f}) µm, "
              f"errors {errors[0]:.3f}, {errors[1]:.3f} µm (tolerance {tolerance:.3f})")
        assert max(errors) <= tolerance, (text, x, y)
    page.close()


def test_the_plots_have_a_time_axis_and_each_quantity_its_own_scale(browser, steering):
    page = open_page(browser, steering)
    page.wait_for_function("window.navctlView.last.series.length > 20 && "
                           "window.navctlView.plots['plot-v']")
    got = page.evaluate("""() => {
      const v = window.navctlView;
      return {plots: v.plots, series: v.last.series};
    }""")
    series = got["series"]
    d_plot, v_plot = got["plots"]["plot-d"], got["plots"]["plot-v"]
    for plot in (d_plot, v_plot):
        assert len(plot["time_ticks"]) >= 3
        lo, hi = plot["t"]
        assert lo <= series[0][0] and hi >= series[-1][0]
    for plot, side, col, label in ((d_plot, "left", 1, "d (µm)"), (v_plot, "left", 2, "v (µm/s)"),
                                   (v_plot, "right", 3, "I (W/mm²)")):
        values = [s[col] for s in series if s[col] is not None]
        axis = plot[side]
        assert axis["label"] == label and len(axis["ticks"]) >= 3
        lo, hi = axis["range"]
        print(f"{label}: axis {lo:g}..{hi:g}, data up to {max(values):.3g}")
        assert lo <= min(values) and max(values) <= hi
        assert max(values) >= 0.4 * hi, (label, axis)  # the line fills its own axis
    assert v_plot["left"]["range"] != v_plot["right"]["range"]  # two scales, not one
    page.close()


def test_a_silent_or_lost_run_is_never_shown_as_light_off(browser, start_run):
    """What was confirmed off stops counting when no read-back comes (the process stopped)
    and when the page loses the run (the process is gone): possibly on, not off."""
    run = start_run("--pick-target", "--max-duration", "60")
    page = open_page(browser, run)
    run.wait_state("waiting")
    page.wait_for_function("window.navctlView.last.state.devices.laser.emission === 'off'")
    shown = light_shown(page)
    assert shown["off"] and shown["off_text"] == "light off (read back)" and not shown["on"]
    run.proc.send_signal(signal.SIGSTOP)  # silent: no step, no read-back
    try:
        page.wait_for_function("document.getElementById('light-on').offsetParent !== null",
                               timeout=15000)
        shown = light_shown(page)
        assert shown["on_class"] == "unknown" and "UNCONFIRMED" in shown["on_text"], shown
        assert "no read-back for" in shown["on_text"] and not shown["off"]
        assert "emission unknown" in shown["laser"] and "RF unknown" in shown["aod"]
    finally:
        run.proc.send_signal(signal.SIGCONT)
    page.wait_for_function("document.getElementById('light-off').offsetParent !== null",
                           timeout=15000)  # read back again
    run.proc.kill()  # gone, without a summary
    run.proc.wait(timeout=30)
    page.wait_for_function("document.getElementById('light-on').offsetParent !== null",
                           timeout=15000)
    shown = light_shown(page)
    assert shown["on_class"] == "unknown" and "lost its connection" in shown["on_text"], shown
    assert "connection to the run was lost" in page.locator("#banner").inner_text()
    assert not page.locator("#stop").is_disabled()  # no end was seen: nothing says it ended


def test_zoomed_in_a_picked_target_starts_the_run_towards_it(browser, start_run):
    run = start_run("--pick-target", "--max-duration", "3")
    page = open_page(browser, run)
    state = run.wait_state("waiting")
    assert state["intensity_w_mm2"] == 0.0
    run.wait_steps(state["steps"] + 3)  # three ticks later
    assert run.state()["state"] == "waiting"  # nothing happens until the pick
    x0, y0 = state["position_um"]
    x, y = x0 + 12.0, y0 - 5.0
    fit = page.evaluate(SCALE_BAR)["per_px"]
    page.mouse.move(*screen_of_um(page, (x0 + x) / 2, (y0 + y) / 2))
    page.mouse.wheel(0, -400)  # zoom in about the pointer
    page.click("#zoom-in")  # and once more with the button
    zoomed = page.evaluate(SCALE_BAR)["per_px"]
    assert zoomed >= 2.5 * fit, (fit, zoomed)
    sx, sy = screen_of_um(page, x, y)
    box = page.locator("#viewport").bounding_box()
    assert box["x"] < sx < box["x"] + box["width"] and box["y"] < sy < box["y"] + box["height"]
    page.mouse.move(sx, sy)  # a drag pans and picks nothing
    page.mouse.down()
    page.mouse.move(sx - 30, sy - 20, steps=4)
    page.mouse.up()
    assert page.evaluate("window.navctlView.picked.length") == 0
    click_at_um(page, x, y)  # where the point is drawn now, panned and zoomed
    picked = page.evaluate("window.navctlView.picked")
    assert len(picked) == 1
    print(f"zoomed {zoomed / fit:.2f}x: picked ({picked[0][0]:.3f}, {picked[0][1]:.3f}) µm for "
          f"({x:.3f}, {y:.3f}) µm")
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


def test_a_pick_naming_a_particle_in_a_run_of_one_is_refused_and_changes_nothing(start_run):
    run = start_run("--pick-target", "--max-duration", "60")
    x0, y0 = run.wait_state("waiting")["position_um"]
    status, body = run.request("POST", "/api/target",
                               body={"particle": 0, "x_um": x0 + 10.0, "y_um": y0})
    assert status == 422 and "steers one particle" in json.loads(body)["error"]
    status, body = run.request("POST", "/api/target",
                               body={"particle": "0", "x_um": x0 + 10.0, "y_um": y0})
    assert status == 422 and "particle" in json.loads(body)["error"]  # a whole number
    state = run.state()
    assert state["state"] == "waiting" and state["intensity_w_mm2"] == 0.0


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


@contextlib.contextmanager
def recorded_view(browser, run_dir: Path, cwd: Path) -> Iterator:
    """``navctl view RUN_DIR`` and its page, once the recording is shown; after the block,
    SIGINT ends the view with 130."""
    proc = subprocess.Popen([NAVCTL, "view", str(run_dir)], stderr=subprocess.PIPE, text=True,
                            cwd=cwd)
    try:
        line = proc.stderr.readline()  # type: ignore[union-attr]
        match = re.search(r"view: (\S+)", line)
        assert match is not None, line
        page = browser.new_page(viewport={"width": 1100, "height": 700})
        page.goto(match.group(1))
        page.wait_for_function("window.navctlView.recorded && window.navctlView.last")
        yield page
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 130
        proc.stderr.close()  # type: ignore[union-attr]


def test_a_recorded_run_in_the_view_with_its_time_slider(browser, tmp_path):
    # run_onoff_v1: recorded by an earlier navctl (one TIFF a tick, no read-backs)
    data = Path(__file__).resolve().parents[1] / "data" / "run_onoff_v1"
    with recorded_view(browser, data, tmp_path) as page:
        assert not page.locator("#stop").is_visible()  # nothing here reaches a device
        first = page.evaluate("window.navctlView.last.step.tick")
        page.locator("#tick").fill("60")  # the slider
        page.wait_for_function("window.navctlView.last.step.tick === 60")
        drawn = page.evaluate(DRAWN)
        assert first == 0 and abs(drawn["dx"]) <= 2 and abs(drawn["dy"]) <= 2
        shown = light_shown(page)  # a recording from before read-backs were recorded
        assert shown["on"] and shown["on_class"] == "unknown" and not shown["off"], shown
        assert "UNCONFIRMED" in shown["on_text"] and "not in the recording" in shown["on_text"]
        # and before the devices' identities were: what it was is all there is
        assert shown["laser"] == "laser (simulated): emission unknown " \
                                 "(not in the recording: may have been on)", shown
        page.locator("#tick").fill("80")
        page.wait_for_function("window.navctlView.last.summary !== null")
        assert "timeout" in page.locator("#summary").inner_text()
        shown = light_shown(page)  # the last tick: the teardown's read-back, from the summary
        assert shown["off"] and not shown["on"] and "timeout" in page.locator("#final").inner_text()
        page.locator("#tick").fill("40")  # back: no end shown
        page.wait_for_function("window.navctlView.last.step.tick === 40")
        assert not page.locator("#final").is_visible() and light_shown(page)["on"]


def test_a_recorded_run_shows_its_labels_and_the_light_it_read_back(browser, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(Path(__file__).resolve().parents[1] / "data" / "run_onoff", run)
    header = json.loads((run / "run.json").read_text())
    header |= {"experiment": {"sample": "lutidine <b>28.6 %</b>"}, "note": "focus checked"}
    (run / "run.json").write_text(json.dumps(header))
    with recorded_view(browser, run, tmp_path) as page:
        panel = page.locator("#panel").inner_text()
        assert "lutidine <b>28.6 %</b>" in panel and "focus checked" in panel  # as text
        page.locator("#tick").fill("30")
        page.wait_for_function("window.navctlView.last.step.tick === 30")
        shown = light_shown(page)  # a lit tick, as the devices confirmed it
        assert shown["on"] and shown["on_class"] != "unknown", shown
        assert shown["laser"].endswith("emission on (recorded read-back)"), shown


def test_a_recorded_many_particle_run_draws_every_particle_with_its_id_and_target(
        browser, tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text("[sim]\nwidth_px = 320\nheight_px = 256\n[many]\nmargin_um = 8.4\n")
    made = subprocess.run([NAVCTL, "--config", str(rig), "--particles", "3", "--distance", "6",
                           "--seed", "1", "--record", str(tmp_path / "runs")],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert made.returncode == 0, made.stderr[-500:]
    (run,) = (tmp_path / "runs").iterdir()
    with recorded_view(browser, run, tmp_path) as page:
        page.locator("#tick").fill("10")
        page.wait_for_function("window.navctlView.last.step.tick === 10")
        step = page.evaluate("window.navctlView.last.step")
        drawn = page.evaluate("""() => [...document.querySelectorAll(
            '#many circle[data-testid=particle]')].map((c) => ({id: +c.dataset.id,
            x: +c.getAttribute('cx'), y: +c.getAttribute('cy'), lit: c.dataset.lit}))""")
        recorded = {p["id"]: p for p in step["particles"] if p.get("x_px") is not None}
        assert len(drawn) == len(recorded) == 3
        for circle in drawn:  # each where the recording has it, lit as its spot was
            p = recorded[circle["id"]]
            assert abs(circle["x"] - p["x_px"]) < 1e-6 and abs(circle["y"] - p["y_px"]) < 1e-6
            assert circle["lit"] == ("true" if (p.get("intensity_w_mm2") or 0) > 0 else "false")
        labels = page.evaluate(
            "() => [...document.querySelectorAll('#many text')].map((t) => t.textContent)")
        assert sorted(labels) == sorted(str(i) for i in recorded)
        assert page.locator("#many circle:not([data-testid])").count() == 3  # the targets
        assert "3 steered" in page.locator("#panel").inner_text()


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
    run.wait_steps(run.state()["steps"] + 10)  # ten snapshots sent: their buffers fill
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


def test_the_end_is_sent_even_when_it_is_published_while_a_snapshot_is_on_its_way():
    """The summary published between a snapshot's making and its sending is sent after it
    (it once ended the stream unsent: the page never saw the end)."""
    import asyncio

    from navctl.controller.view.server import ViewServer

    async def two() -> list[dict]:
        server = ViewServer("127.0.0.1", 0, None)  # never started: only its stream is read
        stream = server._stream()
        first = json.loads((await stream.__anext__())[6:])
        server.on_end({"outcome": "aborted", "reason": "stopped by the live view",
                       "safe_off": {"laser_off": True, "aod_rf_off": True, "confirmed": True}})
        second = json.loads((await asyncio.wait_for(stream.__anext__(), 5))[6:])
        return [first, second]

    got: list[list[dict]] = []  # in a thread of its own (Playwright's loop may run in this one)
    reader = threading.Thread(target=lambda: got.append(asyncio.run(two())))
    reader.start()
    reader.join(timeout=30)
    first, second = got[0]
    assert first["summary"] is None and second["summary"]["outcome"] == "aborted"
    assert second["state"]["devices"]["laser"]["emission"] == "off"  # the teardown's read-back
