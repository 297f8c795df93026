"""From a config to a ready loop: the simulated rig and/or the real devices, wired together.

A device with a port is real, a device without is simulated; the camera ``sim`` is the
simulated rig, a path is a recording played as if live. Without real hardware (no port, no
``opencv:N`` camera) the run is in virtual time (seconds of wall clock for hours of run)
unless ``realtime`` is set; any real device means real time. Simulated camera
with a real laser and AOD is the *mixed* mode for commissioning: the simulated particle then
follows the commanded intensity.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navctl.controller.config import RigConfig
from navctl.controller.live.loop import ControlLoop
from navctl.controller.live.recording import Recorder
from navctl.controller.live.signals import RunAborted, SignalGuard
from navctl.controller.policy_files import resolve_strategy
from navctl.hardware.aod import MPDSDeflector
from navctl.hardware.cameras import FileCamera, OpenCVCamera
from navctl.hardware.errors import ConfigError, HardwareError, WrongDeviceError
from navctl.hardware.files import check_frame_source
from navctl.hardware.illumination import Illumination, SafeOffReport
from navctl.hardware.laser import CoboltLaser
from navctl.hardware.protocols import Camera
from navctl.sim_camera.clock import VirtualClock
from navctl.sim_camera.devices import SimCobolt, SimMPDS, SimSerial
from navctl.sim_camera.rig import SimRig
from navctl.strategies import StrategyParams
from navctl.strategies.policy import Policy

log = logging.getLogger(__name__)


@dataclass
class Rig:
    """Everything a run uses, and how to close it."""

    camera: Camera
    laser: CoboltLaser
    aod: MPDSDeflector
    illumination: Illumination
    clock: Callable[[], float]
    sleep: Callable[[float], None]
    sim: SimRig | None = None
    closers: list[Callable[[], None]] = field(default_factory=list)
    pixel_size_um: float = 0.305
    pixel_size_from: str = "camera.pixel_size_um"

    def close(self) -> None:
        for close in self.closers:
            try:
                close()
            except Exception as exc:
                log.warning("closing a device failed: %s", exc, exc_info=True)
        if self.sim is not None:
            self.sim.close()


class StartFailed(Exception):  # noqa: N818 (it carries the cause; the cause is the error)
    """The rig could not be brought up: ``cause`` says why (a bad port or value: exit 2; a
    device fault: exit 1; a signal: 130/143). Every device opened before was switched off and
    released; ``report`` says what was read back (None: unknown, e.g. never answered)."""

    def __init__(self, cause: BaseException, report: SafeOffReport) -> None:
        super().__init__(str(cause))
        self.cause, self.report = cause, report


def _camera(config: RigConfig, sim: SimRig | None, clock: Callable[[], float],
            sleep: Callable[[float], None]) -> Camera:
    """The configured camera; a recording is checked (its first frame read) here, before any
    device is opened, so a bad file is bad input with nothing switched on."""
    source = config.camera.source
    if source == "sim":
        assert sim is not None
        return sim.camera(config.camera.timeout_s)
    if source.startswith("mmcore:"):
        from navctl.hardware.mmcore import MMCoreCamera, require_extra

        require_extra()
        cfg = source.removeprefix("mmcore:")
        if not Path(cfg).is_file():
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
    if not source.strip() or not path.exists():
        raise ConfigError(f"camera {source!r}: not sim, opencv:N or an existing recording")
    check_frame_source(path)
    return FileCamera(path, config.loop.period_s, clock, sleep, config.camera.timeout_s)


def _open_laser(config: RigConfig, sim: SimRig | None, clock: Callable[[], float],
                sleep: Callable[[float], None]) -> CoboltLaser:
    lc = config.laser
    if lc.port:
        return CoboltLaser.open(lc.serial_settings(), lc.max_power_w, *lc.terminators)
    device = sim.laser if sim is not None else SimCobolt(clock)
    return CoboltLaser(SimSerial(device, clock, sleep, lc.timeout_s, lc.write_timeout_s),
                       lc.max_power_w, lc.retries)


def _open_aod(config: RigConfig, sim: SimRig | None, clock: Callable[[], float],
              sleep: Callable[[float], None]) -> MPDSDeflector:
    ac = config.aod
    if ac.port:
        return MPDSDeflector.open(ac.serial_settings(), ac.channels, ac.rf_power_dbm,
                                  *ac.terminators)
    device = sim.aod if sim is not None else SimMPDS(clock)
    return MPDSDeflector(SimSerial(device, clock, sleep, ac.timeout_s, ac.write_timeout_s),
                         ac.channels, ac.retries, ac.rf_power_dbm)


def build_rig(config: RigConfig, guard: SignalGuard | None = None) -> Rig:
    """Open every device of ``config``, each switched off at connect (confirmed).

    The camera source is checked first, then the laser and the AOD are opened in turn; when
    one fails, the other is still opened (so that it, too, is off), and then both are switched
    off, read back and released, and :class:`StartFailed` says why and what was read back. A
    port that answers the other instrument's protocol (swapped cables) is switched off in the
    protocol it speaks."""
    virtual = not (config.real_hardware or config.realtime)
    clock: Callable[[], float]
    sleep: Callable[[float], None]
    if virtual:
        vc = VirtualClock(start_s=1000.0)
        clock, sleep = vc, vc.sleep
    else:
        clock, sleep = time.monotonic, time.sleep
    mmcore = config.camera.source.startswith("mmcore:")
    needs_sim = config.simulated_camera or (mmcore and not (config.laser.port and
                                                             config.aod.port))
    sim = (SimRig(config.sim_settings(), seed=config.seed, clock=clock, sleep=sleep)
           if needs_sim else None)
    camera = _camera(config, sim, clock, sleep)  # bad input: nothing has been opened yet
    pixel, pixel_from = config.camera.pixel_size_um, "camera.pixel_size_um"
    mm_pixel = getattr(camera, "pixel_size_um", None) if mmcore else None
    if mm_pixel and "pixel_size_um" not in config.camera.model_fields_set:
        pixel, pixel_from = float(mm_pixel), "the Micro-Manager configuration"
    laser: CoboltLaser | None = None
    aod: MPDSDeflector | None = None
    failures: dict[str, BaseException] = {}
    try:
        # A device's connect (off, read back) is never cut short by a signal: one that comes
        # meanwhile is remembered and stops the start once both devices are open, and off.
        with _shielded(guard):
            for kind, opener in (("laser", _open_laser), ("AOD", _open_aod)):
                try:
                    device = opener(config, sim, clock, sleep)
                except (HardwareError, ConfigError, ValueError) as exc:
                    failures[kind] = exc
                    continue
                if kind == "laser":
                    laser = device  # type: ignore[assignment]
                else:
                    aod = device  # type: ignore[assignment]
        if guard is not None and guard.received is not None:
            raise RunAborted(guard.received)
        if not failures:
            assert laser is not None and aod is not None
            illumination = Illumination(laser, aod, config.optics,
                                        config.calibration.max_intensity_w_mm2,
                                        before_change=sim.sync if sim is not None else None)
            if sim is not None and (config.laser.port or config.aod.port):
                # mixed mode: the simulated particle follows the commanded light
                sim.commanded_intensity = lambda: illumination.intensity_w_mm2
            closers: list[Callable[[], None]] = [aod.close, laser.close]  # AOD off first
            return Rig(camera, laser, aod, illumination, clock, sleep, sim, closers, pixel,
                       pixel_from)
    except BaseException as exc:  # a signal, or a value the devices refuse (Illumination)
        failures.setdefault("start", exc)
    if guard is not None:
        guard.shielded = True  # a second signal must not cut the release short
    report = _release(config, laser, aod, failures)
    if sim is not None:
        sim.close()
    with contextlib.suppress(Exception):
        camera.close()
    cause = failures.get("start") or next(iter(failures.values()))
    raise StartFailed(cause, report) from cause


@contextlib.contextmanager
def _shielded(guard: SignalGuard | None) -> Iterator[None]:
    """Signals are only remembered inside (the guard as it was afterwards)."""
    if guard is None:
        yield
        return
    was, guard.shielded = guard.shielded, True
    try:
        yield
    finally:
        guard.shielded = was


def _release(config: RigConfig, laser: CoboltLaser | None, aod: MPDSDeflector | None,
             failures: dict[str, BaseException]) -> SafeOffReport:
    """Switch off, read back and close what was opened; switch swapped ports off in the
    protocol they answered. None in the report: that device's state is unknown."""
    report = SafeOffReport()
    report.errors.extend(str(exc) for exc in failures.values())
    for kind, device in (("laser", laser), ("AOD", aod)):
        if device is None and kind not in failures:
            report.errors.append(f"{kind}: never opened (the start ended before it)")
    if aod is not None:
        try:
            aod.set_rf(False)  # confirmed from the status
            report.aod_rf_off = True if aod.replies_trusted else None
        except (HardwareError, ValueError) as exc:
            report.errors.append(f"AOD RF off: {exc}")
        aod.close()
    if laser is not None:
        try:
            laser.set_emission(False)  # read back with l?
            report.laser_off = True if laser.replies_trusted else None
        except (HardwareError, ValueError) as exc:
            report.errors.append(f"laser emission off: {exc}")
        laser.close()
    if isinstance(failures.get("laser"), WrongDeviceError) and config.laser.port:
        report.aod_rf_off = _switch_off_aod_on(config.laser.port, config, report)
    if isinstance(failures.get("AOD"), WrongDeviceError) and config.aod.port:
        report.laser_off = _switch_off_laser_on(config.aod.port, config, report)
    # the caller reports it (the summary of a fault, or the one line of bad input)
    log.warning("start failed; devices released: AOD RF off %s, laser off %s",
                report.aod_rf_off, report.laser_off)
    return report


