"""The light at the sample: intensity (W/mm²) in, laser power and AOD blanking out.

The loop talks only to :class:`Illumination`. Through the optical calibration (the scanned
field's area and the fraction of the laser's power that reaches it) an intensity becomes a laser
power; intensity 0 means *blanked*: the AOD's RF is switched off (microseconds), the laser keeps
emitting at its last power while the run lasts. NaN, infinities and negative intensities are
refused before anything reaches a device; intensities above the maximum are clamped. The
safe-off sequence lives here, once: AOD RF off on every channel, laser emission off, then both
read back and logged, each step in its own guard so one failing does not skip the next.

Spot mode (addressed illumination, :meth:`Illumination.set_spots`): instead of the scanned
field, the beam visits one spot per driven particle in a cycle (a
:class:`~navctl.hardware.protocols.BeamScanner`), and a particle's time-averaged intensity is
the spot's peak intensity times the fraction of the cycle the beam dwells on it. The peak
intensity is the laser power reaching the sample over the spot's area (a top hat of radius
``SpotOptics.spot_radius_um``); :func:`plan_spots` (pure) chooses the peak and the fractions,
and scales the whole set down when it does not fit. The safe-off covers spot mode exactly as
the homogeneous one: the cycle is halted first, then the same sequence.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from navctl.hardware.calibration import AODCalibration
from navctl.hardware.errors import ConfigError, DeviceFaultError, HardwareError
from navctl.hardware.protocols import BeamScanner, Deflector, Laser

log = logging.getLogger(__name__)


class OpticalCalibration(BaseModel):
    """Intensity at the sample = laser power x transmission / field area, while RF is on."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    field_area_mm2: float = Field(0.1209, gt=0.0, le=100.0,
                                  description="the scanned field, 0.39 x 0.31 mm²")
    transmission: float = Field(0.5, gt=0.0, le=1.0,
                                description="fraction of the laser's output reaching the field")

    def intensity_w_mm2(self, power_w: float) -> float:
        return power_w * self.transmission / self.field_area_mm2

    def power_w(self, intensity_w_mm2: float) -> float:
        return intensity_w_mm2 * self.field_area_mm2 / self.transmission


