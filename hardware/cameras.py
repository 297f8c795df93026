"""Cameras: an OpenCV capture device, a recording played back as if it were live, and a
Micro-Manager camera.

All give 2-D grey frames (colour is converted) with an increasing index and a monotonic
timestamp from the injected clock, and always the *newest* frame: frames overtaken before
anyone grabbed them count as dropped.

Micro-Manager (``--camera mmcore:CONFIG``): a configuration loaded by pymmcore-plus's
``UniMMCore`` (C++ device adapters and ``#py`` Python adapters alike; loading a configuration
runs the Python code its ``#py`` lines name). The camera is the configuration's core camera,
or ``device``; ``exposure_ms`` sets its exposure when given. Frames come from continuous
sequence acquisition: each grab takes the newest image in the circular buffer, with
Micro-Manager's own image number and elapsed time (converted to the injected clock), and
counts the older ones it skips as dropped. A buffer overflow, an acquisition that stopped, or
no image within the timeout is a camera fault like any other: no usable frame, so the beam is
blanked at once and the run ends as lost after ``lost_timeout_s``. pymmcore-plus is an
optional extra (``navctl[micromanager]``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
from numpy.typing import NDArray

from navctl.hardware.errors import (
    CameraError,
    CameraTimeoutError,
    ConfigError,
    EndOfStreamError,
    InputFileError,
)
from navctl.hardware.files import iter_frames, to_grey
from navctl.hardware.protocols import Frame, OpensOnEnter

log = logging.getLogger(__name__)


class OpenCVCamera(OpensOnEnter):
    """``cv2.VideoCapture`` (a device number, or a path/URL OpenCV opens), read continuously by
    a background thread that keeps only the newest frame."""

    def __init__(self, source: int | str, clock: Callable[[], float] = time.monotonic,
                 timeout_s: float = 1.0, max_failures: int = 25) -> None:
        self.source = source
        self.clock = clock
        self.timeout_s = timeout_s
        self.max_failures = max_failures
        self._capture: Any = None
        self._latest: Frame | None = None
        self._returned = -1
        self._dropped = 0
        self._error: str | None = None
        self._running = False
        self._ended = False
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None

    @property
    def dropped_frames(self) -> int:
        return self._dropped

    def open(self) -> None:
        capture = cv2.VideoCapture(self.source)
        if not capture.isOpened():
            raise CameraError(f"cannot open camera {self.source!r} with OpenCV")
        self._capture = capture
        self._running = True
        self._thread = threading.Thread(target=self._read, name="camera", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        failures, index = 0, 0
        while self._running:
            ok, image = self._capture.read()
            if not ok:
                failures += 1
                if failures >= self.max_failures or not self._capture.isOpened():
                    with self._cond:
                        self._ended = True
                        self._cond.notify_all()
                    return
                time.sleep(0.01)
                continue
            failures = 0
            try:
                grey = to_grey(image, f"camera {self.source!r}")
            except Exception as exc:  # a frame OpenCV delivered that navctl cannot read
                with self._cond:
                    self._error = f"camera {self.source!r}: {exc}"
                    self._cond.notify_all()
                return
            with self._cond:
                if self._latest is not None and self._latest.index > self._returned:
                    self._dropped += 1
                self._latest = Frame(grey, index, self.clock())
                index += 1
                self._cond.notify_all()

    def grab(self, timeout_s: float | None = None) -> Frame:
        """The newest frame not returned before; waits up to the timeout (wall clock)."""
        if self._capture is None:
            raise CameraError("the camera is not open")
        wait = self.timeout_s if timeout_s is None else timeout_s
        with self._cond:
            ready = self._cond.wait_for(
                lambda: self._error is not None or self._ended
                or (self._latest is not None and self._latest.index > self._returned), wait)
            if self._error is not None:
                raise CameraError(self._error)
            if self._latest is not None and self._latest.index > self._returned:
                self._returned = self._latest.index
                return self._latest
            if self._ended:
                raise EndOfStreamError(f"camera {self.source!r} delivers no more frames")
            if not ready:
                raise CameraTimeoutError(f"camera {self.source!r}: no new frame within {wait} s")
            raise CameraTimeoutError(f"camera {self.source!r}: no new frame")

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2)
            self._thread = None
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class FileCamera(OpensOnEnter):
    """A recording (image, TIFF, folder, video) played as if live: frame k appears at
    ``open`` + k ``period_s`` on the injected clock; ``grab`` returns the newest frame that has
    appeared (waiting with ``sleep`` for the next one, up to the timeout), skipping and
    counting the ones overtaken. After the last frame: :class:`EndOfStreamError`."""

    def __init__(self, path: str | Path, period_s: float,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, timeout_s: float = 1.0) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period must be a number of seconds > 0, got {period_s!r}")
        self.path = Path(path)
        self.period_s = period_s
        self.clock = clock
        self.sleep = sleep
        self.timeout_s = timeout_s
        self._frames: Iterator[NDArray[Any]] | None = None
        self._start = 0.0
        self._next = 0  # index of the next frame not yet read from the file
        self._dropped = 0

    @property
    def dropped_frames(self) -> int:
        return self._dropped

    def open(self) -> None:
        self._frames = iter_frames(self.path)
        self._start = self.clock()
        self._next = 0

    def grab(self, timeout_s: float | None = None) -> Frame:
        if self._frames is None:
            raise CameraError("the file camera is not open")
        wait = self.timeout_s if timeout_s is None else timeout_s
        due = self._start + self._next * self.period_s
        if due > self.clock():
            if due - self.clock() > wait:
                self.sleep(wait)
                raise CameraTimeoutError(f"{self.path}: no new frame within {wait} s")
            self.sleep(due - self.clock())
        newest = math.floor((self.clock() - self._start) / self.period_s + 1e-9)
        image: NDArray[Any] | None = None
        while self._next <= newest:
            try:
                following = next(self._frames)
            except InputFileError as exc:  # the recording is damaged from here on
                raise CameraError(f"the recording played as the camera: {exc}") from None
            except StopIteration:
                if image is not None:  # the file ended: its last frame is the newest
                    break
                raise EndOfStreamError(f"{self.path}: end of the recording after "
                                  f"{self._next} frames") from None
            if image is not None:
                self._dropped += 1  # overtaken before anyone grabbed it
            image = following
            self._next += 1
        if image is None:  # nothing new was due (cannot happen after the wait above)
            raise CameraTimeoutError(f"{self.path}: no new frame")
        index = self._next - 1
        return Frame(image, index, self._start + index * self.period_s)

    def close(self) -> None:
        self._frames = None


# -- Micro-Manager --------------------------------------------------------------------------

INSTALL = ("Micro-Manager cameras need the extra: pip install 'navctl[micromanager]' "
           "(pymmcore-plus)")


def require_extra() -> None:
    """ConfigError saying how to install pymmcore-plus, unless it can be imported."""
    try:
        import pymmcore_plus.experimental.unicore  # noqa: F401
    except ImportError:
        raise ConfigError(INSTALL) from None


def unimmcore() -> Any:
    """A new ``UniMMCore``; ConfigError saying how to install pymmcore-plus without it."""
    require_extra()
    from pymmcore_plus.experimental.unicore import UniMMCore

    # its own console handler would print "run mmcore install" whatever the configuration
    # needs; navctl reports a configuration that does not load, in one line
    logging.getLogger("pymmcore-plus").setLevel(logging.CRITICAL)
    return UniMMCore()


class MMCoreCamera(OpensOnEnter):
    """A Micro-Manager camera (see the module docstring)."""

    def __init__(self, config_path: str | Path, device: str | None = None,
                 exposure_ms: float | None = None, clock: Callable[[], float] = time.monotonic,
                 timeout_s: float = 1.0) -> None:
        self.config_path = Path(config_path)
        self.device, self.exposure_ms = device, exposure_ms
        self.clock, self.timeout_s = clock, timeout_s
        self.core: Any = None
        self.pixel_size_um: float | None = None  # the configuration's, if it has one
        self._dropped = 0
        self._last = -1
        self._t0 = 0.0

    @property
    def dropped_frames(self) -> int:
        return self._dropped

    def load(self) -> None:
        """Load the configuration (and the camera's pixel size): a configuration that does
        not load is bad input, found before any other device is opened."""
        if self.core is not None:
            return
        core = unimmcore()
        try:
            core.loadSystemConfiguration(str(self.config_path))
        except Exception as exc:  # pymmcore raises its own kinds; say which file, and why
            _release(core)  # what loaded before the bad line, now, not at interpreter exit
            raise ConfigError(f"camera mmcore:{self.config_path}: the Micro-Manager "
                              f"configuration does not load ({str(exc).splitlines()[0]}); "
                              "C++ adapters need Micro-Manager: mmcore install, or "
                              "MICROMANAGER_PATH set to its folder") from None
        try:
            if self.device:
                core.setCameraDevice(self.device)
            if not core.getCameraDevice():
                raise ConfigError(f"camera mmcore:{self.config_path}: the configuration sets "
                                  "no camera (Core Camera); name one with camera.mm_device")
            if self.exposure_ms is not None:
                core.setExposure(self.exposure_ms)
            size = float(core.getPixelSizeUm())
        except ConfigError:
            _release(core)
            raise
        except Exception as exc:
            _release(core)
            raise ConfigError(f"camera mmcore:{self.config_path}: {exc}") from None
        self.pixel_size_um = size if size > 0 else None
        self.core = core

    def open(self) -> None:
        self.load()
        try:
            self.core.startContinuousSequenceAcquisition(0)
        except Exception as exc:
            raise CameraError(f"Micro-Manager camera: the acquisition does not start ({exc})"
                              ) from None
        self._t0 = self.clock()

    def grab(self, timeout_s: float | None = None) -> Frame:
        """The newest image in the circular buffer; older ones are dropped (counted)."""
        if self.core is None:
            raise CameraError("the Micro-Manager camera is not open")
        core = self.core
        wait = self.timeout_s if timeout_s is None else timeout_s
        deadline = self.clock() + wait
        try:
            while core.getRemainingImageCount() == 0:
                # no new image to use, as with a timeout: the loop blanks, then ends as lost
                if core.isBufferOverflowed():
                    raise CameraTimeoutError("Micro-Manager camera: the circular buffer "
                                             "overflowed")
                if not core.isSequenceRunning():
                    raise CameraTimeoutError("Micro-Manager camera: the acquisition stopped "
                                             "(a device error?)")
                if self.clock() >= deadline:
                    raise CameraTimeoutError(f"Micro-Manager camera: no new image within "
                                             f"{wait:g} s")
                time.sleep(0.001)
            for _ in range(core.getRemainingImageCount() - 1):
                core.popNextImage()
                self._dropped += 1
            image, md = core.popNextImageAndMD()
        except CameraError:
            raise
        except Exception as exc:  # the device adapter failed
            raise CameraError(f"Micro-Manager camera: {exc}") from None
        number = int(md.get("ImageNumber", self._last + 1))
        elapsed_s = float(md.get("ElapsedTime-ms", (self.clock() - self._t0) * 1e3)) / 1e3
        self._last = number
        return Frame(to_grey(image, "Micro-Manager camera"), number, self._t0 + elapsed_s)

    def close(self) -> None:
        if self.core is None:
            return
        core, self.core = self.core, None
        _release(core)


def _release(core: Any) -> None:
    """Stop a core's acquisition, unload its devices and unregister its callback relay. A
    core left with its relay registered keeps a C++ callback thread that calls into Python;
    at interpreter exit that thread can abort the process ("FATAL: exception not
    rethrown"), so every core is released explicitly, never left to the garbage collector."""
    try:
        if core.isSequenceRunning():
            core.stopSequenceAcquisition()
        core.unloadAllDevices()
    except Exception as exc:
        log.warning("Micro-Manager: unloading the devices failed: %s", exc, exc_info=True)
    try:
        import pymmcore

        pymmcore.CMMCore.registerCallback(core, None)
    except Exception as exc:
        log.warning("Micro-Manager: unregistering the callbacks failed: %s", exc,
                    exc_info=True)
