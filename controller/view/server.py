"""The live view: a page in the browser that shows what the controller sees, and the two
requests it may make of a run (stop; the target, while the run waits for one).

Safety, in order of the checks every request goes through:

* The server binds to loopback unless told otherwise (a warning is printed when it is not).
* A request whose ``Host`` is not the bound ``host:port`` (or ``localhost:port`` for a
  loopback bind), or whose ``Origin`` is present and is not the view's own, gets 403 and
  changes nothing: another page in the same browser, or DNS rebinding, cannot reach the run.
* Every endpoint but the bare page needs ``Authorization: Bearer TOKEN`` (else 401). The
  token is fresh for each run and printed once on stderr, in the page's URL fragment (never
  sent to a server by the browser).
* The only request that can arm the light is a target pick in state ``waiting``.

The loop hands over its newest step and frame with :meth:`ViewServer.publish` (two
assignments and a wake-up call: it never waits). JPEG encoding and sending happen in the
server's own thread; a slow client gets the newest snapshot when it is ready for one, and
misses the ones in between.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hmac
import ipaddress
import json
import logging
import math
import secrets
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from importlib import resources
from typing import Any

from navctl.controller.live.control import LiveControl
from navctl.controller.output import json_safe
from navctl.hardware.errors import ConfigError

log = logging.getLogger(__name__)

#: Points of the trajectory and of the time series kept for the page (older ones thinned).
MAX_POINTS = 2000
SERIES = 600


def _missing_extra() -> ConfigError:
    return ConfigError("the live view needs its extra: pip install 'navctl[view]' (starlette "
                       "and uvicorn)")


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` (HOST defaults to 127.0.0.1; PORT 0 picks a free port)."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    try:
        number = int(port)
    except ValueError:
        raise ConfigError(f"--view {text!r}: expected [HOST:]PORT, e.g. 8765 or "
                          "127.0.0.1:8765") from None
    if not 0 <= number <= 65535:
        raise ConfigError(f"--view {text!r}: the port must be in 0..65535")
    return host, number


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ViewServer:
    """Serves the page and its API for one run (see the module docstring)."""

    def __init__(self, host: str, port: int, control: LiveControl | None,
                 state_of: Callable[[], str], info_of: Callable[[], dict[str, Any]],
                 field_um: Callable[[], tuple[float, float] | None],
                 recorded: Any = None) -> None:
        """``recorded``: a :class:`~navctl.controller.offline.recorded.RecordedRun` to show tick by
        tick instead of a live run (``control`` is then None: nothing reaches a device)."""
        try:
            import starlette  # noqa: F401
            import uvicorn  # noqa: F401
        except ImportError:
            raise _missing_extra() from None
        self.host, self.port = host, port
        self.control, self.state_of, self.info_of = control, state_of, info_of
        self.field_um = field_um
        self.recorded = recorded
        self.token = secrets.token_urlsafe(24)
        self._newest: tuple[dict[str, Any], Any] | None = None
        self._version = 0
        self._final: dict[str, Any] | None = None
        self._trajectory: deque[tuple[float, float]] = deque()
        self._series: deque[tuple[float, float | None, float, float]] = deque(maxlen=SERIES)
        self._every = 1  # keep every n-th trajectory point (n doubles when the list is full)
        self._seen = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Event | None = None
        self._jpeg: tuple[int, str | None] = (-1, None)
        self._server: Any = None
        self._thread: threading.Thread | None = None

    # -- the loop's side (never blocks) --------------------------------------------------------

    def publish(self, step: dict[str, Any], image: Any) -> None:
        """The loop's newest step and frame; called from the loop's thread."""
        self._newest = (step, image)
        self._version += 1
        if step.get("x_px") is not None and step.get("status") == "found":
            self._seen += 1
            if self._seen % self._every == 0:
                self._trajectory.append((step["x_px"], step["y_px"]))
                if len(self._trajectory) > MAX_POINTS:  # thin: every other point
                    self._trajectory = deque(list(self._trajectory)[::2])
                    self._every *= 2
        self._series.append((step.get("t_s", 0.0), step.get("distance_um"),
                             step.get("v_um_s", 0.0), step.get("intensity_w_mm2", 0.0)))
        self._poke()

    def finish(self, summary: dict[str, Any]) -> None:
        """The run's summary: the page keeps the last frame and shows it."""
        self._final = summary
        self._version += 1
        self._poke()

    def _poke(self) -> None:
        loop, wake = self._loop, self._wake
        if loop is not None and wake is not None:
            with contextlib.suppress(RuntimeError):  # the server has stopped
                loop.call_soon_threadsafe(wake.set)

    # -- the server ----------------------------------------------------------------------------

    @property
    def url(self) -> str:
        return f"http://{self._url_host}:{self.port}/#token={self.token}"

    @property
    def _url_host(self) -> str:
        return f"[{self.host}]" if ":" in self.host else self.host

    def start(self) -> None:
        import uvicorn

        config = uvicorn.Config(self._app(), host=self.host, port=self.port, log_level="warning",
                                lifespan="off", access_log=False)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="live-view", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 10.0
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise ConfigError(f"--view {self.host}:{self.port}: the view cannot listen "
                                  "there (in use, or not an address of this machine)")
            time.sleep(0.01)
        self.port = self._server.servers[0].sockets[0].getsockname()[1]

    def stop(self, linger_s: float = 0.0) -> None:
        """Stop serving (after ``linger_s``, so a page can fetch the summary)."""
        if self._server is None:
            return
        if linger_s > 0:
            time.sleep(linger_s)
        self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=3.0)

    def _allowed_hosts(self) -> set[str]:
        hosts = {f"{self._url_host}:{self.port}"}
        if is_loopback(self.host):
            hosts |= {f"localhost:{self.port}", f"127.0.0.1:{self.port}"}
        return hosts

    def _refused(self, request: Any, need_token: bool = True) -> Any:
        """The response that refuses ``request``, or None when it may go on."""
        from starlette.responses import JSONResponse

        hosts = self._allowed_hosts()
        origin = request.headers.get("origin")
        if request.headers.get("host") not in hosts or (
                origin is not None and origin not in {f"http://{h}" for h in hosts}):
            return JSONResponse({"error": "forbidden: not this view's host or origin"}, 403)
        if need_token:
            given = request.headers.get("authorization", "")
            if not hmac.compare_digest(given.encode(), f"Bearer {self.token}".encode()):
                return JSONResponse({"error": "unauthorized: the run's token is needed"}, 401)
        return None

    def _app(self) -> Any:
        from starlette.applications import Starlette
        from starlette.requests import Request
        from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
        from starlette.routing import Route

        page = resources.files("navctl.controller.view").joinpath("page.html").read_text()

        async def index(request: Request) -> Response:
            return self._refused(request, need_token=False) or HTMLResponse(page)

        async def state(request: Request) -> Response:
            return self._refused(request) or JSONResponse(json_safe(self.state()))

        async def stop(request: Request) -> Response:
            if refused := self._refused(request):
                return refused  # type: ignore[no-any-return]
            if self.control is None:
                return JSONResponse({"error": "this view controls no run"}, 409)
            self.control.request_stop("the live view")
            log.warning("stop requested from the live view")
            return JSONResponse({"ok": True})

        async def target(request: Request) -> Response:
            if refused := self._refused(request):
                return refused  # type: ignore[no-any-return]
            try:
                body = await request.json()
                given = body["waypoints_um"] if "waypoints_um" in body else [
                    [body["x_um"], body["y_um"]]]
                points = [(float(x), float(y)) for x, y in given]
            except (ValueError, KeyError, TypeError):
                return JSONResponse({"error": 'expected {"x_um": X, "y_um": Y} or '
                                     '{"waypoints_um": [[x, y], ...]}'}, 422)
            field = self.field_um()
            if not points or len(points) > 100 or field is None or not all(
                    math.isfinite(x) and math.isfinite(y) and 0 <= x <= field[0]
                    and 0 <= y <= field[1] for x, y in points):
                return JSONResponse({"error": "a point outside the camera's field"}, 422)
            if self.control is None or not self.control.offer_targets(points):
                return JSONResponse({"error": "the run is not waiting for a target"}, 409)
            log.warning("target set from the live view: %s µm", points)
            return JSONResponse({"ok": True, "waypoints_um": points})

        async def recording(request: Request) -> Response:
            if refused := self._refused(request):
                return refused  # type: ignore[no-any-return]
            if self.recorded is None:
                return JSONResponse({"error": "a live run, not a recording"}, 404)
            return JSONResponse(json_safe(self.recorded.info()))

        async def recorded(request: Request) -> Response:
            if refused := self._refused(request):
                return refused  # type: ignore[no-any-return]
            if self.recorded is None:
                return JSONResponse({"error": "a live run, not a recording"}, 404)
            try:
                tick = int(request.query_params.get("tick", "0"))
            except ValueError:
                return JSONResponse({"error": "tick must be a whole number"}, 422)
            tick = min(max(tick, 0), len(self.recorded) - 1)
            return JSONResponse(json_safe(self.recorded_snapshot(tick)))

        async def events(request: Request) -> Response:
            if refused := self._refused(request):
                return refused  # type: ignore[no-any-return]
            return StreamingResponse(self._stream(), media_type="text/event-stream",
                                     headers={"Cache-Control": "no-store"})

        return Starlette(routes=[
            Route("/", index), Route("/api/state", state), Route("/api/events", events),
            Route("/api/recording", recording), Route("/api/recorded", recorded),
            Route("/api/stop", stop, methods=["POST"]),
            Route("/api/target", target, methods=["POST"]),
        ])

    async def _stream(self) -> AsyncIterator[str]:
        """One ``data:`` line per new snapshot; a slow reader skips to the newest."""
        self._loop = asyncio.get_running_loop()
        if self._wake is None:
            self._wake = asyncio.Event()
        sent = -1
        while True:
            if self._version == sent:
                self._wake.clear()
                try:
                    await asyncio.wait_for(self._wake.wait(), timeout=5.0)
                except TimeoutError:
                    yield ": keep-alive\n\n"
                    continue
            sent = self._version
            yield "data: " + json.dumps(json_safe(self.snapshot())) + "\n\n"
            if self._final is not None:
                return

    # -- what the page is sent -----------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        """The contract's state object (DESIGN.md, Live view)."""
        step = self._newest[0] if self._newest is not None else {}
        info = self.info_of()
        waypoints = info.get("waypoints_um") or []
        return contract_state(self.state_of(), step, info["pixel_size_um"], waypoints,
                              waypoints[0] if waypoints else None,
                              step.get("tick", -1) + 1 if step else 0)

    def snapshot(self) -> dict[str, Any]:
        step, image = self._newest if self._newest is not None else ({}, None)
        return {"state": self.state(), "step": {k: v for k, v in step.items()
                                                if k != "stage_ms"},
                "info": self.info_of() | {"field_um": self.field_um()},
                "frame": self._encoded(image), "shape": list(getattr(image, "shape", ())),
                "trajectory_px": list(self._trajectory), "series": list(self._series),
                "summary": self._final}

    def recorded_snapshot(self, k: int) -> dict[str, Any]:
        """The snapshot of tick ``k`` of the recording, as the live one would have been."""
        run = self.recorded
        step = run.steps[k]
        image = run.frame(k)
        last = k == len(run) - 1
        state = contract_state(
            (run.summary or {}).get("outcome", "running") if last else "running", step,
            run.pixel_size_um, run.info()["waypoints_um"], run.start.get("target_um"), k + 1)
        frame = jpeg_base64(image, quality=85) if image is not None else None
        return {"state": state, "step": {k_: v for k_, v in step.items() if k_ != "stage_ms"},
                "info": run.info() | {"leg": step.get("leg", 0)}, "frame": frame,
                "shape": list(image.shape) if image is not None else list(run.shape or ()),
                "trajectory_px": run.trajectory_px(k), "series": run.series(k),
                "summary": run.summary if last else None}

    def _encoded(self, image: Any) -> str | None:
        """The frame as base64 JPEG, encoded once per snapshot whoever asks."""
        if image is None:
            return self._jpeg[1]
        version = self._version
        if self._jpeg[0] != version:
            self._jpeg = (version, jpeg_base64(image, quality=80))
        return self._jpeg[1]


