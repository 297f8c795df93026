"""Cameras: an OpenCV capture device, and a recording played back as if it were live.

Both give 2-D grey frames (colour is converted) with an increasing index and a monotonic
timestamp from the injected clock, and always the *newest* frame: frames overtaken before
anyone grabbed them count as dropped.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
from numpy.typing import NDArray

from navctl.hardware.errors import CameraError, CameraTimeoutError, EndOfStreamError, InputFileError
from navctl.hardware.files import iter_frames, to_grey
from navctl.hardware.protocols import Frame, OpensOnEnter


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