class SpotOptics(BaseModel):
    """Spot mode's beam and schedule. The spot is a top hat of ``spot_radius_um`` at the
    sample (by default the particle's radius, 2.1 µm: a particle whose centre is within it is
    lit); its area turns laser power into the peak intensity. ``cycle_s``: the period of one
    visit of every spot, a whole fraction of the loop's period (each spot set starts a
    cycle): two cycles a 0.5 s tick. ``park_px``: where the beam waits in each
    cycle's first slot, out of every spot (the confirmation is read there, and the time the
    spots do not need is spent there): by default outside the camera's field, up and left of
    its corner; it must light nothing that matters."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    spot_radius_um: float = Field(2.1, gt=0.0, le=1000.0)
    cycle_s: float = Field(0.25, gt=0.0, le=10.0)
    park_px: tuple[float, float] = (-50.0, -50.0)

    @property
    def spot_area_mm2(self) -> float:
        return math.pi * (self.spot_radius_um * 1e-3) ** 2

    def peak_w_mm2(self, power_w: float, transmission: float) -> float:
        """The intensity inside the spot for a laser power (W/mm²)."""
        return power_w * transmission / self.spot_area_mm2

    def power_w(self, peak_w_mm2: float, transmission: float) -> float:
        """The laser power that gives a peak intensity (W)."""
        return peak_w_mm2 * self.spot_area_mm2 / transmission


@dataclass(frozen=True)
class SpotTarget:
    """One spot of a spot set: where (image px: x = column, y = row) and the time-averaged
    intensity wanted there (W/mm²; 0: no spot)."""

    x_px: float
    y_px: float
    intensity_w_mm2: float


@dataclass(frozen=True)
class SpotPlan:
    """What :func:`plan_spots` decided for a spot set: per requested spot its fraction of the
    cycle (0 for a request of 0), the peak intensity, and ``scale`` (<= 1): the factor every
    request was multiplied by to fit (1: the set was delivered as asked). The cycle is a park
    slot (``park_s``) and then one slot per spot, each after a hop of ``hop_s``."""

    requested_w_mm2: tuple[float, ...]
    fractions: tuple[float, ...]
    peak_w_mm2: float
    scale: float
    cycle_s: float
    hop_s: float
    park_s: float

    @property
    def active(self) -> tuple[int, ...]:
        """The indices of the spots that are visited (fraction > 0)."""
        return tuple(i for i, f in enumerate(self.fractions) if f > 0)

    @property
    def hops(self) -> int:
        """Hops a cycle: one into the park, one into each visited spot (0: nothing lit)."""
        return len(self.active) + 1 if self.active else 0

    @property
    def dwell_s(self) -> tuple[float, ...]:
        return tuple(f * self.cycle_s for f in self.fractions)

    @property
    def achieved_w_mm2(self) -> tuple[float, ...]:
        """The time-averaged intensity each spot gets: peak x fraction (= scale x request)."""
        return tuple(self.peak_w_mm2 * f for f in self.fractions)

    def as_dict(self) -> dict[str, Any]:
        """For a tick's log line (JSON-ready): what was asked (after the clamp to the
        maximum intensity), the scale, the peak, the fractions, the cycle and what each spot
        gets."""
        return {"requested_w_mm2": list(self.requested_w_mm2), "scale": self.scale,
                "peak_w_mm2": self.peak_w_mm2, "fractions": list(self.fractions),
                "cycle_s": self.cycle_s, "hop_s": self.hop_s, "park_s": self.park_s,
                "achieved_w_mm2": list(self.achieved_w_mm2)}


def max_spots(*, hop_s: float, cycle_s: float, confirm_s: float = 0.0) -> int:
    """The most spots a cycle holds: n + 1 hops of ``hop_s`` and the park's ``confirm_s``
    must leave some of ``cycle_s`` for the spots (:func:`plan_spots` refuses more). For a
    loop to check once, before its first spot set (e.g. ``max_spots(hop_s=scanner.hop_s,
    cycle_s=optics.cycle_s, confirm_s=scanner.confirm_s)``)."""
    room = (cycle_s - confirm_s) / hop_s if hop_s > 0 else math.inf  # n + 1 < room
    if not room < 1e9:
        return 10**9  # no limit that matters

    def fits(n: int) -> bool:  # the planner's own test, on the same floating-point numbers
        return 1.0 - ((n + 1) * hop_s + confirm_s) / cycle_s > 0

    n = max(math.floor(room) - 1, 0)  # within one of the answer: rounding decides
    for _ in range(3):
        if n > 0 and not fits(n):
            n -= 1
        elif fits(n + 1):
            n += 1
    return n if fits(n) else 0


def plan_spots(intensities_w_mm2: Sequence[float], *, max_peak_w_mm2: float, hop_s: float,
               cycle_s: float, confirm_s: float = 0.0, peak_step_w_mm2: float = 0.0) -> SpotPlan:
    """The dwell fractions and the peak intensity that deliver ``intensities_w_mm2`` as
    time averages, or as much of them as fits, all scaled by the same factor. Pure.

    A cycle of ``cycle_s`` holds n + 1 hops of ``hop_s`` (into the park slot and into each of
    the n spots with a request > 0), the park's dwell of at least ``confirm_s`` (the
    once-a-tick confirmation is read there) and the spots' dwells; what is left, the
    fraction ``available``, is shared by the spots in proportion to their requests. The peak
    is the least that delivers the set in it, sum(I) / available, rounded up to the laser's
    power step (``peak_step_w_mm2``; the rest of the cycle goes to the park) and at most
    ``max_peak_w_mm2`` (the laser's maximum power): beyond that every request is scaled by
    ``scale`` = max_peak x available / sum(I). So the peak never exceeds the maximum, the
    fractions and the hops never exceed the cycle, equal requests get equal fractions, and
    each spot gets scale x its request.

    Raises ValueError for a request that is negative or not finite, and for a set whose hops
    alone do not fit in the cycle (naming how many spots do).

    Examples
    --------
    >>> plan = plan_spots([0.5, 0.5, 0.0], max_peak_w_mm2=100.0, hop_s=0.004, cycle_s=0.25)
    >>> plan.scale, plan.fractions[0] == plan.fractions[1], plan.fractions[2]
    (1.0, True, 0.0)
    """
    requested = tuple(float(v) for v in intensities_w_mm2)
    for k, value in enumerate(requested):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"spot {k}: intensity must be a finite number >= 0 W/mm², "
                             f"got {value!r}")
    for name, value, low in (("max_peak_w_mm2", max_peak_w_mm2, 0.0), ("hop_s", hop_s, 0.0),
                             ("cycle_s", cycle_s, 0.0), ("confirm_s", confirm_s, 0.0),
                             ("peak_step_w_mm2", peak_step_w_mm2, 0.0)):
        strict = name in ("max_peak_w_mm2", "cycle_s")
        if not (math.isfinite(value) and (value > low if strict else value >= low)):
            raise ValueError(f"{name} must be a finite number {'>' if strict else '>='} 0, "
                             f"got {value!r}")
    n = sum(v > 0 for v in requested)
    if n == 0:
        return SpotPlan(requested, (0.0,) * len(requested), 0.0, 1.0, cycle_s, hop_s, 0.0)
    reserved_s = (n + 1) * hop_s + confirm_s
    available = 1.0 - reserved_s / cycle_s
    if available <= 0:
        fit = max_spots(hop_s=hop_s, cycle_s=cycle_s, confirm_s=confirm_s)
        raise ValueError(f"{n} spots do not fit in a {cycle_s:g} s cycle: {n + 1} hops of "
                         f"{hop_s * 1e3:.2f} ms and the {confirm_s * 1e3:.1f} ms confirmation "
                         f"take {reserved_s * 1e3:.1f} ms; at most {fit} spots, or a longer "
                         "cycle")
    total = sum(requested)
    needed = total / available
    peak = needed
    if peak_step_w_mm2 > 0:
        peak = max(math.ceil(needed / peak_step_w_mm2 - 1e-9) * peak_step_w_mm2, needed)
    if peak <= max_peak_w_mm2:
        scale = 1.0
    else:  # the laser cannot: the most it can, shared in proportion
        peak = max_peak_w_mm2
        scale = min(1.0, peak * available / total)
    fractions = tuple(scale * v / peak for v in requested)
    park_s = max(cycle_s - sum(f * cycle_s for f in fractions) - (n + 1) * hop_s, 0.0)
    return SpotPlan(requested, fractions, peak, scale, cycle_s, hop_s, park_s)


@dataclass(frozen=True)
class SpotMode:
    """What spot mode needs: the scanner, the AOD's frequency -> position map (from
    ``navctl calibrate aod``) and the spot's optics."""

    scanner: BeamScanner
    aod_map: AODCalibration
    optics: SpotOptics = field(default_factory=SpotOptics)


