"""The simulated rig: Janus particles (one by default, ``[sim] particles``), a camera that
renders them, and the simulated laser and AOD whose light drives them.

The particles follow :mod:`navctl.sim_camera.physics` with their *own* propulsion response
(defaults: threshold 0.28 W/mm², 0.5 µm/s per W/mm²), each driven by the intensity that
reaches it. That is :attr:`SimRig.intensity_of` of the particles' positions, by default
homogeneous: the intensity that actually reaches the sample, the simulated laser's output while
every AOD channel is on, times the optics' transmission, over the field's area, the same for
every particle. In the mixed mode (simulated camera, real serial laser and AOD, for
commissioning) it is the commanded intensity instead, given as a callable. A spot pattern (one
spot per particle) plugs in as another ``intensity_of``.

Several particles (``particles`` > 1) have the hard core of
:func:`~navctl.sim_camera.physics.separate` (no two centres closer than ``diameter_um``) and
are placed by the seed (:func:`~navctl.sim_camera.physics.place`: uniformly in the field one
diameter from its edges, without overlap, each with a uniform random azimuth, in the plane);
the field has no walls, so a particle may leave it as the single one may. Each frame renders
every particle (the renderer takes the list of :meth:`SimRig.views`). The truth, for tests and
for the loop's checks: :meth:`SimRig.particle_truth` (ids, positions, orientations). One
particle is exactly the rig of before: the same draws, the same arithmetic, the same frames
from the same seed.

Time: the rig reads the injected clock (a :class:`~navctl.sim_camera.clock.VirtualClock` by
default, so a run takes no wall-clock time; or ``time.monotonic`` for real time). Before any
device changes state, and at every grab, the physics is advanced to the present with the light
that was on until then, in steps of at most ``max_step_s``; so the intensity is piecewise
constant exactly as commanded. Positions: world µm = pixel coordinates x ``pixel_size_um``
(image axes).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from navctl.hardware.calibration import PropulsionCalibration
from navctl.hardware.errors import CameraError, CameraTimeoutError
from navctl.hardware.protocols import Frame, OpensOnEnter
from navctl.sim_camera.devices import Fault, SimCobolt, SimMPDS, SimSerial
from navctl.sim_camera.physics import DiffusionParams, ParticleState, advance, place, step
from navctl.sim_camera.render import ParticleView, Renderer
from navctl.sim_camera.settings import SimRigSettings

__all__ = ["CameraFault", "IntensityOf", "ParticleTruth", "SimCamera", "SimRig",
           "SimRigSettings"]

IntensityOf = Callable[[NDArray[np.float64]], NDArray[np.float64]]
"""intensity_of(positions_um) -> intensities_w_mm2: the light reaching each particle (W/mm²,
shape (N,)) at positions (N, 2) in world µm (image axes)."""


@dataclass(frozen=True)
class ParticleTruth:
    """Where the rig's particles really are (copies, at the time of the call).

    ``ids[i]`` names particle i for the rig's whole life (0 .. N-1; a particle never vanishes,
    even outside the field); ``r_um`` (N, 2) world µm and ``r_px`` (N, 2) pixels, image axes
    (x = column, y = row down); ``phi_rad``, ``psi_rad`` (N,) the axis angles; ``p`` (N, 2) the
    in-plane orientation (cos phi, sin phi) cos psi, the direction each one swims.
    """

    ids: tuple[int, ...]
    r_um: NDArray[np.float64]
    r_px: NDArray[np.float64]
    phi_rad: NDArray[np.float64]
    psi_rad: NDArray[np.float64]
    p: NDArray[np.float64]


class SimRig:
    """The particle, its devices and its camera, on one clock. See the module docstring."""

    def __init__(
        self,
        settings: SimRigSettings | None = None,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        commanded_intensity: Callable[[], float] | None = None,
        laser_fault: Fault | str = Fault.NONE,
        aod_fault: Fault | str = Fault.NONE,
        intensity_of: IntensityOf | None = None,
    ) -> None:
        self.settings = s = settings or SimRigSettings()
        self.clock, self.sleep = clock, sleep
        # the first two streams are those of the one-particle rig (SeedSequence children are
        # fixed by their index), the third places several particles
        physics_seed, render_seed, place_seed = np.random.SeedSequence(seed).spawn(3)
        self.rng = np.random.default_rng(physics_seed)
        self.truth = PropulsionCalibration(
            threshold_w_mm2=s.threshold_w_mm2, slope_um_s_per_w_mm2=s.slope_um_s_per_w_mm2,
            max_intensity_w_mm2=max(10.0, s.threshold_w_mm2 * 2))
        self.diffusion = DiffusionParams(s.d_t_um2_s, s.d_r_1_s, s.epsilon)
        if s.particles == 1:
            start = s.start_px or (0.25 * s.width_px, 0.5 * s.height_px)
            self.state = ParticleState.create(np.array(start) * s.pixel_size_um,
                                              math.radians(s.start_phi_deg),
                                              math.radians(s.start_psi_deg))
        else:
            r_um, phi = place(np.random.default_rng(place_seed), s.particles, s.field_um,
                              s.diameter_um, s.diameter_um)
            self.state = ParticleState.create(r_um, phi, 0.0)
        self._intensity_of = intensity_of
        self.renderer = Renderer(s.camera_model(), s.appearance(),
                                 np.random.default_rng(render_seed))
        self.laser = SimCobolt(clock, laser_fault, sim_max_power_w=s.laser_max_power_w)
        self.aod = SimMPDS(clock, aod_fault)
        self.laser.on_change = self.aod.on_change = self.sync
        self.commanded_intensity = commanded_intensity
        self.time_s = clock()
        #: how long light above the threshold has reached a particle (any, with several)
        self.light_s = 0.0
        #: held while the physics advances (a Micro-Manager camera renders from its own thread)
        self.lock = threading.RLock()

    # -- the light and the physics -------------------------------------------------------------

    def intensity_w_mm2(self) -> float:
        """The intensity reaching the sample now (W/mm²)."""
        if self.commanded_intensity is not None:
            return float(self.commanded_intensity())
        if not self.aod.all_on:
            return 0.0
        return self.settings.optics.intensity_w_mm2(self.laser.output_w)

    @property
    def intensity_of(self) -> IntensityOf:
        """The light reaching each particle (W/mm², shape (N,)) at positions (N, 2) in µm.

        Default (and after ``rig.intensity_of = None``): :meth:`homogeneous_intensity`.
        Settable: the AOD's spot mode (one spot per particle, a dwell each) plugs its function
        in here, and the rig then calls it at every physics step with the positions at the
        step's start. Bound per call, so the rig holds no reference cycle to itself.
        """
        return self._intensity_of or self.homogeneous_intensity

    @intensity_of.setter
    def intensity_of(self, function: IntensityOf | None) -> None:
        with self.lock:
            self.sync()  # the light of until now acts until now
            self._intensity_of = function

    def homogeneous_intensity(self, r_um: NDArray[np.float64]) -> NDArray[np.float64]:
        """The default :attr:`intensity_of`: :meth:`intensity_w_mm2` for every particle."""
        return np.full(len(r_um), self.intensity_w_mm2())

    def speed_um_s(self) -> float:
        """Particle 0's propulsion speed under the present light (µm/s)."""
        if self._homogeneous:
            return float(self.truth.speed_um_s(self.intensity_w_mm2()))
        return float(self.speeds_um_s()[0])

    def speeds_um_s(self) -> NDArray[np.float64]:
        """Every particle's propulsion speed under the present light (µm/s), shape (N,)."""
        intensity = np.asarray(self.intensity_of(self.state.r_um.copy()), dtype=np.float64)
        if intensity.shape != (len(self.state),):
            raise ValueError(f"intensity_of gave shape {intensity.shape} for "
                             f"{len(self.state)} particles; one intensity (W/mm²) a particle")
        return self.truth.speed_um_s(intensity)

    @property
    def _homogeneous(self) -> bool:
        return self._intensity_of is None

    def sync(self) -> None:
        """Advance the particle to the clock's present with the light on until now."""
        with self.lock:
            self._sync()

    def _sync(self) -> None:
        now = self.clock()
        if self.time_s >= now - 1e-12:
            return
        if len(self.state) > 1 or not self._homogeneous:
            self._sync_many(now)
            return
        speed = self.speed_um_s()
        d = self.diffusion
        (x, y), phi, psi = self.state.r_um[0], self.state.phi_rad[0], self.state.psi_rad[0]
        while self.time_s < now - 1e-12:
            dt = min(self.settings.max_step_s, now - self.time_s)
            # physics.step for one particle, on plain numbers (same draws, same order)
            zx, zy, zphi, zpsi = self.rng.standard_normal(4)
            tilt = math.cos(psi)
            x, y, phi, psi = advance(x, y, phi, psi, math.cos(phi) * tilt, math.sin(phi) * tilt,
                                     speed, zx, zy, zphi, zpsi, dt, d.translational_um2_s,
                                     d.rotational_1_s, d.epsilon)
            if speed > 0:
                self.light_s += dt
            self.time_s += dt
        self.state.r_um[0] = (x, y)
        self.state.phi_rad[0], self.state.psi_rad[0] = phi, psi

    def _sync_many(self, now: float) -> None:
        """The vectorised step (:func:`~navctl.sim_camera.physics.step` with the hard core):
        several particles, or light that depends on where each one is (evaluated at every
        step, with the positions at its start)."""
        core = self.settings.diameter_um
        while self.time_s < now - 1e-12:
            dt = min(self.settings.max_step_s, now - self.time_s)
            speeds = self.speeds_um_s()
            step(self.state, speeds, dt, self.diffusion, self.rng, diameter_um=core)
            if np.any(speeds > 0):
                self.light_s += dt
            self.time_s += dt

    @property
    def position_px(self) -> tuple[float, float]:
        """Particle 0's position in pixels (image axes)."""
        x, y = self.state.r_um[0] / self.settings.pixel_size_um
        return float(x), float(y)

    def view(self) -> ParticleView:
        """Particle 0 as the renderer draws it."""
        return self.views()[0]

    def views(self) -> list[ParticleView]:
        """Every particle as the renderer draws it, in the order of their ids (what a frame
        shows: :meth:`~navctl.sim_camera.render.Renderer.render` takes the list)."""
        r_px = self.state.r_um / self.settings.pixel_size_um
        return [ParticleView(float(x), float(y), float(phi), float(psi), self.settings.diameter_um)
                for (x, y), phi, psi in zip(r_px, self.state.phi_rad, self.state.psi_rad,
                                            strict=True)]

    def particle_truth(self) -> ParticleTruth:
        """Where every particle is now, by id (:class:`ParticleTruth`); advances nothing (call
        :meth:`sync` first for the clock's present)."""
        with self.lock:
            r_um = self.state.r_um.copy()
            return ParticleTruth(tuple(range(len(r_um))), r_um,
                                 r_um / self.settings.pixel_size_um, self.state.phi_rad.copy(),
                                 self.state.psi_rad.copy(), self.state.orientation())

    # -- devices -----------------------------------------------------------------------------

    def laser_port(self, timeout_s: float = 0.5) -> SimSerial:
        """An in-process serial port to the simulated laser, on the rig's clock."""
        return SimSerial(self.laser, self.clock, self.sleep, timeout_s, timeout_s)

    def aod_port(self, timeout_s: float = 0.5) -> SimSerial:
        return SimSerial(self.aod, self.clock, self.sleep, timeout_s, timeout_s)

    def camera(self, timeout_s: float = 1.0) -> SimCamera:
        return SimCamera(self, timeout_s)

    def close(self) -> None:
        """Break the rig <-> device callbacks, so the rig (and its frame buffers) is freed as
        soon as it is dropped, not at some later garbage collection."""
        self.laser.on_change = self.aod.on_change = None
        self.commanded_intensity = None
        self._intensity_of = None