def _switch_off_aod_on(url: str, config: RigConfig, report: SafeOffReport) -> bool | None:
    """The laser's port answered like an MPDS driver: switch that driver's RF off."""
    settings = config.aod.serial_settings().model_copy(update={"url": url})
    try:
        with MPDSDeflector.open(settings, config.aod.channels, None,
                                *config.aod.terminators):  # RF off at connect, confirmed
            pass
    except (HardwareError, ValueError) as exc:
        report.errors.append(f"the AOD driver on the laser's port {url}: {exc}")
        return None
    report.errors.append(f"the laser's port {url} has the AOD driver on it: its RF was "
                         "switched off")
    return True


def _switch_off_laser_on(url: str, config: RigConfig, report: SafeOffReport) -> bool | None:
    """The AOD's port answered like a Cobolt laser: switch that laser off."""
    settings = config.laser.serial_settings().model_copy(update={"url": url})
    try:
        # any configured maximum will do: nothing is set but off; the smallest passes gmlp?
        with CoboltLaser.open(settings, 1e-6, *config.laser.terminators):  # off, read back
            pass
    except (HardwareError, ValueError) as exc:
        report.errors.append(f"the laser on the AOD's port {url}: {exc}")
        return None
    report.errors.append(f"the AOD's port {url} has the laser on it: it was switched off")
    return True


