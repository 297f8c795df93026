"""The rig: the one owner of the devices' lifetime.

::

    with open_rig(config, guard) as rig:   # camera checked, laser and AOD opened (each off at
        ...                                # connect, read back), kernels warm, camera open
    rig.safe_off                           # what the teardown read back

Entering opens, in this order: the camera source is checked (a bad file or URL is bad input,
with nothing opened), the watchdog's heartbeat (when configured: fed from now until the end of
the teardown), the laser, then the AOD (each switched off at connect and read back; when
one fails the other is still opened, so that it too is off), the illumination on them, the
compiled kernels (warmed up while signals are polled), and the camera. Leaving, whatever
happened inside or while entering, runs the one teardown, each step guarded on its own:

    safe-off (AOD RF off, laser off, both read back) -> close the camera -> close the devices
    -> a port that answered the *other* instrument's protocol (swapped cables) is switched off
       in the protocol it answered -> the watchdog's last line, ``stop``

and keeps what was read back in :attr:`Rig.safe_off`. Nothing else in navctl switches a
device off or closes one: the loop, the calibration and every command borrow an open rig. The
teardown never polls for signals, so a signal cannot cut it short.

A device with a port is real, a device without is simulated; the camera ``sim`` is the
simulated rig, a path is a recording played as if live. Without real hardware (no port, no
``opencv:N`` or ``mmcore:`` camera) the run is in virtual time unless ``realtime`` is set.
Simulated camera with a real laser and AOD is the *mixed* mode for commissioning: the
simulated particle then follows the commanded intensity.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray

from navctl.controller import signals
from navctl.controller.config import LaserConfig, RigConfig
from navctl.hardware.aod import MPDSDeflector, MPDSScanner
from navctl.hardware.calibration import AODCalibration
from navctl.hardware.cameras import FileCamera, OpenCVCamera
from navctl.hardware.errors import ConfigError, HardwareError, WrongDeviceError
from navctl.hardware.files import check_frame_source
from navctl.hardware.illumination import (
    Illumination,
    SafeOffReport,
    SpotMode,
    SpotOptics,
    safe_off,
)
from navctl.hardware.laser import CoboltLaser
from navctl.hardware.protocols import Camera
from navctl.hardware.watchdog import Heartbeat
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.devices import SimCobolt, SimMPDS, SimSerial
from navctl.sim_camera.rig import SimRig
from navctl.sim_camera.spots import SimAOD, SpotLight, spot_intensities

log = logging.getLogger(__name__)


class StartFailed(Exception):  # noqa: N818 (it carries the cause; the cause is the error)
    """The rig could not be brought up: ``cause`` says why (a bad port or value: exit 2; a
    device fault: exit 1; a signal: 130/143). Every device opened before was switched off and
    released; ``report`` says what was read back (None: unknown, e.g. never answered)."""

    def __init__(self, cause: BaseException, report: SafeOffReport) -> None:
        super().__init__(str(cause))
        self.cause, self.report = cause, report


@dataclass
class DeviceInfo:
    """One device of the rig, as the ``devices`` list of run.json, the summary and
    ``navctl check --json`` describes it (docs/running.md): its role, whether it is real,
    its port, what it said of itself, and how its teardown ended."""

    role: str  # laser | aod | camera | watchdog
    real: bool
    url: str | None = None
    identity: dict[str, Any] = field(default_factory=dict)
    state_before: dict[str, Any] = field(default_factory=dict)
    off_confirmed: bool | None = None
    problem: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"role": self.role, "real": self.real, "url": self.url,
                "identity": dict(self.identity), "state_before": dict(self.state_before),
                "off_confirmed": self.off_confirmed, "problem": self.problem}


class Rig:
    """Everything a run uses; see the module docstring. Open it with ``with open_rig(...)``.

    ``clock`` is the run's clock (virtual in a simulated run); ``sleep`` advances it (the
    devices' own waits); ``wait`` is the loop's: it sleeps in slices and polls for signals.
    """

    def __init__(self, config: RigConfig, guard: signals.SignalGuard | None = None,
                 warm_up: bool = True) -> None:
        self.config = config
        self.guard = guard
        self._warm_up = warm_up
        virtual = not (config.real_hardware or config.realtime)
        self.virtual_time = virtual
        if virtual:
            vc = VirtualClock(start_s=1000.0)
            self.clock: Callable[[], float] = vc
            self.sleep: Callable[[float], None] = vc.sleep
        else:
            self.clock, self.sleep = time.monotonic, time.sleep
        self.sim: SimRig | None = None
        self.camera: Camera | None = None
        self.laser: CoboltLaser | None = None
        self.aod: MPDSDeflector | None = None
        self.illumination: Illumination | None = None
        self.watchdog: Heartbeat | None = None
        self.pixel_size_um = config.camera.pixel_size_um
        self.pixel_size_from = "camera.pixel_size_um"
        self.devices: dict[str, DeviceInfo] = {}
        self.safe_off: SafeOffReport | None = None
        self._failures: dict[str, BaseException] = {}
        self._camera_open = False
        self._entered = False

    def wait(self, seconds: float, also: Callable[[], None] | None = None) -> None:
        """The loop's sleep: ``seconds`` on the run's clock, polling for signals (and calling
        ``also``, e.g. the view's stop) in slices in real time; in virtual time at once (it
        costs no wall-clock time, and one step keeps the clock's sums exact)."""
        if self.virtual_time:
            signals.check()
            if also is not None:
                also()
            self.sleep(seconds)
        else:
            signals.sleep(seconds, self.sleep, also)

    # -- up ----------------------------------------------------------------------------------

    def __enter__(self) -> Self:
        if self._entered:
            raise RuntimeError("a rig is opened once")
        self._entered = True
        try:
            self._open()
        except BaseException as exc:
            self._teardown()
            cause = exc if not self._failures else next(iter(self._failures.values()))
            if isinstance(exc, signals.RunAborted):
                cause = exc  # stopped while starting: that is what the operator did
            assert self.safe_off is not None
            raise StartFailed(cause, self.safe_off) from cause
        return self

    def _open(self) -> None:
        config = self.config
        mmcore = config.camera.source.startswith("mmcore:")
        needs_sim = config.simulated_camera or (mmcore and not (config.laser.port and
                                                                 config.aod.port))
        if needs_sim:
            self.sim = SimRig(config.sim_settings(), seed=config.seed, clock=self.clock,
                              sleep=self.sleep)
        self.camera = _camera(config, self.sim, self.clock, self.sleep)  # bad input first
        self.devices["camera"] = DeviceInfo("camera", not config.simulated_camera,
                                            config.camera.source)
        if config.watchdog.port:  # fed from before anything is armed to after the read-back
            wd = config.watchdog
            self.devices["watchdog"] = DeviceInfo("watchdog", True, wd.port, {
                "command": wd.command, "timeout_s": wd.timeout_s,
                "interval_s": wd.timeout_s / 4})
            self.watchdog = Heartbeat.open(wd.serial_settings(), wd.command, wd.timeout_s)
            self.watchdog.start()
            log.info("watchdog on %s: %r every %g s (it blanks after %g s without one)",
                     wd.port, wd.command, wd.timeout_s / 4, wd.timeout_s)
        mm_pixel = getattr(self.camera, "pixel_size_um", None) if mmcore else None
        if mm_pixel and "pixel_size_um" not in config.camera.model_fields_set:
            self.pixel_size_um = float(mm_pixel)
            self.pixel_size_from = "the Micro-Manager configuration"
        for role, opener in (("laser", self._open_laser), ("aod", self._open_aod)):
            signals.check()
            try:
                opener()
            except (HardwareError, ConfigError, ValueError) as exc:
                self._failures[role] = exc
                self.devices[role].problem = str(exc)
        if self._failures:
            raise next(iter(self._failures.values()))
        signals.check()
        assert self.laser is not None and self.aod is not None
        sim = self.sim
        self.illumination = Illumination(
            self.laser, self.aod, config.optics, config.calibration.max_intensity_w_mm2,
            before_change=sim.sync if sim is not None else None)
        # both read back off at connect (the drivers' own check): that is what is confirmed
        self.illumination.emission_confirmed = self.illumination.rf_confirmed = False
        if sim is not None and (config.laser.port or config.aod.port):
            illumination = self.illumination  # mixed mode: the particle follows the command
            sim.commanded_intensity = lambda: illumination.intensity_w_mm2
        if self._warm_up:
            from navctl.imaging import warm_up

            signals.wait_for(warm_up, "warm-up")  # compiled kernels ready before any light
        self.camera.open()
        self._camera_open = True

    def _open_laser(self) -> None:
        lc = self.config.laser
        self.devices["laser"] = DeviceInfo("laser", bool(lc.port), lc.port)
        if lc.port:
            self.laser = CoboltLaser.open(lc.serial_settings(), lc.max_power_w, *lc.terminators)
        else:
            device = self.sim.laser if self.sim is not None else SimCobolt(self.clock)
            self.laser = CoboltLaser(SimSerial(device, self.clock, self.sleep, lc.timeout_s,
                                               lc.write_timeout_s), lc.max_power_w, lc.retries)
        info = self.devices["laser"]
        info.identity = {"serial_number": self.laser.serial_number}
        # read after the switch-off at connect (navctl's first commands are always off)
        interlock_open = self.laser.interlock_open()
        info.state_before = {"emission": "off (switched off at connect, read back)",
                             "max_power_w": self.laser.device_max_power_w,
                             "interlock": "open" if interlock_open else "closed",
                             "fault_code": self.laser.fault_code()}
        if interlock_open:
            log.warning("laser %s: its interlock is open: it will not emit until it is "
                        "closed", self.laser.serial_number)

    def _open_aod(self) -> None:
        ac = self.config.aod
        self.devices["aod"] = DeviceInfo("aod", bool(ac.port), ac.port)
        if ac.port:
            self.aod = MPDSDeflector.open(ac.serial_settings(), ac.channels, ac.rf_power_dbm,
                                          *ac.terminators)
        else:
            device = self.sim.aod if self.sim is not None else SimMPDS(self.clock)
            self.aod = MPDSDeflector(SimSerial(device, self.clock, self.sleep, ac.timeout_s,
                                               ac.write_timeout_s), ac.channels, ac.retries,
                                     ac.rf_power_dbm)
        info = self.devices["aod"]
        info.identity = {"product_id": self.aod.product}
        info.state_before = {"rf": "off (switched off at connect, read back)", "channels": {
            str(c): {"frequency_mhz": s.frequency_mhz, "power_dbm": s.power_dbm}
            for c, s in self.aod.status().items()}}

    def spot_mode(self, aod_map: AODCalibration | None = None,
                  optics: SpotOptics | None = None,
                  sim_aod: SimAOD | None = None) -> MPDSScanner:
        """Enable spot mode on the open rig: :meth:`Illumination.set_spots` then drives the
        AOD driver's hop cycle (channel 1 x, channel 2 y). Call it once, before the first
        spot set; returns the scanner (its ``hop_s`` and ``confirm_s`` bound what fits, see
        :func:`navctl.hardware.illumination.max_spots`).

        ``aod_map`` (image px -> frequencies): given, it is used; else the file of
        ``aod_calibration`` in the config (``navctl calibrate aod``); else, on a simulated
        AOD, the simulated AOD's true map (``sim_aod``, default :class:`SimAOD`); a real AOD
        with neither is a ConfigError (its map is unknown: calibrate it first).
        ``optics``: default the config's ``[spots]``. Each spot set starts a cycle (in its
        park slot, where it is confirmed), so the loop's period must be a whole number of
        ``optics.cycle_s`` (ConfigError otherwise); the park must map into the AOD's range.

        A real AOD (a port) runs the cycle in a background thread, in real time; a simulated
        one gets each spot set as one cycle at once (whatever the clock: the simulated light
        is computed from the cycle, :class:`SpotLight`). On the simulated rig (simulated
        laser and AOD) the particle is then driven by the light the cycle puts on it, where
        ``sim_aod`` says the beam goes; in the mixed mode (simulated camera, real ports) by
        what the last plan gives at its position (:func:`_drive_the_simulated_particles`).
        The teardown halts the cycle before its safe-off."""
        assert self.aod is not None and self.illumination is not None, "an open rig"
        config = self.config
        optics = optics or config.spots
        period = config.loop.period_s
        cycles = period / optics.cycle_s
        if round(cycles) < 1 or abs(cycles - round(cycles)) > 1e-6:
            raise ConfigError(f"spots.cycle_s ({optics.cycle_s:g} s) must divide the loop's "
                              f"period ({period:g} s) a whole number of times: each spot set "
                              "starts a cycle, and a tick must hold whole cycles")
        truth = sim_aod or SimAOD()
        real_aod = bool(config.aod.port)
        if aod_map is None and config.aod_calibration:
            from navctl.controller.calibration_files import read_aod_calibration

            aod_map = read_aod_calibration(Path(config.aod_calibration))
            log.info("spot mode: the AOD map of %s (residual %.3f px)", config.aod_calibration,
                     aod_map.residual_px)
        if aod_map is None:
            if real_aod:
                raise ConfigError("spot mode on a real AOD needs its map: run navctl calibrate "
                                  "aod, then set aod_calibration = \"FILE\" in rig.toml")
            aod_map = truth.calibration()
            log.info("spot mode: the simulated AOD's true map (no aod_calibration given)")
        scanner = MPDSScanner(self.aod, baudrate=config.aod.baudrate, threaded=real_aod,
                              clock=self.clock)
        park_mhz = [float(f) for f in aod_map.frequencies_mhz(*optics.park_px)]
        try:
            scanner.check_spots([(park_mhz[0], park_mhz[1])], [0.0])
        except ValueError as exc:
            raise ConfigError(f"spots.park_px {list(optics.park_px)}: the AOD map puts it out "
                              f"of the AOD's range ({exc}); choose a park nearer the field"
                              ) from None
        sim = self.sim
        if sim is not None:
            light = self.illumination
            if not (config.laser.port or config.aod.port):
                spot_light = SpotLight(sim.laser, sim.aod, scanner, sim.settings.optics,
                                       sim.settings.pixel_size_um, truth)
                _drive_the_simulated_particles(sim, spot_light.intensity_of)
            else:  # mixed (a real laser or AOD): the particle follows what was planned
                radius_px = optics.spot_radius_um / sim.settings.pixel_size_um
                _drive_the_simulated_particles(
                    sim, lambda positions_px: planned_intensity_of(light, positions_px,
                                                                   radius_px))
        self.illumination.enable_spots(SpotMode(scanner, aod_map, optics))
        return scanner

    # -- down --------------------------------------------------------------------------------

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._teardown()

    def _teardown(self) -> None:
        """The one teardown (see the module docstring). Never raises, never polls."""
        if self.safe_off is not None:
            return
        if self.illumination is not None:
            report = self.illumination.safe_off()
        else:
            # a start that failed: the caller says what happened (and what was read back)
            report = safe_off(self.laser, self.aod, logging.WARNING)
        report.errors[:0] = [f"{role}: {exc}" for role, exc in self._failures.items()]
        for role, device in (("laser", self.laser), ("AOD", self.aod)):
            if device is None and role.lower() not in self._failures:
                report.errors.append(f"{role}: never opened (the start ended before it)")
        if self.camera is not None and self._camera_open:
            try:
                self.camera.close()
            except BaseException as exc:
                log.warning("teardown: closing the camera failed: %s", exc, exc_info=True)
        for name, device in (("AOD", self.aod), ("laser", self.laser)):
            if device is not None:
                try:
                    device.close()
                except BaseException as exc:
                    log.warning("teardown: closing the %s failed: %s", name, exc,
                                exc_info=True)
        self._switch_off_swapped(report)
        if self.watchdog is not None:  # the devices are read back: now the last line, stop
            try:
                self.watchdog.stop()
            except BaseException as exc:
                log.warning("teardown: stopping the watchdog failed: %s", exc, exc_info=True)
            self.devices["watchdog"].problem = self.watchdog.failed
        if self.sim is not None:
            self.sim.close()
        if "laser" in self.devices:
            self.devices["laser"].off_confirmed = report.laser_off
        if "aod" in self.devices:
            self.devices["aod"].off_confirmed = report.aod_rf_off
        self.safe_off = report
        if self._failures:  # the caller reports it (a fault's summary, or bad input's line)
            log.warning("start failed; devices released: AOD RF off %s, laser off %s",
                        report.aod_rf_off, report.laser_off)

    def _switch_off_swapped(self, report: SafeOffReport) -> None:
        """A port that answered the other instrument's protocol: switch that instrument off
        in its own protocol, on that port (the given port's settings, the other driver).
        Each read-back then covers every device that answered in that protocol: a port that
        answered as the other instrument holds none of this kind."""
        laser_port, aod_port = self.config.laser.port, self.config.aod.port
        swapped_laser = isinstance(self._failures.get("laser"), WrongDeviceError)
        swapped_aod = isinstance(self._failures.get("aod"), WrongDeviceError)
        if not (swapped_laser or swapped_aod):
            return
        aods = [] if swapped_aod else [report.aod_rf_off]
        lasers = [] if swapped_laser else [report.laser_off]
        if swapped_laser and laser_port:
            aods.append(_switch_off_aod_on(laser_port, self.config, report))
        if swapped_aod and aod_port:
            lasers.append(_switch_off_laser_on(aod_port, self.config, report))
        report.aod_rf_off, report.laser_off = _all(aods), _all(lasers)

    # -- what the rig is -----------------------------------------------------------------------

    def device_list(self) -> list[dict[str, Any]]:
        """The contract's ``devices`` list (run.json, ``navctl check``)."""
        return [d.as_dict() for d in self.devices.values()]


def open_rig(config: RigConfig, guard: signals.SignalGuard | None = None,
             warm_up: bool = True) -> Rig:
    """The rig of ``config``, to be opened with ``with``: see the module docstring.
    ``warm_up``: compile (or load) the imaging kernels while entering."""
    return Rig(config, guard, warm_up)


def planned_intensity_of(light: Illumination, positions_px: ArrayLike,
                         radius_px: float) -> NDArray[np.float64]:
    """What the last spot set promised at each position (mixed mode: the real AOD's light
    is not simulated): each spot's planned time-averaged intensity within ``radius_px`` of
    its target; out of spot mode, the commanded homogeneous intensity everywhere."""
    positions = np.asarray(positions_px, dtype=np.float64).reshape(-1, 2)
    plan = light.spot_plan
    if not light.spots_on or plan is None:
        return np.full(len(positions), float(light.intensity_w_mm2))
    spots = [(t.x_px, t.y_px) for t in light.spot_targets]
    return spot_intensities(positions, spots, plan.fractions, plan.peak_w_mm2, radius_px)


def _drive_the_simulated_particles(sim: SimRig, intensity_of_px: Callable[[ArrayLike],
                                                                          NDArray[np.float64]]
                                   ) -> None:
    """THE ADAPTER POINT between spot mode and the simulated rig's physics: from now on the
    simulated particle(s) are driven by ``intensity_of_px(positions_px (N, 2)) -> (N,)``
    (image px) instead of the homogeneous field.

    A rig with the N-particle seam ``sim.intensity_of = f(positions_um (N, 2)) ->
    intensities (N,)`` gets it in µm; the one-particle rig (until that seam exists) gets
    it through ``sim.commanded_intensity``, at its one particle. When the seam has landed,
    only this function changes (the ``else`` branch goes)."""
    pixel_size_um = sim.settings.pixel_size_um

    def of_um(positions_um: ArrayLike) -> NDArray[np.float64]:
        positions = np.asarray(positions_um, dtype=np.float64).reshape(-1, 2)
        return intensity_of_px(positions / pixel_size_um)

    if hasattr(sim, "intensity_of"):  # the N-particle rig's seam (another change)
        setattr(sim, "intensity_of", of_um)  # noqa: B010 (not declared on this SimRig yet)
    else:
        sim.commanded_intensity = lambda: float(intensity_of_px(sim.position_px)[0])


def _camera(config: RigConfig, sim: SimRig | None, clock: Callable[[], float],
            sleep: Callable[[float], None]) -> Camera:
    """The configured camera; a recording is checked (its first frame read) here, before any
    device is opened, so a bad file is bad input with nothing switched on."""
    source = config.camera.source
    if source == "sim":
        assert sim is not None
        return sim.camera(config.camera.timeout_s)
    if source.startswith("mmcore:"):
        from navctl.hardware.cameras import MMCoreCamera, require_extra

        require_extra()
        cfg = source.removeprefix("mmcore:")
        try:
            is_file = Path(cfg).is_file()
        except OSError:
            is_file = False
        if not is_file:
            raise ConfigError(f"camera {source!r}: no Micro-Manager configuration file {cfg!r}")
        if sim is not None:  # a simulated laser or AOD: the sim device renders their particle
            from navctl.sim_camera import mm_device

            mm_device.attach(sim)
        camera = MMCoreCamera(cfg, config.camera.mm_device, config.camera.exposure_ms, clock,
                              config.camera.timeout_s)
        camera.load()  # a configuration that does not load: bad input, nothing else opened
        return camera
    if source.startswith("opencv:"):
        try:
            index = int(source.removeprefix("opencv:"))
        except ValueError:
            raise ConfigError(f"camera {source!r}: expected opencv:N with N a device "
                              "number, e.g. opencv:0") from None
        return OpenCVCamera(index, clock, config.camera.timeout_s)
    path = Path(source)
    try:
        exists = bool(source.strip()) and path.exists()
    except OSError:  # a name too long for the file system, ...: no such recording either
        exists = False
    if not exists:
        raise ConfigError(f"camera {source!r}: not sim, opencv:N or an existing recording")
    check_frame_source(path)
    return FileCamera(path, config.loop.period_s, clock, sleep, config.camera.timeout_s)


def _all(readings: list[bool | None]) -> bool | None:
    """Several read-backs of one kind of device as one: False if any is, else None if any is
    unknown (or there is none: no such device answered), else True."""
    if False in readings:
        return False
    return None if not readings or None in readings else True


def _switch_off_aod_on(url: str, config: RigConfig, report: SafeOffReport) -> bool | None:
    """The laser's port answered like an MPDS driver: switch that driver's RF off."""
    try:
        with MPDSDeflector.open(config.aod.serial_settings(url), config.aod.channels, None,
                                *config.aod.terminators):  # RF off at connect, confirmed
            pass
    except (HardwareError, ValueError) as exc:
        report.errors.append(f"the AOD driver on the laser's port {url}: {exc}")
        return None
    report.errors.append(f"the laser's port {url} has the AOD driver on it: its RF was "
                         "switched off and read back")
    return True


def _switch_off_laser_on(url: str, config: RigConfig, report: SafeOffReport) -> bool | None:
    """The AOD's port answered like a Cobolt laser: switch that laser off."""
    laser: LaserConfig = config.laser
    try:
        # any configured maximum will do: nothing is set but off; the smallest passes gmlp?
        with CoboltLaser.open(laser.serial_settings(url), 1e-6, *laser.terminators):
            pass  # off at connect, read back with l?
    except (HardwareError, ValueError) as exc:
        report.errors.append(f"the laser on the AOD's port {url}: {exc}")
        return None
    report.errors.append(f"the AOD's port {url} has the laser on it: it was switched off "
                         "and read back")
    return True

