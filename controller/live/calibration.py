"""The propulsion calibration at the rig, a live procedure beside the loop: each intensity
level held for a dwell, the particle tracked every period, the speed measured from the
displacement along p; between levels the particle is steered back to the middle of the field.

It ticks on the loop's own schedule and frame feed (:mod:`navctl.controller.live.ticks`: the
deadline schedule, overruns skipped, stale and late frames refused), on a rig that it borrows
(``with open_rig(...)``: the rig switches the light off at the end, whatever happens).

Speed at a level: per step, the displacement projected on the measured direction p̂ is
sqrt(2) v dt |p| plus diffusion, which has zero mean along any direction, so regressing the
projections on |p| (in units of the in-plane |p|) through the origin gives v without a
diffusion bias (the paper's speed-versus-|p| relation, its Fig. 2d). A mean-squared-displacement
fit, MSD(tau) = 4 D_T tau + v^2 tau^2 over short lags, is reported beside it as a cross-check
that does not use the orientation at all. The fit of v = k (I - I_th) to the levels is
:mod:`navctl.controller.offline.calibrate`'s.

The AOD's frequency -> image position map (``navctl calibrate aod``, :func:`measure_aod_grid`):
the beam spot imaged at a grid of frequencies, at a low laser power, on the same borrowed rig.
At each point the beam is put there while blanked, a dark frame is taken, RF is switched on and
a lit frame is taken; the spot is the bright blob of lit - dark (:func:`bright_spot_px`), so
that the particle and the background cancel. The affine fit is
:mod:`navctl.controller.offline.calibrate`'s.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navctl.controller.live.events import Hub, RunInfo
from navctl.controller.live.steps import ParticleStep, Step
from navctl.controller.live.ticks import FreshFrames, Schedule
from navctl.hardware.aod import FREQUENCY_RANGE_MHZ, MPDSDeflector
from navctl.hardware.errors import CameraTimeoutError
from navctl.hardware.illumination import Illumination
from navctl.hardware.protocols import Camera, Frame
from navctl.imaging import Detection, Tracker
from navctl.strategies.laws import onoff_law

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]
Wait = Callable[[float, Callable[[], None] | None], None]
#: ``publish(frame, detection, intensity, note)``: each tick, to whoever records or shows it
Publish = Callable[[Frame | None, Detection | None, float, str], None]
#: what the procedure is called in a recording's run.json (replay then redoes no decision)
PROCEDURE = "calibrate propulsion"


class StepPublisher:
    """Hands the procedure's ticks to a hub as steps, so that a calibration is recorded,
    shown in the live view and replayed as a run is: one tick count across every level, the
    level in progress in each step's note and in the run's notes."""

    def __init__(self, hub: Hub, illumination: Illumination, pixel_size_um: float,
                 clock: Callable[[], float], in_plane_p_px: float,
                 devices: Sequence[dict[str, object]] = ()) -> None:
        self.hub, self.illumination, self.clock = hub, illumination, clock
        self.pixel_size_um, self.in_plane_p_px = pixel_size_um, in_plane_p_px
        self.devices = tuple(devices)
        self.tick = 0
        self.t0 = clock()
        self.info: RunInfo | None = None
        self.level = ""

    def __call__(self, frame: Frame | None, d: Detection | None, intensity: float,
                 note: str) -> None:
        seen = d is not None and d.found
        if seen and frame is not None and self.info is None:  # the run's start: where it is
            assert d is not None
            rows, cols = frame.image.shape[:2]
            field = ((cols - 1) * self.pixel_size_um, (rows - 1) * self.pixel_size_um)
            self.info = RunInfo(strategy=PROCEDURE, pixel_size_um=self.pixel_size_um,
                                r0_um=(d.x_px * self.pixel_size_um, d.y_px * self.pixel_size_um),
                                waypoints_um=((field[0] / 2, field[1] / 2),),
                                field_um=field, frame_shape=(rows, cols),
                                devices=self.devices)
        level = note.split(" (")[0]
        if self.info is not None and level != self.level:
            self.level = level
            self.info = replace(self.info, notes={"level": level})
            self.hub.state("running", self.info)
        particle = ParticleStep(status=d.status.value if d is not None else "no_frame",
                                note=note)
        if seen:
            assert d is not None
            particle = ParticleStep(
                status="found", x_px=d.x_px, y_px=d.y_px, px_px=d.px_px, py_px=d.py_px,
                note=note, x_um=d.x_px * self.pixel_size_um, y_um=d.y_px * self.pixel_size_um,
                p_x=d.px_px / self.in_plane_p_px, p_y=d.py_px / self.in_plane_p_px)
        now = self.clock()
        self.hub.step(Step(tick=self.tick, t_s=now - self.t0, particles=(particle,),
                           intensity_w_mm2=intensity, times={"t_grab": now},
                           frame_index=frame.index if frame is not None else None,
                           light=self.illumination.light()),
                      frame.image if frame is not None else None)
        self.tick += 1


@dataclass(frozen=True)
class Track:
    """Detected positions r (µm) and orientations p (in-plane units) at successive periods;
    NaN where the particle was not found."""

    r_um: FloatArray
    p: FloatArray
    dt_s: float


def speed_along_p(track: Track) -> tuple[float, float, int]:
    """(v, standard error, steps used): the regression of the displacement along p̂ on |p|."""
    r, p = track.r_um, track.p
    ok = np.isfinite(r[:-1, 0]) & np.isfinite(r[1:, 0]) & np.isfinite(p[:-1, 0])
    step = (r[1:] - r[:-1])[ok]
    length = np.hypot(p[:-1, 0], p[:-1, 1])[ok]
    usable = length > 1e-9
    step, length, direction = step[usable], np.minimum(length[usable], 1.0), p[:-1][ok][usable]
    if len(length) < 3:
        return math.nan, math.nan, len(length)
    projection = np.sum(step * direction / np.hypot(direction[:, 0], direction[:, 1])[:, None],
                        axis=1)
    scale = math.sqrt(2.0) * track.dt_s
    slope = float(np.sum(projection * length) / np.sum(length**2))
    residual = projection - slope * length
    se = float(np.sqrt(np.sum(residual**2) / (len(length) - 1) / np.sum(length**2)))
    return slope / scale, se / scale, len(length)


def msd_fit(track: Track, max_lag: int = 20) -> tuple[float, float]:
    """(v, D_T) from MSD(tau) = 4 D_T tau + v^2 tau^2 over lags 1..max_lag (found frames)."""
    r = track.r_um
    lags = np.arange(1, max_lag + 1)
    msd, used = [], []
    for lag in lags:
        d = r[lag:] - r[:-lag]
        d = d[np.isfinite(d[:, 0])]
        if len(d) > 10:
            msd.append(float(np.mean(np.sum(d * d, axis=1))))
            used.append(lag)
    if len(used) < 3:
        return math.nan, math.nan
    tau = np.asarray(used) * track.dt_s
    (four_d, v2), *_ = np.linalg.lstsq(np.vstack([4 * tau, tau**2]).T, np.asarray(msd),
                                       rcond=None)
    return math.sqrt(max(float(v2), 0.0)), float(four_d)


@dataclass
class Level:
    """One intensity level: the speed measured there, and how the measurement went.

    ``frames`` were taken (fewer than ``planned_frames`` when the level was cut short because
    the particle neared the field's edge), ``found`` of them with the particle; a level is
    ``usable`` when the particle was found in at least half of the frames taken and they give
    at least ``MIN_STEPS`` steps. ``return_s``: how long the particle was steered back to the
    middle of the field before the level."""

    intensity_w_mm2: float
    speed_um_s: float
    speed_se_um_s: float
    steps: int
    frames: int
    found: int
    msd_speed_um_s: float
    msd_d_t_um2_s: float
    planned_frames: int = 0
    cut_short: bool = False
    return_s: float = 0.0

    @property
    def usable(self) -> bool:
        return self.found >= 0.5 * max(self.frames, 1) and self.steps >= MIN_STEPS

    def note(self) -> str:
        """What went wrong at this level, or ''."""
        notes = []
        if self.found < 0.5 * max(self.frames, 1):
            notes.append(f"particle lost: found in {self.found} of {self.frames} frames")
        elif self.steps < MIN_STEPS:
            notes.append(f"only {self.steps} usable steps (at least {MIN_STEPS})")
        if self.cut_short:
            notes.append(f"cut short at the field's edge after {self.frames} of "
                         f"{self.planned_frames} frames")
        return "; ".join(notes)


#: Fewest steps (particle found in two successive frames) for a level's speed to count.
MIN_STEPS = 60


@dataclass(frozen=True)
class Field:
    """The camera's field (px) and the rules that keep the particle inside it: a level is cut
    short when the particle comes within ``edge_px`` of an edge, and before each level the
    particle is steered back to within ``home_px`` of the middle when it is farther than
    ``leave_px`` from it."""

    width_px: int
    height_px: int

    @property
    def centre_px(self) -> tuple[float, float]:
        return (self.width_px - 1) / 2, (self.height_px - 1) / 2

    @property
    def edge_px(self) -> float:
        return 0.08 * min(self.width_px, self.height_px)

    @property
    def home_px(self) -> float:
        return 0.08 * min(self.width_px, self.height_px)

    @property
    def leave_px(self) -> float:
        return 0.2 * min(self.width_px, self.height_px)

    def near_edge(self, x_px: float, y_px: float) -> bool:
        return min(x_px, y_px, self.width_px - 1 - x_px, self.height_px - 1 - y_px) < self.edge_px

    def from_centre(self, x_px: float, y_px: float) -> float:
        cx, cy = self.centre_px
        return math.hypot(x_px - cx, y_px - cy)


def measure_levels(
    camera: Camera, illumination: Illumination, tracker: Tracker,
    intensities: Sequence[float], dwell_s: float, period_s: float, pixel_size_um: float,
    in_plane_p_px: float, clock: Callable[[], float], wait: Wait,
    settle_s: float = 5.0, progress: Callable[[int, int], None] | None = None,
    return_timeout_s: float = 3600.0, timeout_s: float = 1.0,
    publish: Publish | None = None, poll: Callable[[], None] | None = None,
) -> list[Level]:
    """Hold each intensity for ``settle_s`` + ``dwell_s`` and estimate the speed there, as a
    careful experimenter would: the particle is steered back to the middle of the field
    between levels (OnOff at the highest level's intensity), and a level is cut short when it
    nears the edge, so that no level loses its frames to a particle that left the field.
    ``wait(s, poll)`` is the rig's (it polls for signals); ``timeout_s`` the camera's;
    ``publish`` gets every tick (the recording, the view); ``poll`` may raise to stop (the
    view's Stop)."""
    levels = []
    field: Field | None = None
    frames = FreshFrames(camera, clock, period_s, timeout_s)
    steer_intensity = max(intensities)
    for n, intensity in enumerate(intensities):
        planned = round((settle_s + dwell_s) / period_s) + 1
        skip = round(settle_s / period_s)
        returned = 0.0
        label = f"level {n + 1} of {len(intensities)}: {intensity:g} W/mm²"
        if field is not None:
            returned = steer_home(frames, illumination, tracker, field, steer_intensity,
                                  period_s, in_plane_p_px, clock, wait, return_timeout_s,
                                  publish, poll, f"back to the middle before {label}")
        illumination.set_intensity_w_mm2(intensity)
        r = np.full((planned, 2), np.nan)
        p = np.full((planned, 2), np.nan)
        found = taken = 0
        cut_short = False
        for k, _ in Schedule(clock, wait, period_s, poll).ticks():
            if k >= planned:
                break
            taken = k + 1
            frame = frames.grab()
            if frame is None:
                if publish is not None:
                    publish(None, None, illumination.intensity_w_mm2, label)
                continue
            if field is None:
                field = Field(frame.image.shape[1], frame.image.shape[0])
            d = tracker.update(frame.image)
            illumination.check()
            if publish is not None:
                publish(frame, d, illumination.intensity_w_mm2,
                        label + (" (settling)" if k < skip else ""))
            if d.found:
                found += k >= skip
                r[k] = (d.x_px * pixel_size_um, d.y_px * pixel_size_um)
                p[k] = (d.px_px / in_plane_p_px, d.py_px / in_plane_p_px)
                if k > skip and field.near_edge(d.x_px, d.y_px):
                    cut_short = True
                    break
        track = Track(r[skip:taken], p[skip:taken], period_s)
        v, se, steps = speed_along_p(track)
        v_msd, d_t = msd_fit(track)
        levels.append(Level(float(intensity), v, se, steps, max(taken - skip, 0), found, v_msd,
                            d_t, planned - skip, cut_short, returned))
        if progress is not None:
            progress(n + 1, len(intensities))
    return levels


def steer_home(frames: FreshFrames, illumination: Illumination, tracker: Tracker, field: Field,
               intensity: float, period_s: float, in_plane_p_px: float,
               clock: Callable[[], float], wait: Wait, timeout_s: float,
               publish: Publish | None = None, poll: Callable[[], None] | None = None,
               note: str = "back to the middle") -> float:
    """Steer the particle back to the middle of the field with the OnOff law (63°) when it is
    far from it; returns the time it took (0 when it was close enough). Blanked when done,
    when the particle is not seen, and when the time is up."""
    start = clock()
    ticks = 0
    for k, _ in Schedule(clock, wait, period_s, poll).ticks():
        if clock() - start >= timeout_s:
            break
        ticks = k + 1
        frame = frames.grab()
        d = tracker.update(frame.image) if frame is not None else None
        illumination.check()
        if publish is not None:
            publish(frame, d, illumination.intensity_w_mm2, note)
        if d is None or not d.found:
            illumination.set_intensity_w_mm2(0.0)
            continue
        distance = field.from_centre(d.x_px, d.y_px)
        if (k == 0 and distance <= field.leave_px) or distance <= field.home_px:
            break
        cx, cy = field.centre_px
        on = onoff_law(d.x_px, d.y_px, d.px_px / in_plane_p_px, d.py_px / in_plane_p_px,
                       d.x_px, d.y_px, cx, cy, 1.0, math.radians(63.0), 0.0) > 0
        illumination.set_intensity_w_mm2(intensity if on else 0.0)
    illumination.set_intensity_w_mm2(0.0)
    return clock() - start if ticks > 1 else 0.0


# -- the AOD map: the beam spot at a grid of frequencies ---------------------------------------

#: The least signal-to-noise ratio of a spot (its smoothed peak over the robust noise of the
#: smoothed difference image) for it to count as found.
MIN_SPOT_SNR = 8.0


@dataclass(frozen=True)
class GridPoint:
    """One point of the AOD grid: the frequencies (channel 1 x, channel 2 y; MHz), where the
    spot was found (image px; NaN when it was not) and its signal-to-noise ratio."""

    f_x_mhz: float
    f_y_mhz: float
    x_px: float
    y_px: float
    snr: float

    @property
    def found(self) -> bool:
        return math.isfinite(self.x_px)


def bright_spot_px(diff: NDArray[Any], sigma_px: float = 1.5, min_snr: float = MIN_SPOT_SNR,
                   exclude: NDArray[np.bool_] | None = None
                   ) -> tuple[float, float, float] | None:
    """The centroid (x_px, y_px) and signal-to-noise ratio of the brightest blob of a
    difference image (lit - dark), or None when nothing stands out of the noise by
    ``min_snr``. The image is smoothed with a Gaussian of ``sigma_px``; the noise is the
    smoothed image's median absolute deviation (x 1.4826). Pixels of ``exclude`` (the
    particles, see :func:`objects_mask`) are never the spot. A blob with a dark lobe beside it
    as deep as half its peak is an object that moved between the frames (a particle's edge),
    not the beam: it is passed over for the next brightest (three at most). The centroid
    weighs the smoothed values above half the peak within 4 sigma + 4 px of the peak
    (symmetric, so a round spot's centre is unbiased)."""
    import cv2

    blurred = cv2.GaussianBlur(np.asarray(diff, dtype=np.float32), (0, 0), sigma_px)
    smooth: NDArray[np.float32] = np.asarray(blurred, dtype=np.float32)
    smooth = smooth - np.float32(np.median(smooth))
    noise = 1.4826 * float(np.median(np.abs(smooth)))
    if exclude is not None:
        smooth[exclude] = 0.0
    reach = math.ceil(4 * sigma_px) + 4
    for _ in range(3):
        row, col = (int(v) for v in np.unravel_index(int(np.argmax(smooth)), smooth.shape))
        peak = float(smooth[row, col])
        snr = peak / noise if noise > 0 else (math.inf if peak > 0 else 0.0)
        if not snr >= min_snr:
            return None
        r0, c0 = max(row - reach, 0), max(col - reach, 0)
        window = smooth[r0:row + reach + 1, c0:col + reach + 1]
        if float(window.min()) < -0.5 * peak:  # moved, not lit: look elsewhere
            window[...] = 0.0
            continue
        weight = np.clip(window - 0.5 * peak, 0.0, None)
        yy, xx = np.mgrid[r0:r0 + window.shape[0], c0:c0 + window.shape[1]]
        total = float(weight.sum())
        return float((weight * xx).sum() / total), float((weight * yy).sum() / total), snr
    return None


def objects_mask(dark: NDArray[Any], margin_px: int = 6,
                 relative: float = 0.8) -> NDArray[np.bool_]:
    """Where the sample has something of its own (bright field: darker than ``relative`` x
    the median background), grown by ``margin_px``: a particle that moves or turns between two
    frames changes the pixels there as much as the beam does."""
    import cv2

    image = np.asarray(dark, dtype=np.float32)
    dark_px = (image < relative * float(np.median(image))).astype(np.uint8)
    size = 2 * margin_px + 1
    grown = cv2.dilate(dark_px, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
    return np.asarray(grown > 0)


def aod_grid(f_x_mhz: tuple[float, float], f_y_mhz: tuple[float, float],
             points: int) -> list[tuple[float, float]]:
    """A ``points`` x ``points`` grid over the ranges (MHz), row by row (y outer)."""
    xs = np.linspace(f_x_mhz[0], f_x_mhz[1], points)
    ys = np.linspace(f_y_mhz[0], f_y_mhz[1], points)
    return [(round(float(x), 3), round(float(y), 3)) for y in ys for x in xs]


def measure_aod_grid(
    camera: Camera, illumination: Illumination, deflector: MPDSDeflector,
    grid: Sequence[tuple[float, float]], intensity_w_mm2: float,
    clock: Callable[[], float], wait: Wait, settle_s: float = 0.2, timeout_s: float = 1.0,
    x_channel: int = 1, y_channel: int = 2,
    limits_mhz: tuple[float, float] = FREQUENCY_RANGE_MHZ,
    progress: Callable[[int, int], None] | None = None,
) -> list[GridPoint]:
    """Image the beam spot at each grid point (see the module docstring): arms the
    illumination, and at each point, blanked, moves the beam there (confirmed from the
    status), takes a dark frame ``settle_s`` later, switches RF on at ``intensity_w_mm2``
    (the laser at its power for that intensity, as the scanned field's optics have it),
    takes the lit frame ``settle_s`` later and confirms both devices (one check). The spot
    is found in the smaller of lit - the dark frame before it and lit - the one after it (the
    next point's, or one more at the end), away from the particles (:func:`objects_mask`):
    the beam is in both, while what moved in the sample between the frames (a particle
    diffusing, turning) changes only its own pixels. A spot on a particle is therefore not
    found (that point is left out). The beam ends
    blanked at the frequencies it started at. ``wait`` is the rig's (it polls for signals);
    frames are only taken after the change they must show (``timeout_s`` the camera's)."""
    illumination.arm()
    start = deflector.status()
    points = []
    darks: list[Frame | None] = []
    lits: list[Frame | None] = []
    for n, (f_x, f_y) in enumerate(grid):
        illumination.set_intensity_w_mm2(0.0)
        deflector.set_frequencies_mhz({x_channel: f_x, y_channel: f_y}, limits_mhz)
        darks.append(_frame_after(camera, clock, wait, settle_s, timeout_s))
        illumination.set_intensity_w_mm2(intensity_w_mm2)
        lits.append(_frame_after(camera, clock, wait, settle_s, timeout_s))
        illumination.check()
        if progress is not None:
            progress(n + 1, len(grid))
    illumination.set_intensity_w_mm2(0.0)
    darks.append(_frame_after(camera, clock, wait, settle_s, timeout_s))
    deflector.set_frequencies_mhz({c: start[c].frequency_mhz for c in (x_channel, y_channel)},
                                  (0.0, math.inf))
    for k, (f_x, f_y) in enumerate(grid):
        before, lit, after = darks[k], lits[k], darks[k + 1]
        spot = None
        if lit is not None and (before is not None or after is not None):
            image = lit.image.astype(np.float32)
            used = [d.image for d in (before, after) if d is not None]
            diffs = [image - d.astype(np.float32) for d in used]
            spot = bright_spot_px(np.minimum.reduce(diffs),
                                  exclude=np.logical_or.reduce([objects_mask(d) for d in used]))
        points.append(GridPoint(f_x, f_y, *(spot if spot is not None else
                                            (math.nan, math.nan, 0.0))))
    return points


def _frame_after(camera: Camera, clock: Callable[[], float], wait: Wait, settle_s: float,
                 timeout_s: float, tries: int = 5) -> Frame | None:
    """The first frame taken at least ``settle_s`` after now, or None (logged)."""
    after = clock() + settle_s
    wait(settle_s, None)
    for _ in range(tries):
        try:
            frame = camera.grab(timeout_s)
        except CameraTimeoutError as exc:
            log.warning("camera: %s", exc)
            return None
        if frame.timestamp_s >= after:
            return frame
    log.warning("camera: no frame taken after the beam moved (%d tries)", tries)
    return None
