"""``navctl calibrate propulsion --view --record``: the same page and the same run directory as a
run, the level in progress shown, and Stop ending it as SIGINT would, light off."""

from __future__ import annotations

import http.client
import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

NAVCTL = str(Path(sys.executable).with_name("navctl"))


def request(netloc: str, token: str, method: str, path: str) -> tuple[int, bytes]:
    conn = http.client.HTTPConnection(netloc, timeout=10)
    try:
        conn.request(method, path, body=b"{}" if method == "POST" else None,
                     headers={"Host": netloc, "Authorization": f"Bearer {token}",
                              "Content-Type": "application/json"})
        response = conn.getresponse()
        if path == "/api/events":
            return response.status, response.readline() + response.readline()
        return response.status, response.read()
    finally:
        conn.close()


def test_a_calibration_is_watched_and_stopped_in_the_live_view(tmp_path):
    (tmp_path / "rig.toml").write_text("[sim]\nwidth_px = 320\nheight_px = 256\n")
    proc = subprocess.Popen(
        [NAVCTL, "calibrate", "propulsion", "--config", "rig.toml", "--view", "127.0.0.1:0",
         "--record", "rec", "--dwell", "600", "--period", "0.1", "--out", "c.json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while not any(line.startswith("view: ") for line in lines):
            assert time.monotonic() < deadline and proc.poll() is None, "".join(lines)
            time.sleep(0.05)
        match = re.search(r"view: (http://\S+)/#token=(\S+)", "".join(lines))
        assert match is not None
        netloc, token = urlsplit(match.group(1)).netloc, match.group(2)
        while True:
            status, body = request(netloc, token, "GET", "/api/state")
            state = json.loads(body)
            if state["state"] == "running" and state["position_um"] is not None:
                break
            assert time.monotonic() < deadline, state
            time.sleep(0.1)
        status, first = request(netloc, token, "GET", "/api/events")
        snapshot = json.loads(first.decode().split("data: ", 1)[1])
        assert snapshot["info"]["notes"]["level"].startswith("level 1 of 10")
        assert snapshot["info"]["strategy"] == "calibrate propulsion"
        status, _ = request(netloc, token, "POST", "/api/stop")
        assert status == 200
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        reader.join(timeout=5)
        proc.stdout.close()  # type: ignore[union-attr]
        proc.stderr.close()  # type: ignore[union-attr]
    assert proc.returncode == 130, "".join(lines)
    assert not (tmp_path / "c.json").exists()  # stopped: no calibration written
    (run_dir,) = (tmp_path / "rec").iterdir()
    ended = json.loads((run_dir / "summary.json").read_text())
    assert ended["outcome"] == "aborted" and ended["safe_off"]["confirmed"]
