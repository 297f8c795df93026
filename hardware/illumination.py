"""The light at the sample: intensity (W/mm²) in, laser power and AOD blanking out.

The loop talks only to :class:`Illumination`. Through the optical calibration (the scanned
field's area and the fraction of the laser's power that reaches it) an intensity becomes a laser
power; intensity 0 means *blanked*: the AOD's RF is switched off (microseconds), the laser keeps
emitting at its last power while the run lasts. NaN, infinities and negative intensities are
refused before anything reaches a device; intensities above the maximum are clamped. The
safe-off sequence lives here, once: AOD RF off on every channel, laser emission off, then both
read back and logged, each step in its own guard so one failing does not skip the next.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pydantic import BaseModel, ConfigDict, Field

from navctl.hardware.errors import ConfigError, DeviceFaultError, HardwareError
from navctl.hardware.protocols import Deflector, Laser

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

    def check(self) -> None:
        """While armed, confirm both devices are as commanded (one query each): the laser
        still emits and every AOD channel's RF is as last set. Otherwise a failure would
        only show when a setting next changes, which with a steady intensity may be never.
        A laser that stopped by itself (fault, interlock) raises DeviceFaultError saying why;
        RF in the wrong state raises DeviceFaultError; a device that no longer answers
        raises its own error."""
        if not self.armed:
            return
        self.emission_confirmed = None
        self.emission_confirmed = self.laser.emission()
        if not self.emission_confirmed:
            reason = self.laser.why_not_emitting()
            raise DeviceFaultError(f"laser will not emit: {reason}" if reason else
                                   "the laser stopped emitting by itself")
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
        """RF off on every AOD channel: no light reaches the sample."""
        if self._rf_on is not False:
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
        """AOD RF off, laser off, both read back and logged (:func:`safe_off`)."""
        self.armed = False
        self.intensity_w_mm2 = 0.0
        self._changing()
        self._rf_on = None
        report = safe_off(self.laser, self.deflector)
        self.emission_confirmed = None if report.laser_off is None else not report.laser_off
        self.rf_confirmed = None if report.aod_rf_off is None else not report.aod_rf_off
        return report


def safe_off(laser: Laser | None, deflector: Deflector | None,
             unconfirmed_level: int = logging.ERROR) -> SafeOffReport:
    """The safe-off sequence: AOD RF off on every channel, laser emission off, then both read
    back and logged; every step guarded on its own, so one failing does not skip the next. A
    device that is None was never opened: its state is unknown (None in the report).
    ``unconfirmed_level``: the log level of the line that says the light is not confirmed
    off (lower it when the caller reports that itself, as a failed start does)."""
    report = SafeOffReport()
    steps: list[tuple[str, Callable[[], object]]] = []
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
