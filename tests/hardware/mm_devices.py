"""Python camera devices for UniMMCore, made for the tests: the camera faults navctl must turn
into blank-then-lost, with both devices off."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from pymmcore_plus.experimental.unicore import CameraDevice

from navctl.sim_camera.mm_device import SimMMCamera


class SilentCamera(CameraDevice):
    """Starts its acquisition and never delivers an image."""

    def get_exposure(self) -> float:
        return 50.0

    def set_exposure(self, exposure: float) -> None:
        pass

    def shape(self) -> tuple[int, int]:
        return 64, 64

    def dtype(self) -> Any:
        return np.uint8

    def start_sequence(self, n: int | None,
                       get_buffer: Callable[[Sequence[int], Any], np.ndarray],
                       ) -> Iterator[Mapping[str, Any]]:
        while True:
            time.sleep(0.05)
            if False:  # pragma: no cover - a generator that yields nothing
                yield {}


class FailingCamera(SimMMCamera):
    """navctl's simulated camera that fails after 15 frames (a camera error mid-run)."""

    def start_sequence(self, n: int | None,
                       get_buffer: Callable[[Sequence[int], Any], np.ndarray],
                       ) -> Iterator[Mapping[str, Any]]:
        for k, metadata in enumerate(super().start_sequence(n, get_buffer)):
            if k >= 15:
                raise RuntimeError("simulated camera failure")
            yield metadata