class CameraFault(StrEnum):
    """Faults the simulated camera can be given (:meth:`SimCamera.set_fault`)."""

    NONE = "none"
    TIMEOUT = "timeout"  # no frame: every grab waits its timeout and fails
    BLANK = "blank"  # frames of background only
    SATURATED = "saturated"  # over-exposed: the background clips at the sensor's maximum
    LATE = "late"  # frames arrive a few periods after they were taken
    OUT_OF_ORDER = "out_of_order"  # every other frame is an older one
    SECOND_PARTICLE = "second_particle"  # another particle drifts in towards this one
    LEAVE = "leave"  # the particle is carried out of the field


class SimCamera(OpensOnEnter):
    """Renders the rig's particle at every grab (a frame is taken when asked for), with the
    camera faults of :class:`CameraFault` on request."""

    def __init__(self, rig: SimRig, timeout_s: float = 1.0) -> None:
        self.rig = rig
        self.timeout_s = timeout_s
        self._index = -1
        self._open = False
        self.fault = CameraFault.NONE
        self._held: Frame | None = None
        self._intruder: list[float] | None = None

    def set_fault(self, fault: CameraFault | str) -> None:
        """Inject (or, with ``none``, clear) a camera fault from the next grab on."""
        self.fault = CameraFault(fault)
        if self.fault is CameraFault.LEAVE:  # carried off beyond the left edge
            self.rig.state.r_um[0, 0] = -10.0 * self.rig.settings.diameter_um
        if self.fault is CameraFault.SECOND_PARTICLE:
            x, y = self.rig.position_px
            self._intruder = [x + 40.0, y + 40.0]

    @property
    def dropped_frames(self) -> int:
        return 0

    def open(self) -> None:
        self._open = True

    def grab(self, timeout_s: float | None = None) -> Frame:
        if not self._open:
            raise CameraError("the simulated camera is not open")
        wait = self.timeout_s if timeout_s is None else timeout_s
        if self.fault is CameraFault.TIMEOUT:
            self.rig.sleep(wait)
            raise CameraTimeoutError(f"simulated camera: no new frame within {wait} s")
        self.rig.sync()
        self._index += 1
        views = self.rig.views()
        if self.fault is CameraFault.BLANK:
            views = []
        if self.fault is CameraFault.SECOND_PARTICLE and self._intruder is not None:
            x, y = self.rig.position_px  # drifts in 1 px a frame, to 18 px from the first one
            gap = math.hypot(self._intruder[0] - x, self._intruder[1] - y)
            keep = max(gap - 1.0, 18.0) / gap
            self._intruder = [x + (self._intruder[0] - x) * keep,
                              y + (self._intruder[1] - y) * keep]
            views.append(ParticleView(self._intruder[0], self._intruder[1], phi_rad=2.0))
        image = self.rig.renderer.render(views)
        if self.fault is CameraFault.SATURATED:
            top = self.rig.renderer.camera.max_value
            image = np.clip(image.astype(np.int32) * 2, 0, top).astype(image.dtype)
        frame = Frame(image, self._index, self.rig.clock())
        if self.fault is CameraFault.LATE:
            return Frame(image, self._index, self.rig.clock() - 3.0)
        if self.fault is CameraFault.OUT_OF_ORDER:
            held, self._held = self._held, frame
            if held is not None and self._index % 2 == 0:
                return held  # an older frame, arriving after a newer one
        return frame

    def close(self) -> None:
        self._open = False
