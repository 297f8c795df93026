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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.config import RigConfig
from controller.loop import ControlLoop, SignalGuard
from controller.recording import Recorder
from hardware.aod import MPDSDeflector
from hardware.cameras import FileCamera, OpenCVCamera
from hardware.errors import ConfigError
from hardware.illumination import Illumination
from hardware.laser import CoboltLaser
from hardware.protocols import Camera
from sim_camera.clock import VirtualClock
from sim_camera.devices import SimCobolt, SimMPDS, SimSerial
from sim_camera.rig import SimRig
from strategies import StrategyParams, get_strategy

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

    def close(self) -> None:
        for close in self.closers:
            try:
                close()
            except Exception as exc:
                log.warning("closing a device failed: %s", exc, exc_info=True)
        if self.sim is not None:
            self.sim.close()


def _camera(config: RigConfig, sim: SimRig | None, clock: Callable[[], float],
            sleep: Callable[[float], None]) -> Camera:
    source = config.camera.source
    if source == "sim":
        assert sim is not None
        return sim.camera(config.camera.timeout_s)
    if source.startswith("opencv:"):
        try:
            index = int(source.removeprefix("opencv:"))
        except ValueError:
            raise ConfigError(f"camera {source!r}: expected opencv:N with N a device "
                              "number, e.g. opencv:0") from None
        return OpenCVCamera(index, clock, config.camera.timeout_s)
    path = Path(source)
    if not path.exists():
        raise ConfigError(f"camera {source!r}: not sim, opencv:N or an existing recording")
    return FileCamera(path, config.loop.period_s, clock, sleep, config.camera.timeout_s)


def build_rig(config: RigConfig) -> Rig:
    """Open every device of ``config`` (off, confirmed); close them again if one fails."""
    virtual = not (config.real_hardware or config.realtime)
    clock: Callable[[], float]
    sleep: Callable[[float], None]
    if virtual:
        vc = VirtualClock(start_s=1000.0)
        clock, sleep = vc, vc.sleep
    else:
        clock, sleep = time.monotonic, time.sleep
    sim = (SimRig(config.sim_settings(), seed=config.seed, clock=clock, sleep=sleep)
           if config.simulated_camera else None)
    closers: list[Callable[[], None]] = []
    try:
        lc, ac = config.laser, config.aod
        if lc.port:
            laser = CoboltLaser.open(lc.serial_settings(), lc.max_power_w, *lc.terminators)
        else:
            device = sim.laser if sim is not None else SimCobolt(clock)
            laser = CoboltLaser(SimSerial(device, clock, sleep, lc.timeout_s, lc.write_timeout_s),
                                lc.max_power_w, lc.retries)
        closers.append(laser.close)
        if ac.port:
            aod = MPDSDeflector.open(ac.serial_settings(), ac.channels, ac.rf_power_dbm,
                                     *ac.terminators)
        else:
            aod_device = sim.aod if sim is not None else SimMPDS(clock)
            aod = MPDSDeflector(SimSerial(aod_device, clock, sleep, ac.timeout_s,
                                          ac.write_timeout_s), ac.channels, ac.retries,
                                ac.rf_power_dbm)
        closers.insert(0, aod.close)  # AOD off before the laser
        illumination = Illumination(laser, aod, config.optics,
                                    config.calibration.max_intensity_w_mm2,
                                    before_change=sim.sync if sim is not None else None)
        if sim is not None and (lc.port or ac.port):  # mixed mode: follow the commanded light
            sim.commanded_intensity = lambda: illumination.intensity_w_mm2
        camera = _camera(config, sim, clock, sleep)
    except BaseException:
        for close in closers:
            with contextlib.suppress(Exception):
                close()
        raise
    return Rig(camera, laser, aod, illumination, clock, sleep, sim, closers)


def calibration_files(config: RigConfig) -> dict[str, Any]:
    """The calibration files a run uses, whole (with their dates, rig and versions)."""
    from controller.calibration_files import read_calibration

    files: dict[str, Any] = {}
    for kind in ("propulsion", "orientation"):
        path = getattr(config, f"{kind}_calibration")
        if path:
            files[kind] = {"path": str(Path(path).resolve())} | read_calibration(Path(path), kind)
    return files


def build_loop(config: RigConfig, rig: Rig, record_root: Path | None = None,
               on_step: Callable[[dict[str, Any]], None] | None = None,
               guard: SignalGuard | None = None) -> ControlLoop:
    strategy = get_strategy(config.strategy.name)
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
            "pixel_size_um": config.camera.pixel_size_um,
            "period_s": config.loop.period_s,
            "simulated": {"camera": config.simulated_camera, "laser": not config.laser.port,
                          "aod": not config.aod.port},
        }, config.recording.frames, config.recording.roi_size_px)
    return ControlLoop(
        rig.camera, rig.illumination, strategy, params, config.calibration,
        config.imaging_settings(), config.loop, config.target, config.camera.pixel_size_um,
        config.camera.timeout_s, rig.clock, rig.sleep, recorder=recorder, on_step=on_step,
        guard=guard, clean_up=rig.close)