def contract_state(state: str, step: dict[str, Any], pixel_size_um: float,
                   waypoints_um: list[Any], target_um: Any, steps: int) -> dict[str, Any]:
    """The contract's state object of ``step`` (DESIGN.md, Live view); ``target_um`` is the
    target when the step names none."""
    seen = step.get("x_px") is not None and step.get("status") == "found"
    return {
        "state": state, "t_s": step.get("t_s", 0.0),
        "position_um": [step["x_px"] * pixel_size_um, step["y_px"] * pixel_size_um] if seen
        else None,
        "p": [step["p_x"], step["p_y"]] if step.get("p_x") is not None else None,
        "target_um": step.get("target_um") or target_um, "waypoints_um": waypoints_um,
        "speed_um_s": step.get("v_um_s", 0.0),
        "intensity_w_mm2": step.get("intensity_w_mm2", 0.0), "steps": steps,
        "overruns": step.get("overruns", 0),
    }


def jpeg_base64(image: Any, quality: int) -> str | None:
    """A frame as base64 JPEG (16-bit frames by their top 8 bits); None if it cannot be."""
    import cv2
    import numpy as np

    frame = image if image.dtype == np.uint8 else (image >> 8).astype(np.uint8)
    ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return base64.b64encode(data.tobytes()).decode() if ok else None
