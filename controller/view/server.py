"""The live view: a page in the browser that shows what the controller sees, and the two
requests it may make of a run (stop; the target, while the run waits for one).

Safety, in order of the checks every request goes through:

* The server binds to the address it is given, loopback by default (a warning is printed
  for any other); a wildcard address (0.0.0.0, ::) is refused: name the interface.
* A request whose ``Host`` is not the bound ``host:port`` (or ``localhost:port`` for a
  loopback bind), or whose ``Origin`` is present and is not the view's own, gets 403 and
  changes nothing: another page in the same browser, or DNS rebinding, cannot reach the run.
* Every endpoint but the bare page needs ``Authorization: Bearer TOKEN`` (else 401). The
  token is fresh for each run and printed once on stderr, in the page's URL fragment (never
  sent to a server by the browser).
* A request body is at most :data:`MAX_BODY_BYTES` (413 otherwise, before it is read) and is
  validated by a strict model (numbers only, finite, at most :data:`MAX_WAYPOINTS` points);
  anything else gets 422 and changes nothing.
* The only request that can arm the light is a target pick in state ``waiting``, and the loop
  checks it before it is answered: a target the loop refuses is refused by the request (422,
  with the loop's reason).

The server is a subscriber of the run (:class:`~navctl.controller.live.events.Subscriber`): the
loop hands it the newest state, step and frame (a few assignments and a wake-up call: it never
waits), and the server reads only what was handed over. JPEG encoding and sending happen in
the server's own thread; a slow client gets the newest snapshot when it is ready for one, and
misses the ones in between.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import errno
import hmac
import ipaddress
import json
import logging
import secrets
import socket
import threading
import time
from collections import deque
from collections.abc import AsyncIterator
from importlib import resources
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from navctl.controller.inputs import parse_json
from navctl.controller.live.control import (
    BUSY,
    NO_ANSWER,
    NOT_WAITING,
    LiveControl,
    Offer,
)
from navctl.controller.live.events import RunInfo, Subscriber
from navctl.controller.live.steps import Step
from navctl.controller.output import json_safe
from navctl.hardware.errors import ConfigError, InputFileError

log = logging.getLogger(__name__)

#: Points of the trajectory and of the time series kept for the page (older ones thinned).
MAX_POINTS = 2000
SERIES = 600
#: The largest request body read (bytes), and the most waypoints a pick may hold.
MAX_BODY_BYTES = 64 * 1024
MAX_WAYPOINTS = 200
#: How long a pick waits for the loop's verdict (s).
VERDICT_TIMEOUT_S = 5.0


def _missing_extra() -> ConfigError:
    return ConfigError("the live view needs starlette and uvicorn: pip install navctl "
                       "(they are among its dependencies) or pip install starlette uvicorn")


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` (HOST defaults to 127.0.0.1; PORT 0 picks a free port)."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    if not port.isascii() or not port.isdigit():
        raise ConfigError(f"--view {text!r}: expected [HOST:]PORT, e.g. 8765 or "
                          "127.0.0.1:8765")
    number = int(port)
    if not 0 <= number <= 65535:
        raise ConfigError(f"--view {text!r}: the port must be in 0..65535")
    if _is_wildcard(host):
        raise ConfigError(f"--view {text!r}: a wildcard address listens on every interface; "
                          "name the one to serve on (e.g. this machine's LAN address), or "
                          "leave HOST out for 127.0.0.1")
    return host, number


def _is_wildcard(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Point(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)
    x_um: float
    y_um: float
    #: the particle's id, in a run that steers several (strict: a whole number)
    particle: Annotated[int, Field(ge=0, le=2**31)] | None = None


class _Path(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)
    #: JSON arrays of two numbers (strict: a string or a bool is not a number)
    waypoints_um: list[Annotated[list[float], Field(min_length=2, max_length=2)]] = Field(
        min_length=1, max_length=MAX_WAYPOINTS)
    particle: Annotated[int, Field(ge=0, le=2**31)] | None = None


def pick_of(body: Any) -> Offer:
    """The pick a request's JSON body holds (``{"x_um", "y_um"}`` or ``{"waypoints_um":
    [[x, y], ...]}``, each with an optional ``"particle": ID``); ValueError naming what is
    wrong otherwise."""
    if isinstance(body, dict) and "waypoints_um" in body:
        try:
            path = _Path.model_validate(body)
        except ValidationError as exc:
            raise ValueError(_first(exc)) from None
        return Offer(tuple((x, y) for x, y in path.waypoints_um), path.particle)
    try:
        point = _Point.model_validate(body)
    except ValidationError as exc:
        raise ValueError(_first(exc)) from None
    return Offer(((point.x_um, point.y_um),), point.particle)


def _first(error: ValidationError) -> str:
    first = error.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "the body"
    return f'{where}: {first["msg"]} (expected {{"x_um": X, "y_um": Y}} or ' \
           f'{{"waypoints_um": [[x, y], ...]}}, at most {MAX_WAYPOINTS} pairs of finite ' \
           'numbers, and with several particles "particle": ID)'


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on ``host:port``, or ConfigError naming the cause in one line."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ConfigError(f"--view {host}:{port}: {host!r} is not an address or name of "
                          f"this machine ({exc.strerror})") from None
    family, kind, proto, _, address = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
        sock.listen(64)
    except OSError as exc:
        sock.close()
        cause = {errno.EADDRINUSE: "the port is in use by another program",
                 errno.EACCES: "permission denied (ports below 1024 need privileges)",
                 errno.EADDRNOTAVAIL: "not an address of this machine"}.get(
            exc.errno or 0, exc.strerror or str(exc))
        raise ConfigError(f"--view {host}:{port}: the view cannot listen there: "
                          f"{cause}") from None
    return sock


class ViewServer(Subscriber):
    """Serves the page and its API for one run (see the module docstring)."""

    name = "the live view"

    def __init__(self, host: str, port: int, control: LiveControl | None,
                 recorded: Any = None) -> None:
        """``recorded``: a :class:`~navctl.controller.offline.recorded.RecordedRun` to show tick
        by tick instead of a live run (``control`` is then None: nothing reaches a device)."""
        try:
            import starlette  # noqa: F401
            import uvicorn  # noqa: F401
        except ImportError:
            raise _missing_extra() from None
        self.host, self.port = host, port
        self.control = control
        self.recorded = recorded
        self.token = secrets.token_urlsafe(24)
        self._state = "recorded" if recorded is not None else "idle"
        self._info: dict[str, Any] = recorded.info() if recorded is not None else \
            RunInfo().as_dict()
        self._newest: tuple[dict[str, Any], NDArray[Any] | None] | None = None
        self._version = 0
        self._final: dict[str, Any] | None = None
        self._trajectory: deque[tuple[float, float]] = deque()
        self._series: deque[tuple[float, float | None, float, float]] = deque(maxlen=SERIES)
        self._latency_ms: deque[float] = deque(maxlen=SERIES)
        self._every = 1  # keep every n-th trajectory point (n doubles when the list is full)
        self._seen = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Event | None = None
        self._jpeg: tuple[int, str | None] = (-1, None)
        self._server: Any = None
        self._thread: threading.Thread | None = None
        self._stopped = False

    # -- the run's side (never blocks) ---------------------------------------------------------

    def on_state(self, state: str, info: RunInfo) -> None:
        self._state = state
        self._info = info.as_dict()
        self._version += 1
        self._poke()

    def on_step(self, step: Step, image: NDArray[Any] | None) -> None:
        data = step.to_json()
        self._newest = (data, image)
        self._version += 1
        particle = step.particle
        if particle.found:
            self._seen += 1
            if self._seen % self._every == 0:
                self._trajectory.append((particle.x_px, particle.y_px))  # type: ignore[arg-type]
                if len(self._trajectory) > MAX_POINTS:  # thin: every other point
                    self._trajectory = deque(list(self._trajectory)[::2])
                    self._every *= 2
        self._series.append((step.t_s, particle.distance_um, particle.v_um_s,
                             step.intensity_w_mm2))
        if step.times:
            self._latency_ms.append(step.compute_ms)
        self._poke()

    def on_end(self, summary: dict[str, Any]) -> None:
        """The run's summary: the page keeps the last frame and shows it."""
        self._final = summary
        self._version += 1
        self._poke()

    @property
    def finished(self) -> bool:
        return self._final is not None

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

        sock = bind(self.host, self.port)  # the cause of a failure, in one line
        self.port = sock.getsockname()[1]
        config = uvicorn.Config(self._app(), log_config=None, log_level="critical",
                                lifespan="off", access_log=False,
                                timeout_graceful_shutdown=1)
        for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):  # navctl says what failed
            logging.getLogger(name).setLevel(logging.CRITICAL)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [sock]},
                                        name="live-view", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 10.0
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                sock.close()
                raise ConfigError(f"--view {self.host}:{self.port}: the view did not start")
            time.sleep(0.01)

    def stop(self, linger_s: float = 0.0) -> None:
        """Stop serving (after ``linger_s``, so a page can fetch the summary); at most about
        2 s with clients that never read (the server's shutdown is not graceful past 1 s).
        Idempotent."""
        if self._server is None or self._stopped:
            return
        self._stopped = True
        if linger_s > 0:
            time.sleep(linger_s)
        self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=1.5)
            if self._thread.is_alive():
                self._server.force_exit = True
                self._thread.join(timeout=0.5)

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
        from starlette.concurrency import run_in_threadpool
        from starlette.requests import Request
        from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
        from starlette.routing import Route

        page = resources.files("navctl.controller.view").joinpath("page.html").read_text()

        async def body_of(request: Request) -> bytes | Response:
            """The body, read only up to the bound (413 beyond it)."""
            declared = request.headers.get("content-length", "0")
            if not declared.isdigit() or int(declared) > MAX_BODY_BYTES:
                return JSONResponse({"error": f"the body must be at most {MAX_BODY_BYTES} "
                                     "bytes"}, 413)
            data = bytearray()
            async for chunk in request.stream():
                data += chunk
                if len(data) > MAX_BODY_BYTES:
                    return JSONResponse({"error": f"the body must be at most "
                                         f"{MAX_BODY_BYTES} bytes"}, 413)
            return bytes(data)

        async def index(request: Request) -> Response:
            return self._refused(request, need_token=False) or HTMLResponse(page)

        async def state(request: Request) -> Response:
            return self._refused(request) or JSONResponse(json_safe(self.state()))

        async def stop(request: Request) -> Response:
            if refused := self._refused(request):
                return refused  # type: ignore[no-any-return]
            body = await body_of(request)
            if isinstance(body, Response):
                return body
            if self.control is None:
                return JSONResponse({"error": "this view controls no run"}, 409)
            self.control.request_stop("the live view")
            log.warning("stop requested from the live view")
            return JSONResponse({"ok": True})

        async def target(request: Request) -> Response:
            if refused := self._refused(request):
                return refused  # type: ignore[no-any-return]
            body = await body_of(request)
            if isinstance(body, Response):
                return body
            try:
                pick = pick_of(parse_json(body, "the request"))
            except (ValueError, InputFileError) as exc:
                return JSONResponse({"error": str(exc)}, 422)
            if self.control is None:
                return JSONResponse({"error": NOT_WAITING}, 409)
            points = [list(point) for point in pick.points_um]
            verdict = await run_in_threadpool(self.control.offer_targets, pick.points_um,
                                              VERDICT_TIMEOUT_S, pick.particle)
            if verdict in (NOT_WAITING, BUSY):
                return JSONResponse({"error": verdict}, 409)
            if verdict == NO_ANSWER:
                return JSONResponse({"error": verdict}, 503)
            if verdict is not None:
                return JSONResponse({"error": verdict}, 422)
            for_whom = "" if pick.particle is None else f" for particle {pick.particle}"
            log.warning("target set from the live view%s: %s µm", for_whom, points)
            return JSONResponse({"ok": True, "waypoints_um": points} | (
                {} if pick.particle is None else {"particle": pick.particle}))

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
            text = request.query_params.get("tick", "0")
            if not (text.isascii() and text.isdigit() and len(text) <= 9):
                return JSONResponse({"error": "tick must be a whole number >= 0"}, 422)
            tick = min(int(text), len(self.recorded) - 1)
            return JSONResponse(json_safe(await run_in_threadpool(self.recorded_snapshot,
                                                                  tick)))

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
            snapshot = self.snapshot()
            yield "data: " + json.dumps(json_safe(snapshot)) + "\n\n"
            if snapshot["summary"] is not None:  # the end was sent (not only published since)
                return

    # -- what the page is sent -----------------------------------------------------------------

    def _info_now(self) -> dict[str, Any]:
        latency = float(np.percentile(list(self._latency_ms), 99)) if self._latency_ms \
            else None
        return self._info | {"latency_p99_ms": latency}

    def state(self, final: dict[str, Any] | None = None, newest: Any = None
              ) -> dict[str, Any]:
        """The contract's state object (the README's live view section). ``final`` and
        ``newest``: the summary and the newest step as the caller read them once (the run's
        thread may publish its end between two reads: a snapshot must not show the end
        beside the light of before it)."""
        newest = self._newest if newest is None else newest
        final = self._final if final is None else final
        step = newest[0] if newest is not None else {}
        info = self._info
        waypoints = info.get("waypoints_um") or []
        return contract_state(self._state, step, info["pixel_size_um"], waypoints,
                              waypoints[0] if waypoints else None,
                              step.get("tick", -1) + 1 if step else 0,
                              info.get("devices") or [], final)

    def snapshot(self) -> dict[str, Any]:
        final, newest = self._final, self._newest  # read once: one moment of the run
        step, image = newest if newest is not None else ({}, None)
        return {"state": self.state(final, newest), "step": {k: v for k, v in step.items()
                                                             if k != "stage_ms"},
                "info": self._info_now(),
                "frame": self._encoded(image), "shape": list(getattr(image, "shape", ())),
                "trajectory_px": list(self._trajectory), "series": list(self._series),
                "summary": final}

    def recorded_snapshot(self, k: int) -> dict[str, Any]:
        """The snapshot of tick ``k`` of the recording, as the live one would have been."""
        run = self.recorded
        step = run.steps[k]
        data = step.to_json()
        image = run.frame(k)
        last = k == len(run) - 1
        info = run.info()
        state = contract_state(
            (run.summary or {}).get("outcome", "running") if last else "running", data,
            run.pixel_size_um, info["waypoints_um"], run.start.get("target_um"), k + 1,
            run.devices, run.summary if last else None)
        frame = jpeg_base64(image, quality=85) if image is not None else None
        return {"state": state, "step": {k_: v for k_, v in data.items() if k_ != "stage_ms"},
                "info": info | {"leg": step.particle.leg, "devices": run.devices},
                "frame": frame,
                "shape": list(image.shape) if image is not None else list(run.shape or ()),
                "trajectory_px": run.trajectory_px(k), "series": run.series(k),
                "summary": run.summary if last else None}

    def _encoded(self, image: NDArray[Any] | None) -> str | None:
        """The frame as base64 JPEG, encoded once per snapshot whoever asks."""
        if image is None:
            return self._jpeg[1]
        version = self._version
        if self._jpeg[0] != version:
            self._jpeg = (version, jpeg_base64(image, quality=80))
        return self._jpeg[1]


