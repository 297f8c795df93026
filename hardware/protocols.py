"""What the loop needs from the rig, as Protocols. Shared behaviour lives in a base class
only where there is some: the checks every laser gets (:class:`navctl.hardware.laser.LaserBase`)
and the cameras' context manager (:class:`OpensOnEnter`); the one AOD driver
(:class:`navctl.hardware.aod.MPDSDeflector`) implements :class:`Deflector` directly.

Units: power in W, RF power in dBm, frequency in MHz, time in s of the injected monotonic clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import TracebackType
from typing import Any, Protocol, Self

from numpy.typing import NDArray


@dataclass(frozen=True)
class Frame:
    """One camera frame: the image (2-D uint8/uint16), its index in the camera's sequence
    (increasing; a gap means frames were dropped) and the monotonic time it was taken."""

    image: NDArray[Any]
    index: int
    timestamp_s: float


class Camera(Protocol):
    """A source of frames. ``grab`` returns the newest frame not returned before, waiting up
    to ``timeout_s`` for one (``CameraTimeoutError`` otherwise); frames that arrived and were
    overtaken by a newer one before anyone grabbed them count as dropped."""

    def open(self) -> None: ...
    def close(self) -> None: ...
    def grab(self, timeout_s: float | None = None) -> Frame: ...
    @property
    def dropped_frames(self) -> int: ...
    def __enter__(self) -> Self: ...
    def __exit__(self, t: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None: ...


class OpensOnEnter:
    """The context-manager half of :class:`Camera`, for cameras to inherit: ``with camera:``
    opens it and closes it again, whatever happens inside."""

    def open(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class Laser(Protocol):
    """Emission on/off and output power. ``set_power_w`` refuses NaN and negative values and
    clamps to ``max_power_w``; emission changes are read back. ``replies_trusted`` is False
    once the device's replies timed out or fell out of step (read-backs are then unknown)."""

    @property
    def max_power_w(self) -> float: ...
    def set_emission(self, on: bool) -> None: ...
    def emission(self) -> bool: ...
    def set_power_w(self, power_w: float) -> float: ...
    def power_w(self) -> float: ...
    def why_not_emitting(self) -> str | None: ...
    @property
    def replies_trusted(self) -> bool: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class ChannelStatus:
    """One RF channel of the deflector driver as reported by its status command."""

    channel: int
    frequency_mhz: float
    power_dbm: float
    on: bool


class Deflector(Protocol):
    """The acousto-optic deflector's RF driver: RF on/off (the fast beam blanking) and power
    per channel. Settings are confirmed by reading the status back; ``ping`` checks that the
    replies are in step; ``replies_trusted`` as for the laser."""

    @property
    def channels(self) -> tuple[int, ...]: ...
    def set_rf(self, on: bool, channels: tuple[int, ...] | None = None) -> None: ...
    def set_rf_power_dbm(self, channel: int, power_dbm: float) -> None: ...
    def status(self) -> dict[int, ChannelStatus]: ...
    def ping(self) -> None: ...
    @property
    def replies_trusted(self) -> bool: ...
    def close(self) -> None: ...
