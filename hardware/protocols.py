"""What the loop needs from the rig, as Protocols. Shared behaviour lives in a base class
only where there is some: the checks every laser gets (:class:`navctl.hardware.laser.LaserBase`)
and the cameras' context manager (:class:`OpensOnEnter`); the one AOD driver
(:class:`navctl.hardware.aod.MPDSDeflector`) implements :class:`Deflector` directly, and its
spot-mode hop cycle (:class:`navctl.hardware.aod.MPDSScanner`) implements :class:`BeamScanner`.

Units: power in W, RF power in dBm, frequency in MHz, time in s of the injected monotonic clock.
"""

from __future__ import annotations

from collections.abc import Sequence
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
    once the device's replies timed out or fell out of step (read-backs are then unknown).
    ``power_step_w``: the resolution of a power setting (0: exact)."""

    @property
    def max_power_w(self) -> float: ...
    def set_emission(self, on: bool) -> None: ...
    def emission(self) -> bool: ...
    def set_power_w(self, power_w: float) -> float: ...
    def power_w(self) -> float: ...
    @property
    def power_step_w(self) -> float: ...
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


#: One slot of a spot cycle: the frequencies (f_x on channel 1, f_y on channel 2, MHz) and the
#: time the beam dwells there after the hop that brings it there (s).
Slot = tuple[tuple[float, float], float]


class BeamScanner(Protocol):
    """Addressed illumination (spot mode): the beam visits a list of spots in a cycle that
    repeats until the next ``set_spots``; each slot costs one hop (``hop_s``: the AOD's access
    time plus the time to send the slot's frequencies) and then its dwell.

    ``set_spots(spots, dwell_s)`` checks everything before anything is sent (``check_spots``
    raises ValueError: a frequency outside the driver's range, a negative or non-finite
    dwell), switches RF on when it was off (confirmed) and starts the cycle. ``confirm`` is
    the once-a-tick confirmation (one status read, made while the beam is in the cycle's first
    slot, ``confirm_s`` long at most): every channel on, at the first slot's frequencies; it
    raises what went wrong in the cycle since the last one. ``halt`` stops the cycle at once
    and sends nothing (the safe-off's first step; RF off follows); ``restore``, with the cycle
    halted and RF off, puts the channels back at the frequencies found before the first cycle
    (confirmed; the homogeneous scan is centred there); ``stop`` halts, switches RF off
    (confirmed) and restores. ``slots``: the cycle being sent (empty when halted)."""

    @property
    def hop_s(self) -> float: ...
    @property
    def confirm_s(self) -> float: ...
    @property
    def slots(self) -> tuple[Slot, ...]: ...
    def check_spots(self, spots_mhz: Sequence[tuple[float, float]],
                    dwell_s: Sequence[float]) -> None: ...
    def set_spots(self, spots_mhz: Sequence[tuple[float, float]],
                  dwell_s: Sequence[float]) -> None: ...
    def confirm(self) -> dict[int, ChannelStatus]: ...
    def halt(self) -> None: ...
    def restore(self) -> None: ...
    def stop(self) -> None: ...
