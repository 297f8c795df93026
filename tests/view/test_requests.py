"""What reaches the live view's two endpoints that act: any body, any size, any nesting.

A real server (uvicorn, on loopback, in this process) with a real LiveControl, and a stand-in
for the loop that answers picks with the loop's own check
(:func:`navctl.controller.live.loop.check_targets`). Property: every body gets 2xx/4xx (never
500, never a traceback), and a pick is taken only when it is a JSON object of finite numbers
(``x_um``/``y_um``, or ``waypoints_um`` of pairs) that the loop accepts; otherwise nothing
changes and the run keeps waiting.
"""

from __future__ import annotations

import http.client
import json
import math
import socket
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navctl.controller.live.control import LiveControl
from navctl.controller.live.loop import check_targets
from navctl.controller.view.server import MAX_BODY_BYTES, MAX_WAYPOINTS, ViewServer, parse_address
from navctl.hardware.errors import ConfigError

FIELD_UM = (100.0, 80.0)
PARTICLE_UM = np.array([20.0, 20.0])
RADIUS_UM = 2.1


class StandInLoop:
    """Takes offered targets like the loop's wait does, checks them with the loop's rule."""

    def __init__(self, control: LiveControl) -> None:
        self.control = control
        self.taken: list[tuple[list[tuple[float, float]], int | None]] = []  # points, particle
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.005):
            offer = self.control.take_offer()
            if offer is None:
                continue
            offered = list(offer.points_um)
            try:
                check_targets([np.array(p) for p in offered], PARTICLE_UM, FIELD_UM, RADIUS_UM)
            except ConfigError as exc:
                self.control.answer(str(exc))
                continue
            self.taken.append((offered, offer.particle))
            self.control.answer(None)
            self.control.set_waiting(True)  # wait again: the next example

    def stop(self) -> None:
        self._stop.set()
        self.thread.join()


@pytest.fixture(scope="module")
def view() -> Iterator[tuple[ViewServer, StandInLoop]]:
    control = LiveControl()
    control.set_waiting(True)
    server = ViewServer("127.0.0.1", 0, control)
    server.start()
    loop = StandInLoop(control)
    try:
        yield server, loop
    finally:
        loop.stop()
        server.stop()


def post(server: ViewServer, path: str, body: bytes,
         headers: dict[str, str] | None = None) -> tuple[int, dict[str, Any]]:
    netloc = f"127.0.0.1:{server.port}"
    conn = http.client.HTTPConnection(netloc, timeout=10)
    try:
        conn.request("POST", path, body=body, headers={
            "Host": netloc, "Authorization": f"Bearer {server.token}",
            "Content-Type": "application/json"} | (headers or {}))
        response = conn.getresponse()
        data = response.read()
    finally:
        conn.close()
    try:
        return response.status, json.loads(data)
    except ValueError:
        return response.status, {"raw": data[:200]}


def valid_pick(body: Any) -> tuple[list[tuple[float, float]], int | None] | None:
    """The points and particle of a body the contract accepts (shape and types only), else
    None: a point or waypoints, each with an optional ``particle``, a whole number >= 0."""
    def number(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) \
            and abs(v) < 1e300

    if not isinstance(body, dict):
        return None
    particle = body.get("particle")
    if "particle" in body and not (type(particle) is int and 0 <= particle <= 2**31):
        return None
    keys = set(body) - {"particle"}
    if keys == {"x_um", "y_um"} and all(number(body[k]) for k in keys):
        return [(float(body["x_um"]), float(body["y_um"]))], particle
    if keys == {"waypoints_um"}:
        w = body["waypoints_um"]
        if isinstance(w, list) and 1 <= len(w) <= MAX_WAYPOINTS and all(
                isinstance(p, list) and len(p) == 2 and all(number(v) for v in p) for p in w):
            return [(float(p[0]), float(p[1])) for p in w], particle
    return None


def accepted_by_the_loop(points: list[tuple[float, float]]) -> bool:
    try:
        check_targets([np.array(p) for p in points], PARTICLE_UM, FIELD_UM, RADIUS_UM)
    except ConfigError:
        return False
    return True


SCALARS = (st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False)
           | st.floats(0, 100) | st.text(max_size=6))
JSON = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                    | st.dictionaries(st.sampled_from(["x_um", "y_um", "waypoints_um", "x",
                                                       "particle"]),
                                      inner, max_size=3), max_leaves=12)
PICKS = st.one_of(
    st.fixed_dictionaries({"x_um": st.floats(-10, 120), "y_um": st.floats(-10, 90)}),
    st.fixed_dictionaries({"x_um": st.floats(-10, 120), "y_um": st.floats(-10, 90),
                           "particle": st.integers(-2, 5) | st.booleans() | st.text(max_size=2)
                           | st.floats(0, 3)}),
    st.fixed_dictionaries({"waypoints_um": st.lists(
        st.lists(st.floats(-10, 120) | st.integers(-10, 120), min_size=2, max_size=2),
        min_size=1, max_size=5)}),
    JSON)


