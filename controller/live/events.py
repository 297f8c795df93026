"""The loop's event hub: what a run publishes, handed to every subscriber, each isolated.

A run publishes three kinds of event, from the loop's thread:

* :meth:`Subscriber.on_state`: the run's state changed, or what it shows beside the frame did
  (:class:`RunInfo`: the strategy, the start, the targets, the leg);
* :meth:`Subscriber.on_step`: one tick's :class:`~navctl.controller.live.steps.Step` and its
  frame (also in state ``waiting``, where the particle is tracked with the light off);
* :meth:`Subscriber.on_end`: the run's summary (the ``run --json`` object), once, after the
  teardown has read the devices back.

Subscribers are isolated (the way Bluesky's RunEngine treats its callbacks): an exception in
one is logged once, with its traceback, in the log (navctl.log when recording; the console
shows one line), that subscriber is dropped, and the run goes on. Only a *critical*
subscriber, the recorder, may end the run: its failure raises :class:`SubscriberFailed`, and
the run ends as a fault, safely, like any other. A subscriber must not block: the live view's
hands its work to its own thread.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from numpy.typing import NDArray

from navctl.controller.live.steps import Step

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunInfo:
    """What a run shows beside the frame (positions in image µm)."""

    strategy: str = ""
    alpha0_deg: float | None = None
    pixel_size_um: float = 1.0
    r0_um: tuple[float, float] | None = None
    waypoints_um: tuple[tuple[float, float], ...] = ()
    leg: int = 0
    target_diameter_um: float = 4.2
    field_um: tuple[float, float] | None = None
    frame_shape: tuple[int, int] | None = None
    tracker_start_px: tuple[float, float] | None = None
    legs: tuple[dict[str, Any], ...] = ()  # r0_um, target_um, first_tick of each leg begun
    devices: tuple[dict[str, Any], ...] = ()
    notes: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"strategy": self.strategy, "alpha0_deg": self.alpha0_deg,
                "pixel_size_um": self.pixel_size_um,
                "r0_um": list(self.r0_um) if self.r0_um is not None else None,
                "waypoints_um": [list(w) for w in self.waypoints_um], "leg": self.leg,
                "target_diameter_um": self.target_diameter_um,
                "field_um": list(self.field_um) if self.field_um is not None else None,
                "frame_shape": list(self.frame_shape) if self.frame_shape else None,
                "tracker_start_px": list(self.tracker_start_px)
                if self.tracker_start_px is not None else None,
                "legs": [dict(leg) for leg in self.legs],
                "devices": [dict(d) for d in self.devices], "notes": dict(self.notes)}


class Subscriber:
    """A listener of a run; override what it needs (every method does nothing here).
    ``critical``: its failure ends the run (only the recorder is)."""

    critical = False
    name = "a subscriber"

    def on_state(self, state: str, info: RunInfo) -> None:
        """The run's state (``waiting``, ``running``, an outcome, ``safe``) or info changed."""

    def on_step(self, step: Step, image: NDArray[Any] | None) -> None:
        """One tick (``image``: its frame, or None when there was no fresh one)."""

    def on_end(self, summary: dict[str, Any]) -> None:
        """The run's summary, after the teardown."""


class StepCallback(Subscriber):
    """A plain function of the step (``navctl.run(on_step=...)``) as a subscriber."""

    def __init__(self, function: Callable[[Step], Any], name: str = "on_step") -> None:
        self.function = function
        self.name = name

    def on_step(self, step: Step, image: NDArray[Any] | None) -> None:
        self.function(step)


class SubscriberFailed(Exception):  # noqa: N818 (it carries the cause)
    """A critical subscriber (the recorder) failed: the run ends as a fault."""


class Hub:
    """Hands every event to every subscriber, in order, each isolated (module docstring)."""

    def __init__(self, subscribers: Iterable[Subscriber] = ()) -> None:
        self.subscribers: list[Subscriber] = list(subscribers)
        self.dropped: list[str] = []

    def add(self, subscriber: Subscriber) -> None:
        self.subscribers.append(subscriber)

    def state(self, state: str, info: RunInfo) -> None:
        self._emit("on_state", (state, info))

    def step(self, step: Step, image: NDArray[Any] | None) -> None:
        self._emit("on_step", (step, image))

    def end(self, summary: dict[str, Any]) -> None:
        """The summary, to every subscriber; a critical one's failure here is logged (the run
        is over: there is nothing left to stop), never raised."""
        self._emit("on_end", (summary,), at_end=True)

    def _emit(self, method: str, args: Sequence[Any], at_end: bool = False) -> None:
        for subscriber in list(self.subscribers):
            try:
                getattr(subscriber, method)(*args)
            except Exception as exc:
                if subscriber.critical and not at_end:
                    raise SubscriberFailed(f"{subscriber.name} failed: "
                                           f"{type(exc).__name__}: {exc}") from exc
                self._drop(subscriber, exc)

    def _drop(self, subscriber: Subscriber, exc: Exception) -> None:
        if subscriber in self.subscribers:
            self.subscribers.remove(subscriber)
        self.dropped.append(subscriber.name)
        log.error("warning: %s failed and was dropped; the run goes on (%s: %s)",
                  subscriber.name, type(exc).__name__, exc, exc_info=exc)