def device_state(devices: list[dict[str, Any]], step: dict[str, Any],
                 summary: dict[str, Any] | None) -> dict[str, Any]:
    """The state's ``devices``: each device real or simulated, and what it last *confirmed*
    (the step's read-back; after the run, the teardown's), never what was commanded."""
    real = {d.get("role"): bool(d.get("real")) for d in devices if isinstance(d, dict)}
    light = step.get("light") or {}
    if summary is not None:  # the run is over: what the teardown read back
        off = summary.get("safe_off") or {}

        def word(confirmed_off: Any) -> str:
            return {True: "off", False: "on"}.get(confirmed_off, "unknown")

        light = {"laser": word(off.get("laser_off")), "aod": word(off.get("aod_rf_off"))}
    return {"laser": {"real": real.get("laser", False),
                      "emission": light.get("laser", "unknown")},
            "aod": {"real": real.get("aod", False), "rf": light.get("aod", "unknown")}}


def contract_state(state: str, step: dict[str, Any], pixel_size_um: float,
                   waypoints_um: list[Any], target_um: Any, steps: int,
                   devices: list[dict[str, Any]] | None = None,
                   summary: dict[str, Any] | None = None) -> dict[str, Any]:
    """The contract's state object of ``step`` (a step's JSON form; the README's live view
    section); ``target_um`` is the target when the step names none."""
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
        "devices": device_state(devices or [], step, summary),
    }


def jpeg_base64(image: NDArray[Any], quality: int) -> str | None:
    """A frame as base64 JPEG (16-bit frames by their top 8 bits); None if it cannot be."""
    import cv2

    frame = image if image.dtype == np.uint8 else (image >> 8).astype(np.uint8)
    ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return base64.b64encode(data.tobytes()).decode() if ok else None