@settings(max_examples=300)
@given(PICKS)
def test_every_body_gets_4xx_or_is_a_pick_the_loop_took(view, body):
    server, loop = view
    before = len(loop.taken)
    status, reply = post(server, "/api/target", json.dumps(body).encode())
    pick = valid_pick(body)
    points = pick[0] if pick is not None else None
    if points is not None and accepted_by_the_loop(points):
        assert status == 200, reply
        assert loop.taken[-1] == pick and len(loop.taken) == before + 1
    else:
        assert status in (409, 422), (status, reply)
        assert len(loop.taken) == before and server.control.waiting  # nothing changed
    if points is not None and not accepted_by_the_loop(points):
        assert status == 422 and reply["error"]  # refused by the request, with the reason


@pytest.mark.parametrize("body, what", [
    (b'{"waypoints_um": ["99"]}', "a string split into characters"),
    (b'{"x_um": "10", "y_um": 10}', "a string as a number"),
    (b'{"x_um": true, "y_um": 10}', "a boolean as a number"),
    (b'{"x_um": ' + b"9" * 400 + b', "y_um": 10}', "a 400-digit integer"),
    (b'{"x_um": NaN, "y_um": 10}', "NaN"),
    (b'{"x_um": Infinity, "y_um": 10}', "Infinity"),
    (b"[" * 30000 + b"]" * 30000, "nesting 30,000 deep (under the size bound)"),
    (b'{"x_um": 20.5, "y_um": 20.5}', "a target on the particle"),
    (b'{"waypoints_um": [[50, 50], [50, 50]]}', "two equal waypoints"),
    (b'{"waypoints_um": ' + json.dumps([[10, 10]] * (MAX_WAYPOINTS + 1)).encode() + b"}",
     "too many waypoints"),
    (b"not json", "not JSON"),
    (b"\xff\xfe", "not UTF-8"),
])
def test_a_malformed_or_refused_pick_is_422_and_changes_nothing(view, body, what):
    server, loop = view
    before = len(loop.taken)
    status, reply = post(server, "/api/target", body)
    assert status == 422, (what, status, reply)
    assert len(loop.taken) == before and server.control.waiting


def declared_only(server: ViewServer, path: str, length: int | str) -> int:
    """The status of a POST that declares ``length`` bytes and sends none of them: only a
    refusal before the body is read can answer it. (Bytes the server leaves unread when it
    closes make the kernel reset the connection, which can discard the reply before the
    client reads it: so none are sent.)"""
    netloc = f"127.0.0.1:{server.port}"
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        sock.sendall(f"POST {path} HTTP/1.1\r\nHost: {netloc}\r\nAuthorization: Bearer "
                     f"{server.token}\r\nContent-Type: application/json\r\n"
                     f"Content-Length: {length}\r\n\r\n".encode())
        reply = sock.makefile("rb").readline()
    return int(reply.split()[1])


def test_bodies_over_the_bound_are_refused_before_they_are_read(view):
    server, _loop = view
    assert declared_only(server, "/api/target", 200_000) == 413
    assert declared_only(server, "/api/stop", MAX_BODY_BYTES + 1) == 413
    assert server.control.stop_reason is None
    # a declared length that is not a number: refused (by the HTTP layer, uvicorn, with 400;
    # sent with a body, the body it leaves unread reset the connection once in CI)
    assert declared_only(server, "/api/target", "abc") in (400, 413)
    assert server.control.stop_reason is None


def test_a_wildcard_address_is_refused_saying_to_name_the_interface():
    for text in ("0.0.0.0:8765", "[::]:8765"):
        with pytest.raises(ConfigError, match="name the one to serve on"):
            parse_address(text)
    for text in ("", ":", "host:", "²", "8765x"):
        with pytest.raises(ConfigError, match=r"expected \[HOST:\]PORT"):
            parse_address(text)


def test_a_port_in_use_says_so_in_one_line(view):
    server, _ = view
    taken = ViewServer("127.0.0.1", server.port, None)
    with pytest.raises(ConfigError, match="in use by another program"):
        taken.start()


@pytest.fixture(scope="module")
def stop_view() -> Iterator[ViewServer]:
    server = ViewServer("127.0.0.1", 0, LiveControl())
    server.start()
    try:
        yield server
    finally:
        server.stop()


@settings(max_examples=150)
@given(st.one_of(JSON, st.binary(max_size=200)))
def test_any_body_to_stop_is_answered_and_only_ever_stops(stop_view, body):
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    status, reply = post(stop_view, "/api/stop", data)
    assert status == 200, (status, reply)  # a stop needs no body; whatever was sent, it stops
    assert stop_view.control.stop_reason == "the live view"
    assert not stop_view.control.waiting and stop_view.control.take_offer() is None
