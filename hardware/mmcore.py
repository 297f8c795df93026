"""Scientific cameras through Micro-Manager: a configuration loaded by pymmcore-plus's
``UniMMCore`` (C++ device adapters and ``#py`` Python adapters alike).

The camera is the configuration's core camera, or ``device``; ``exposure_ms`` sets its
exposure when given. Frames come from continuous sequence acquisition: each grab takes the
newest image in the circular buffer, with Micro-Manager's own image number and elapsed time
(converted to the injected clock), and counts the older ones it skips as dropped. A buffer
overflow, an acquisition that stopped, or no image within the timeout is a camera fault like
any other: no usable frame, so the beam is blanked at once and the run ends as lost after
``lost_timeout_s``. pymmcore-plus is an optional extra (``navctl[micromanager]``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from navctl.hardware.errors import CameraError, CameraTimeoutError, ConfigError
from navctl.hardware.files import to_grey
from navctl.hardware.protocols import Frame, OpensOnEnter

log = logging.getLogger(__name__)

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