@dataclass
class SafeOffReport:
    """What the safe-off sequence did and read back (None: could not be read back)."""

    aod_rf_off: bool | None = None
    laser_off: bool | None = None
    errors: list[str] = field(default_factory=list)

    @property
    def confirmed(self) -> bool:
        """Both devices read back off."""
        return self.aod_rf_off is True and self.laser_off is True

    def as_dict(self) -> dict[str, object]:
        return {"aod_rf_off": self.aod_rf_off, "laser_off": self.laser_off,
                "confirmed": self.confirmed, "errors": list(self.errors)}


class Illumination:
    """Commands intensities through a laser and a deflector; see the module docstring.

    ``before_change`` is called before any device setting changes (the simulated rig uses it
    to advance its physics with the light that was on until then).
    """

    def __init__(
        self,
        laser: Laser,
        deflector: Deflector,
        optics: OpticalCalibration,
        max_intensity_w_mm2: float,
        before_change: Callable[[], None] | None = None,
    ) -> None:
        needed = optics.power_w(max_intensity_w_mm2)
        if needed > laser.max_power_w * (1 + 1e-9):
            raise ConfigError(
                f"the maximum intensity {max_intensity_w_mm2} W/mm² (of the calibration) needs "
                f"{needed:.4f} W of laser power, more than the laser's maximum "
                f"{laser.max_power_w} W; lower calibration.max_intensity_w_mm2")
        self.laser = laser
        self.deflector = deflector
        self.optics = optics
        self.max_intensity_w_mm2 = max_intensity_w_mm2
        self.before_change = before_change
        self.armed = False
        self.intensity_w_mm2 = 0.0  # last commanded (0 = blanked)
        self._power_w: float | None = None
        self._rf_on: bool | None = None  # None: unknown, set it
        #: what the devices last *confirmed* (read back), not what was commanded; None while
        #: unknown (never read, a reply failed, or replies out of step)
        self.emission_confirmed: bool | None = None
        self.rf_confirmed: bool | None = None
        #: spot mode, once enabled (:meth:`enable_spots`); the last spot set (as asked) and
        #: its plan
        self.spots: SpotMode | None = None
        self.spot_targets: tuple[SpotTarget, ...] = ()
        self.spot_plan: SpotPlan | None = None
        self._spots_on = False  # a cycle may be running: halt it before anything else

    @property
    def spots_on(self) -> bool:
        """A spot cycle may be running (from a :meth:`set_spots` that lit something until
        the next blank, homogeneous intensity or safe-off)."""
        return self._spots_on

    def light(self) -> dict[str, str]:
        """The confirmed state, for the operator: laser emission and AOD RF each ``on``,
        ``off`` or ``unknown`` (a device whose replies are no longer trusted is unknown)."""
        def word(state: bool | None, trusted: bool) -> str:
            return "unknown" if state is None or not trusted else ("on" if state else "off")

        return {"laser": word(self.emission_confirmed, self.laser.replies_trusted),
                "aod": word(self.rf_confirmed, self.deflector.replies_trusted)}

    def _rf(self, on: bool) -> None:
        """RF on/off, confirmed from the status (set_rf raises otherwise)."""
        self.rf_confirmed = None
        self.deflector.set_rf(on)
        self.rf_confirmed = on

    def _emission(self, on: bool) -> None:
        self.emission_confirmed = None
        self.laser.set_emission(on)  # read back with the laser's own query
        self.emission_confirmed = on

    def arm(self) -> None:
        """Ready to illuminate: beam blanked, laser at zero power, emission on (read back)."""
        self.blank()
        self._set_power(0.0)
        self._changing()
        self._emission(True)
        self.armed = True
        log.info("illumination armed: laser emitting, beam blanked")

    def set_intensity_w_mm2(self, intensity_w_mm2: float) -> float:
        """Command an intensity; returns the one actually commanded (after the clamp)."""
        if not math.isfinite(intensity_w_mm2) or intensity_w_mm2 < 0:
            raise ValueError(f"intensity must be a finite number >= 0 W/mm², "
                             f"got {intensity_w_mm2!r}")
        if not self.armed:
            raise HardwareError("illumination is not armed; call arm() first")
        intensity = min(intensity_w_mm2, self.max_intensity_w_mm2)
        if self._spots_on:  # from spot mode back to the scanned field
            self.blank()
        if intensity == 0.0:
            self.blank()
        else:
            self._set_power(self.optics.power_w(intensity))
            if self._rf_on is not True:
                self._changing()
                self._rf(True)
                self._rf_on = True
        self.intensity_w_mm2 = intensity
        return intensity

    def enable_spots(self, mode: SpotMode) -> None:
        """Make :meth:`set_spots` available, with ``mode``'s scanner, map and optics. The
        safe-off halts its cycle from now on."""
        if self._spots_on:
            raise HardwareError("a spot cycle is running; blank() before changing spot mode")
        self.spots = mode

    def set_spots(self, targets: Sequence[SpotTarget]) -> SpotPlan:
        """Spot mode: light each target's spot with its time-averaged intensity (clamped to
        the maximum, as :meth:`set_intensity_w_mm2` clamps), or as much of the set as fits:
        returns the :func:`plan_spots` plan, whose ``scale`` says by how much the set was cut
        (log it). Targets of 0 get no spot; a set of nothing but 0 blanks. NaN, infinities,
        negative intensities and positions whose frequencies are outside the AOD's range are
        refused (ValueError) before any device changes. The laser power is lowered before
        the new cycle starts and raised after it, so no spot gets more than either set asks
        for while they change."""
        mode = self.spots
        if mode is None:
            raise HardwareError("spot mode is not enabled; call enable_spots() first")
        targets = list(targets)
        for k, t in enumerate(targets):
            if not (math.isfinite(t.x_px) and math.isfinite(t.y_px)):
                raise ValueError(f"spot {k}: position must be finite px, got "
                                 f"({t.x_px!r}, {t.y_px!r})")
            if not (math.isfinite(t.intensity_w_mm2) and t.intensity_w_mm2 >= 0):
                raise ValueError(f"spot {k}: intensity must be a finite number >= 0 W/mm², "
                                 f"got {t.intensity_w_mm2!r}")
        if not self.armed:
            raise HardwareError("illumination is not armed; call arm() first")
        transmission = self.optics.transmission
        plan = plan_spots(
            [min(t.intensity_w_mm2, self.max_intensity_w_mm2) for t in targets],
            max_peak_w_mm2=mode.optics.peak_w_mm2(self.laser.max_power_w, transmission),
            hop_s=mode.scanner.hop_s, cycle_s=mode.optics.cycle_s,
            confirm_s=mode.scanner.confirm_s,
            peak_step_w_mm2=mode.optics.peak_w_mm2(self.laser.power_step_w, transmission))
        if not plan.active:
            self.blank()
            self.spot_targets, self.spot_plan = tuple(targets), plan
            return plan
        xs = [mode.optics.park_px[0], *(targets[i].x_px for i in plan.active)]
        ys = [mode.optics.park_px[1], *(targets[i].y_px for i in plan.active)]
        f_x, f_y = mode.aod_map.frequencies_mhz(xs, ys)
        spots = [(float(a), float(b)) for a, b in zip(f_x, f_y, strict=True)]
        dwell = [plan.park_s, *(plan.dwell_s[i] for i in plan.active)]
        mode.scanner.check_spots(spots, dwell)  # out of the AOD's range: nothing changed
        power = mode.optics.power_w(plan.peak_w_mm2, transmission)
        lower_first = self._power_w is None or power <= self._power_w
        if lower_first:
            self._set_power(power)
        self._changing()
        self._spots_on = True  # from here on a cycle may run: blank() and safe_off() halt it
        self._rf_on = None
        self.rf_confirmed = None
        mode.scanner.set_spots(spots, dwell)
        self._rf_on = True
        self.rf_confirmed = True  # switched on and confirmed, or on as last confirmed
        if not lower_first:
            self._set_power(power)
        self.intensity_w_mm2 = max(plan.achieved_w_mm2)
        self.spot_targets, self.spot_plan = tuple(targets), plan
        return plan

    def check(self) -> None:
        """While armed, confirm both devices are as commanded (one query each): the laser
        still emits and every AOD channel's RF is as last set. Otherwise a failure would
        only show when a setting next changes, which with a steady intensity may be never.
        A laser that stopped by itself (fault, interlock) raises DeviceFaultError saying why;
        RF in the wrong state raises DeviceFaultError; a device that no longer answers
        raises its own error. In spot mode the AOD's part is the scanner's once-a-tick
        confirmation (its product id and status in one read, in the park slot)."""
        if not self.armed:
            return
        self.emission_confirmed = None
        self.emission_confirmed = self.laser.emission()
        if not self.emission_confirmed:
            reason = self.laser.why_not_emitting()
            raise DeviceFaultError(f"laser will not emit: {reason}" if reason else
                                   "the laser stopped emitting by itself")
        if self._spots_on and self.spots is not None:
            self.rf_confirmed = None
            confirmed = self.spots.scanner.confirm()  # raises unless on, in the cycle
            self.rf_confirmed = any(s.on for s in confirmed.values())
            return
        self.deflector.ping()
        if self._rf_on is not None:
            self.rf_confirmed = None
            status = self.deflector.status().values()
            self.rf_confirmed = any(s.on for s in status)  # any channel on: light may pass
            wrong = [s.channel for s in status if s.on != self._rf_on]
            if wrong:
                raise DeviceFaultError(f"AOD channel(s) {wrong} are not "
                                       f"{'on' if self._rf_on else 'off'} as set")

    def blank(self) -> None:
        """RF off on every AOD channel: no light reaches the sample. In spot mode the cycle
        is stopped first (and the channels' frequencies restored)."""
        if self._spots_on and self.spots is not None:
            self._changing()
            self._rf_on = None
            self.rf_confirmed = None
            self._spots_on = False
            self.spots.scanner.stop()  # halt, RF off (confirmed), frequencies restored
            self._rf_on = False
            self.rf_confirmed = False
        elif self._rf_on is not False:
            self._changing()
            self._rf_on = None
            self._rf(False)
            self._rf_on = False
        self.intensity_w_mm2 = 0.0

    def _set_power(self, power_w: float) -> None:
        if self._power_w is None or abs(power_w - self._power_w) > 1e-6:
            self._changing()
            self._power_w = None
            self._power_w = self.laser.set_power_w(power_w)

    def _changing(self) -> None:
        if self.before_change is not None:
            self.before_change()

    def safe_off(self) -> SafeOffReport:
        """AOD RF off, laser off, both read back and logged (:func:`safe_off`). In spot
        mode the cycle is halted first; and once the AOD is read back off on lines that
        never fell out of step, its channels are put back at the frequencies they had before
        spot mode (guarded: a failure there is logged, the light is off already)."""
        self.armed = False
        self.intensity_w_mm2 = 0.0
        self._changing()
        self._rf_on = None
        scanner = self.spots.scanner if self.spots is not None else None
        self._spots_on = False
        report = safe_off(self.laser, self.deflector, scanner=scanner)
        self.emission_confirmed = None if report.laser_off is None else not report.laser_off
        self.rf_confirmed = None if report.aod_rf_off is None else not report.aod_rf_off
        if scanner is not None and report.aod_rf_off is True and self.deflector.replies_trusted:
            try:
                scanner.restore()
            except (HardwareError, ValueError) as exc:
                log.warning("safe-off: the AOD is off, but its frequencies were not put back "
                            "(the homogeneous scan may be off centre): %s", exc)
        return report


