"""navctl's simulated rig as a Micro-Manager camera: a Python device adapter for pymmcore-plus's
``UniMMCore`` (``#py pyDevice,SimCam,navctl.sim_camera.mm_device,SimMMCamera`` in a configuration;
``sim_camera/navctl-sim.cfg`` is one).

It renders the simulated particle at every frame of a sequence acquisition, one frame per
exposure. Inside ``navctl run --camera mmcore:...`` the particle is the run's simulated rig
(:func:`attach`), driven by the light of the simulated laser and AOD, as SimCamera's is;
loaded anywhere else (pymmcore-plus's MDA, napari-micromanager on a UniMMCore) it renders a
particle of its own, diffusing freely, with no light on it, at the rig's default pixel size
(0.305 µm, the one the shipped configuration declares).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from pymmcore_plus.experimental.unicore import CameraDevice

from navctl.sim_camera.rig import SimRig
from navctl.sim_camera.settings import SimRigSettings

_attached: SimRig | None = None
_lock = threading.Lock()


def attach(rig: SimRig | None) -> None:
    """The rig the next SimMMCamera renders (None: each renders a free particle of its own)."""
    global _attached
    with _lock:
        _attached = rig


class SimMMCamera(CameraDevice):
    """A UniMMCore camera that renders navctl's simulated particle."""

    def __init__(self) -> None:
        super().__init__()
        with _lock:
            self.rig = _attached if _attached is not None else SimRig(SimRigSettings())
        self._exposure_ms = 100.0

    def get_binning(self) -> int:
        return 1  # UniMMCore scales the configuration's pixel size (0.305 µm) by it

    def get_exposure(self) -> float:
        return self._exposure_ms

    def set_exposure(self, exposure: float) -> None:
        self._exposure_ms = float(exposure)

    def shape(self) -> tuple[int, int]:
        camera = self.rig.renderer.camera
        return camera.height_px, camera.width_px

    def dtype(self) -> Any:
        return self.rig.renderer.camera.dtype

    def start_sequence(self, n: int | None,
                       get_buffer: Callable[[Sequence[int], Any], np.ndarray],
                       ) -> Iterator[Mapping[str, Any]]:
        shape, dtype = self.shape(), self.dtype()
        start = time.perf_counter()
        k = 0
        while n is None or k < n:
            deadline = start + (k + 1) * self._exposure_ms / 1e3  # one frame per exposure
            pause = deadline - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
            with self.rig.lock:
                self.rig.sync()
                image = self.rig.renderer.render(self.rig.views())
            get_buffer(shape, dtype)[:] = image
            k += 1
            yield {"navctl-sim": "1"}
