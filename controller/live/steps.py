"""The record of one tick: a typed, frozen :class:`Step`, and its JSON form (a steps.jsonl line).

A step holds what the tick did as a whole (its times, the frame, the intensity commanded, how
long it took) and, per particle, what was seen and decided (:class:`ParticleStep`, with an
``id``): one particle today, several when the loop steers many.

JSON form (the file format, ``navctl-step/1``): a step of one particle is the flat object that
navctl has always written, one key per field::

    {"tick", "t_s", "t_deadline", "t_start", "t_grab", "t_analysis", "t_decision",
     "t_actuation", "frame_index", "status", "x_px", "y_px", "px_px", "py_px", "window",
     "v_um_s", "intensity_w_mm2", "note", "compute_ms", "stage_ms", "overruns", "leg",
     ["target_um", "x_um", "y_um", "p_x", "p_y", "distance_um", "deviation_um"],
     ["frame_x0_px", "frame_y0_px", "frame_file", "frame_plane"], ["light"]}

(the bracketed keys only when the particle was found, when a frame was recorded (its crop's
offset, and the OME-TIFF file and plane that hold it; runs of earlier navctl kept one TIFF a
tick, ``frames/NNNNNN.tif``, and have no file or plane), and when
the devices' state was read back: ``light`` is ``{"laser": "on", "aod": "off"}``, what the
laser and the AOD confirmed after the tick; older recordings have none of it). A step
of several particles keeps the tick's keys at the top and puts the particles' in a list,
``"particles": [{"id", "status", "x_px", ...}, ...]``. :meth:`Step.from_json` reads both, and
old recordings (which lack keys added since, such as ``leg`` or ``stage_ms``) alike; a line
that is not a step raises ``ValueError`` naming what is wrong, so a reader can skip it.

Units: times are monotonic seconds on the run's clock (virtual in a simulated run), ``t_s``
from the start of the ticks; pixels in image axes (x = column, y = row, origin at the centre
of pixel (0, 0)); µm = px x pixel size; p unit-free (1 for an in-plane particle).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

#: The step times, in the order of a tick, as JSON keys.
TIME_KEYS = ("t_deadline", "t_start", "t_grab", "t_analysis", "t_decision", "t_actuation")


@dataclass(frozen=True)
class ParticleStep:
    """One particle in one tick: what imaging saw and what the strategy decided.

    ``status`` is the detection's (``found``, ``not_found``, ...), or ``no_frame`` when the
    tick had no fresh frame. ``x_px`` .. ``py_px`` are the detection (None when not found);
    ``window`` the analysis window (x0, y0, x1, y1) or None for the whole frame. The µm fields
    (position, unit-free p, distance to the leg's target, perpendicular distance from the
    leg's line) are set when the particle was found."""

    id: int = 0
    status: str = "no_frame"
    x_px: float | None = None
    y_px: float | None = None
    px_px: float | None = None
    py_px: float | None = None
    window: tuple[int, int, int, int] | None = None
    v_um_s: float = 0.0
    note: str = ""
    leg: int = 0
    target_um: tuple[float, float] | None = None
    x_um: float | None = None
    y_um: float | None = None
    p_x: float | None = None
    p_y: float | None = None
    distance_um: float | None = None
    deviation_um: float | None = None
    #: several particles: the start of the particle's leg (µm) and the time-averaged
    #: intensity its spot delivered this tick (W/mm²); None in a one-particle run
    r0_um: tuple[float, float] | None = None
    intensity_w_mm2: float | None = None

    @property
    def found(self) -> bool:
        """Seen in this tick (a position is known)."""
        return self.status == "found" and self.x_px is not None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "status": self.status, "x_px": self.x_px, "y_px": self.y_px, "px_px": self.px_px,
            "py_px": self.py_px, "window": list(self.window) if self.window else None,
            "v_um_s": self.v_um_s, "note": self.note, "leg": self.leg}
        if self.x_um is not None:
            out |= {"target_um": list(self.target_um) if self.target_um else None,
                    "x_um": self.x_um, "y_um": self.y_um, "p_x": self.p_x, "p_y": self.p_y,
                    "distance_um": self.distance_um, "deviation_um": self.deviation_um}
        if self.r0_um is not None:
            out["r0_um"] = list(self.r0_um)
        if self.intensity_w_mm2 is not None:
            out["intensity_w_mm2"] = self.intensity_w_mm2
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any], default_id: int = 0,
                  nested: bool = False) -> ParticleStep:
        window = data.get("window")
        target = data.get("target_um")
        leg = data.get("leg", 0)
        return cls(
            id=_int(data.get("id", default_id), "id"),
            status=str(data.get("status", "no_frame")),
            x_px=_opt(data.get("x_px"), "x_px"), y_px=_opt(data.get("y_px"), "y_px"),
            px_px=_opt(data.get("px_px"), "px_px"), py_px=_opt(data.get("py_px"), "py_px"),
            window=_window(window),
            v_um_s=_num(data.get("v_um_s"), "v_um_s"),
            note=str(data.get("note") or ""),
            leg=leg if type(leg) is int and leg >= 0 else 0,
            target_um=_pair(target, "target_um"),
            x_um=_opt(data.get("x_um"), "x_um"), y_um=_opt(data.get("y_um"), "y_um"),
            p_x=_opt(data.get("p_x"), "p_x"), p_y=_opt(data.get("p_y"), "p_y"),
            distance_um=_opt(data.get("distance_um"), "distance_um"),
            deviation_um=_opt(data.get("deviation_um"), "deviation_um"),
            r0_um=_pair(data.get("r0_um"), "r0_um"),
            # a flat (one-particle) step's intensity is the tick's, not the particle's
            intensity_w_mm2=_opt(data.get("intensity_w_mm2"), "intensity_w_mm2")
            if nested else None,
        )