def safe_off(laser: Laser | None, deflector: Deflector | None,
             unconfirmed_level: int = logging.ERROR,
             scanner: BeamScanner | None = None) -> SafeOffReport:
    """The safe-off sequence: AOD RF off on every channel, laser emission off, then both read
    back and logged; every step guarded on its own, so one failing does not skip the next. A
    device that is None was never opened: its state is unknown (None in the report).
    ``unconfirmed_level``: the log level of the line that says the light is not confirmed
    off (lower it when the caller reports that itself, as a failed start does). With a
    ``scanner`` (spot mode) its cycle is halted first (no more hops: nothing is sent), then
    the same sequence."""
    report = SafeOffReport()
    steps: list[tuple[str, Callable[[], object]]] = []
    if scanner is not None:
        steps.append(("halting the spot cycle", scanner.halt))
    if deflector is not None:
        steps.append(("AOD RF off", lambda: deflector.set_rf(False)))
    if laser is not None:
        steps.append(("laser emission off", lambda: laser.set_emission(False)))
    for what, action in steps:
        try:
            action()
        except (HardwareError, ValueError) as exc:
            report.errors.append(f"{what}: {exc}")
            log.warning("safe-off: %s failed: %s", what, exc, exc_info=True)
    if deflector is not None:
        try:
            rf_off = not any(s.on for s in deflector.status().values())
            report.aod_rf_off = rf_off if deflector.replies_trusted else None
        except (HardwareError, ValueError) as exc:
            report.errors.append(f"AOD read-back: {exc}")
            log.warning("safe-off: reading the AOD back failed: %s", exc, exc_info=True)
    if laser is not None:
        try:
            laser_off = not laser.emission()
            report.laser_off = laser_off if laser.replies_trusted else None
        except (HardwareError, ValueError) as exc:
            report.errors.append(f"laser read-back: {exc}")
            log.warning("safe-off: reading the laser back failed: %s", exc, exc_info=True)
    for name, device in (("AOD", deflector), ("laser", laser)):
        if device is not None and not device.replies_trusted:
            report.errors.append(f"{name}: replies timed out or out of step earlier; "
                                 "its read-back is not a confirmation")
    # the one line the operator sees about the light when it is not confirmed off; the
    # failed steps above are in the run's log, with their tracebacks
    level = logging.INFO if report.confirmed else unconfirmed_level
    log.log(level, "safe-off: AOD RF off %s, laser off %s%s", report.aod_rf_off,
            report.laser_off, f" ({'; '.join(report.errors)})" if report.errors else "")
    return report