def calibration_files(config: RigConfig) -> dict[str, Any]:
    """The calibration files a run uses, whole (with their dates, rig and versions)."""
    from navctl.controller.calibration_files import read_calibration

    files: dict[str, Any] = {}
    for kind in ("propulsion", "orientation"):
        path = getattr(config, f"{kind}_calibration")
        if path:
            files[kind] = {"path": str(Path(path).resolve())} | read_calibration(Path(path), kind)
    return files


def build_loop(config: RigConfig, rig: Rig, record_root: Path | None = None,
               on_step: Callable[[dict[str, Any]], None] | None = None,
               guard: SignalGuard | None = None, **live: Any) -> ControlLoop:
    """The loop of a run on ``rig``; ``live``: the live view's ``control``, ``publish`` and
    ``pick_target`` (see :class:`ControlLoop`)."""
    strategy = resolve_strategy(config.strategy.name)
    import math

    params = StrategyParams(config.strategy.v_max_um_s, math.radians(config.strategy.alpha0_deg),
                            config.target.diameter_um)
    recorder = None
    if record_root is not None:
        recorder = Recorder(record_root, config.strategy.name, {
            "config": config.model_dump(mode="json"),
            "imaging": config.imaging_settings().model_dump(mode="json"),
            "calibration": config.calibration.model_dump(mode="json"),
            "calibration_files": calibration_files(config),
            "policy": strategy.table.to_mapping() if isinstance(strategy, Policy) else None,
            "pixel_size_um": rig.pixel_size_um, "pixel_size_from": rig.pixel_size_from,
            "period_s": config.loop.period_s,
            "simulated": {"camera": config.simulated_camera, "laser": not config.laser.port,
                          "aod": not config.aod.port},
        }, config.recording.frames, config.recording.roi_size_px)
    return ControlLoop(
        rig.camera, rig.illumination, strategy, params, config.calibration,
        config.imaging_settings(), config.loop, config.target, rig.pixel_size_um,
        config.camera.timeout_s, rig.clock, rig.sleep, recorder=recorder, on_step=on_step,
        guard=guard, clean_up=rig.close, **live)