@dataclass(frozen=True)
class Step:
    """One tick of a run (see the module docstring)."""

    tick: int
    t_s: float
    particles: tuple[ParticleStep, ...] = (ParticleStep(),)
    intensity_w_mm2: float = 0.0
    times: Mapping[str, float] = field(default_factory=dict)  # TIME_KEYS -> s
    frame_index: int | None = None
    compute_ms: float = 0.0
    stage_ms: Mapping[str, float] = field(default_factory=dict)
    overruns: int = 0
    frame_origin_px: tuple[int, int] | None = None
    #: where the recorded frame is: (file in the run directory, plane), when recorded as OME
    frame_ref: tuple[str, int] | None = None
    #: what the devices confirmed after the tick: ``{"laser": on|off|unknown, "aod": ...}``
    light: Mapping[str, str] = field(default_factory=dict)
    #: spot mode: the tick's spot plan (:meth:`navctl.hardware.illumination.SpotPlan.as_dict`)
    spots: Mapping[str, Any] | None = None

    @property
    def particle(self) -> ParticleStep:
        """The first (in a single-particle run, the only) particle."""
        return self.particles[0]

    def with_origin(self, origin: tuple[int, int] | None,
                    ref: tuple[str, int] | None = None) -> Step:
        return replace(self, frame_origin_px=origin, frame_ref=ref)

    def to_json(self) -> dict[str, Any]:
        """The steps.jsonl object (the module docstring's form)."""
        out: dict[str, Any] = {"tick": self.tick, "t_s": self.t_s}
        out |= {k: self.times.get(k) for k in TIME_KEYS}
        out["frame_index"] = self.frame_index
        single = len(self.particles) == 1
        particle = self.particles[0].to_json() if single else {}
        out |= {k: particle[k] for k in ("status", "x_px", "y_px", "px_px", "py_px", "window",
                                          "v_um_s") if single}
        out["intensity_w_mm2"] = self.intensity_w_mm2
        if single:
            out["note"] = particle["note"]
        out |= {"compute_ms": self.compute_ms, "stage_ms": dict(self.stage_ms),
                "overruns": self.overruns}
        if single:
            out["leg"] = particle["leg"]
            out |= {k: v for k, v in particle.items() if k not in out}
        else:
            out["particles"] = [{"id": p.id} | p.to_json() for p in self.particles]
        if self.frame_origin_px is not None:
            out["frame_x0_px"], out["frame_y0_px"] = self.frame_origin_px
        if self.frame_ref is not None:
            out["frame_file"], out["frame_plane"] = self.frame_ref
        if self.light:
            out["light"] = dict(self.light)
        if self.spots is not None:
            out["spots"] = dict(self.spots)
        return out

    @classmethod
    def from_json(cls, data: Any) -> Step:
        """A step from its JSON object; ValueError naming the problem when it is not one."""
        if not isinstance(data, Mapping):
            raise ValueError(f"not a JSON object but {type(data).__name__}")
        tick = data.get("tick")
        if type(tick) is not int or tick < 0:
            raise ValueError(f"tick must be a whole number >= 0, got {tick!r}")
        listed = data.get("particles")
        if listed is not None:
            if not isinstance(listed, list) or not listed or not all(
                    isinstance(p, Mapping) for p in listed):
                raise ValueError("particles must be a non-empty list of objects")
            particles = tuple(ParticleStep.from_json(p, i, nested=True)
                              for i, p in enumerate(listed))
        else:
            particles = (ParticleStep.from_json(data),)
        times = {k: v for k in TIME_KEYS if (v := _opt(data.get(k), k)) is not None}
        stage = data.get("stage_ms")
        x0, y0 = data.get("frame_x0_px"), data.get("frame_y0_px")
        frame_index = data.get("frame_index")
        light = data.get("light")
        file, plane = data.get("frame_file"), data.get("frame_plane")
        return cls(
            tick=tick, t_s=_num(data.get("t_s"), "t_s"), particles=particles,
            intensity_w_mm2=_num(data.get("intensity_w_mm2"), "intensity_w_mm2"),
            times=times,
            frame_index=frame_index if type(frame_index) is int else None,
            compute_ms=_opt(data.get("compute_ms"), "compute_ms") or 0.0,
            stage_ms={str(k): float(v) for k, v in stage.items() if _is_number(v)}
            if isinstance(stage, Mapping) else {},
            overruns=data["overruns"] if type(data.get("overruns")) is int else 0,
            frame_origin_px=(x0, y0) if type(x0) is int and type(y0) is int else None,
            light={str(k): str(v) for k, v in light.items() if v in ("on", "off", "unknown")}
            if isinstance(light, Mapping) else {},
            frame_ref=(file, plane) if isinstance(file, str) and type(plane) is int
            and plane >= 0 else None,
            spots=dict(spots) if isinstance(spots := data.get("spots"), Mapping) else None,
        )


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _num(value: Any, key: str) -> float:
    """A required finite number."""
    if not _is_number(value) or not math.isfinite(value):
        raise ValueError(f"{key} must be a finite number, got {value!r}")
    return float(value)


def _opt(value: Any, key: str) -> float | None:
    """An optional number (None stays None; NaN, written as null, too)."""
    if value is None:
        return None
    if not _is_number(value):
        raise ValueError(f"{key} must be a number or null, got {value!r}")
    return float(value) if math.isfinite(value) else None


def _int(value: Any, key: str) -> int:
    if type(value) is not int:
        raise ValueError(f"{key} must be a whole number, got {value!r}")
    return value


def _pair(value: Any, key: str) -> tuple[float, float] | None:
    if value is None:
        return None
    if not (isinstance(value, list) and len(value) == 2):
        raise ValueError(f"{key} must be [x, y], got {value!r}")
    return _num(value[0], key), _num(value[1], key)


def _window(value: Any) -> tuple[int, int, int, int] | None:
    if isinstance(value, list) and len(value) == 4 and all(type(v) is int for v in value):
        return value[0], value[1], value[2], value[3]
    return None
