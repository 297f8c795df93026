"""Calibration workflows: propulsion v(I) and orientation |p| (the paper's Figs. 1b, 2c, 2d).

Propulsion: the intensity steps through a list of levels; at each level, after it settles, the
particle is tracked every period for ``dwell_s``. Its speed at the level is estimated from the
displacement along p: per step, the displacement projected on the measured direction p̂ is
sqrt(2) v dt |p| plus diffusion, which has zero mean along any direction, so regressing the
projections on |p| (in units of the in-plane |p|) through the origin gives v without a
diffusion bias (the paper's speed-versus-|p| relation, its Fig. 2d). A mean-squared-displacement
fit, MSD(tau) = 4 D_T tau + v^2 tau^2 over short lags, is reported beside it as a cross-check
that does not use the orientation at all, with the translational diffusion D_T it implies.
Then v = k (I - I_th) above the threshold, 0 below, is fitted by weighted least squares (exact
in k for each I_th, the hinge I_th refined on a grid); uncertainties come from the fit's
Jacobian and the scatter of the residuals.

Orientation: from a run directory (or a recording): the in-plane |p| in px (a high quantile of
|p|, as in :func:`imaging.in_plane_p_len_px`), the mean speed along p in bins of |p| with its
linear fit (Fig. 2d), and the distribution of the angle between p and the displacement, active
(light on) versus passive (Fig. 2c).

Calibration files are JSON, versioned: ``format``, ``kind``, ``created_utc``, ``rig``,
``navctl_version``, the values and what they were measured from. ``navctl run`` reads them with
``propulsion_calibration = "FILE"`` / ``orientation_calibration = "FILE"`` in rig.toml and
records them in the run's run.json.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navctl.controller.calibration_files import FORMAT
from navctl.controller.inputs import read_json_object
from navctl.controller.live.recording import read_steps, versions
from navctl.controller.output import json_safe, write_result
from navctl.hardware.calibration import PropulsionCalibration
from navctl.hardware.errors import CameraTimeoutError, InputFileError, NavctlError
from navctl.hardware.illumination import Illumination
from navctl.hardware.protocols import Camera
from navctl.imaging import Tracker, in_plane_p_len_px
from navctl.strategies.laws import onoff_law

FloatArray = NDArray[np.float64]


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
#: Fewest usable levels for a fit (the threshold and the slope need at least two above the
#: threshold and one to anchor the hinge).
MIN_LEVELS = 3


class CalibrationError(NavctlError):
    """The measurement cannot give a calibration (exit 1); the message says why."""


@dataclass
class PropulsionFit:
    threshold_w_mm2: float
    slope_um_s_per_w_mm2: float
    threshold_se_w_mm2: float
    slope_se_um_s_per_w_mm2: float
    max_intensity_w_mm2: float
    levels: list[Level] = field(default_factory=list)

    def calibration(self) -> PropulsionCalibration:
        return PropulsionCalibration(threshold_w_mm2=self.threshold_w_mm2,
                                     slope_um_s_per_w_mm2=self.slope_um_s_per_w_mm2,
                                     max_intensity_w_mm2=self.max_intensity_w_mm2)


def fit_hinge(intensity: Sequence[float], speed: Sequence[float],
              se: Sequence[float]) -> tuple[float, float, float, float]:
    """(I_th, k, se(I_th), se(k)) of v = k max(I - I_th, 0), weighted by 1/se^2."""
    x, y = np.asarray(intensity, float), np.asarray(speed, float)
    w = 1.0 / np.maximum(np.asarray(se, float), 1e-6) ** 2
    keep = np.isfinite(x) & np.isfinite(y) & np.isfinite(w)
    x, y, w = x[keep], y[keep], w[keep]
    if np.sum(y > 0.2 * np.max(y, initial=0.0)) < 2:
        raise ValueError("fewer than two levels above the threshold: cannot fit a slope; "
                         "use higher intensities")

    def best_k(threshold: float) -> tuple[float, float]:
        h = np.maximum(x - threshold, 0.0)
        denom = float(np.sum(w * h * h))
        k = float(np.sum(w * h * y) / denom) if denom > 0 else 0.0
        return k, float(np.sum(w * (y - k * h) ** 2))

    grid = np.linspace(float(x.min()) - 0.5 * np.ptp(x), float(x.max()), 2001)
    for _ in range(3):  # refine around the best point of the grid
        costs = [best_k(t)[1] for t in grid]
        i = int(np.argmin(costs))
        lo, hi = grid[max(i - 2, 0)], grid[min(i + 2, len(grid) - 1)]
        grid = np.linspace(lo, hi, 401)
    threshold = float(grid[int(np.argmin([best_k(t)[1] for t in grid]))])
    k, cost = best_k(threshold)
    on = x > threshold
    jac = np.column_stack([-k * on, np.maximum(x - threshold, 0.0)])  # d v / d (I_th, k)
    dof = max(len(x) - 2, 1)
    cov = np.linalg.pinv(jac.T @ (w[:, None] * jac)) * max(cost / dof, 1.0)
    return threshold, k, float(math.sqrt(cov[0, 0])), float(math.sqrt(cov[1, 1]))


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
    in_plane_p_px: float, clock: Callable[[], float], sleep: Callable[[float], None],
    settle_s: float = 5.0, progress: Callable[[int, int], None] | None = None,
    return_timeout_s: float = 3600.0,
) -> list[Level]:
    """Hold each intensity for ``settle_s`` + ``dwell_s`` and estimate the speed there, as a
    careful experimenter would: the particle is steered back to the middle of the field
    between levels (OnOff at the highest level's intensity), and a level is cut short when it
    nears the edge, so that no level loses its frames to a particle that left the field."""
    levels = []
    field: Field | None = None
    steer_intensity = max(intensities)
    for n, intensity in enumerate(intensities):
        frames = round((settle_s + dwell_s) / period_s) + 1
        skip = round(settle_s / period_s)
        returned = 0.0
        if field is not None:
            returned = steer_home(camera, illumination, tracker, field, steer_intensity,
                                  period_s, in_plane_p_px, clock, sleep, return_timeout_s)
        illumination.set_intensity_w_mm2(intensity)
        r = np.full((frames, 2), np.nan)
        p = np.full((frames, 2), np.nan)
        found = taken = 0
        cut_short = False
        start = clock()
        for k in range(frames):
            deadline = start + k * period_s
            if clock() < deadline:
                sleep(deadline - clock())
            taken = k + 1
            try:
                frame = camera.grab()
            except CameraTimeoutError:
                continue
            if field is None:
                field = Field(frame.image.shape[1], frame.image.shape[0])
            d = tracker.update(frame.image)
            illumination.check()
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
                            d_t, frames - skip, cut_short, returned))
        if progress is not None:
            progress(n + 1, len(intensities))
    return levels


def steer_home(camera: Camera, illumination: Illumination, tracker: Tracker, field: Field,
               intensity: float, period_s: float, in_plane_p_px: float,
               clock: Callable[[], float], sleep: Callable[[float], None],
               timeout_s: float) -> float:
    """Steer the particle back to the middle of the field with the OnOff law (63°) when it is
    far from it; returns the time it took (0 when it was close enough). Blanked when done,
    when the particle is not seen, and when the time is up."""
    start = clock()
    k = 0
    while clock() - start < timeout_s:
        deadline = start + k * period_s
        if clock() < deadline:
            sleep(deadline - clock())
        k += 1
        try:
            frame = camera.grab()
        except CameraTimeoutError:
            illumination.set_intensity_w_mm2(0.0)
            continue
        d = tracker.update(frame.image)
        illumination.check()
        if not d.found:
            illumination.set_intensity_w_mm2(0.0)
            continue
        distance = field.from_centre(d.x_px, d.y_px)
        if (k == 1 and distance <= field.leave_px) or distance <= field.home_px:
            break
        cx, cy = field.centre_px
        on = onoff_law(d.x_px, d.y_px, d.px_px / in_plane_p_px, d.py_px / in_plane_p_px,
                       d.x_px, d.y_px, cx, cy, 1.0, math.radians(63.0), 0.0) > 0
        illumination.set_intensity_w_mm2(intensity if on else 0.0)
    illumination.set_intensity_w_mm2(0.0)
    return clock() - start if k > 1 else 0.0


def fit_levels(levels: Sequence[Level]) -> PropulsionFit:
    """Fit the usable levels (the others are kept in the result, flagged). The calibration's
    maximum intensity is the highest *usable* level: the fit says nothing beyond it."""
    usable = [lv for lv in levels if lv.usable]
    if len(usable) < MIN_LEVELS:
        lost = "; ".join(f"{lv.intensity_w_mm2:g} W/mm²: {lv.note()}" for lv in levels
                         if not lv.usable)
        raise CalibrationError(f"only {len(usable)} of {len(levels)} levels are usable, at "
                               f"least {MIN_LEVELS} are needed ({lost})")
    try:
        threshold, k, threshold_se, k_se = fit_hinge(
            [lv.intensity_w_mm2 for lv in usable], [lv.speed_um_s for lv in usable],
            [lv.speed_se_um_s for lv in usable])
    except ValueError as exc:
        raise CalibrationError(str(exc)) from None
    top = max(lv.intensity_w_mm2 for lv in usable)
    if top <= threshold:
        raise CalibrationError(f"every usable level is below the fitted threshold "
                               f"{threshold:.3f} W/mm²; use higher intensities")
    return PropulsionFit(threshold, k, threshold_se, k_se, top, list(levels))


# -- files --------------------------------------------------------------------------------

def _meta(kind: str, rig: str) -> dict[str, Any]:
    return {"format": FORMAT, "kind": kind, "created_utc": datetime.now(UTC).isoformat(),
            "rig": rig, "navctl_version": versions().get("navctl", "unknown")}


def write_propulsion(fit: PropulsionFit, path: Path, rig: str, dwell_s: float) -> Path:
    data = _meta("propulsion", rig) | {
        "threshold_w_mm2": fit.threshold_w_mm2,
        "slope_um_s_per_w_mm2": fit.slope_um_s_per_w_mm2,
        "threshold_se_w_mm2": fit.threshold_se_w_mm2,
        "slope_se_um_s_per_w_mm2": fit.slope_se_um_s_per_w_mm2,
        "max_intensity_w_mm2": fit.max_intensity_w_mm2,
        "dwell_s": dwell_s,
        "levels": [asdict(lv) | {"usable": lv.usable, "note": lv.note()} for lv in fit.levels]}
    return write_result(path, json.dumps(json_safe(data), indent=2), "propulsion calibration")


# -- orientation --------------------------------------------------------------------------

def orientation_from_run(run_dir: Path, lag: int = 10, bins: int = 8) -> dict[str, Any]:
    """The in-plane |p|, speed versus |p| (Fig. 2d) and the angle between p and the motion,
    active versus passive (Fig. 2c), from a recorded run."""
    header = read_json_object(run_dir / "run.json")
    try:
        pixel = float(header["pixel_size_um"])
        dt = float(header["period_s"])
        threshold = float(header["calibration"]["threshold_w_mm2"])
    except (KeyError, TypeError, ValueError):
        raise InputFileError(f"{run_dir / 'run.json'}: not a navctl run header") from None
    steps = read_steps(run_dir)
    if len(steps) < 20:
        raise InputFileError(f"{run_dir}: {len(steps)} steps are too few to calibrate")
    found = [s.particle if s.particle.found else None for s in steps]
    x = np.array([p.x_px if p else np.nan for p in found], float)
    y = np.array([p.y_px if p else np.nan for p in found], float)
    px = np.array([p.px_px if p and p.px_px is not None else np.nan for p in found], float)
    py = np.array([p.py_px if p and p.py_px is not None else np.nan for p in found], float)
    light = np.array([s.intensity_w_mm2 for s in steps], float)
    return _orientation(x * pixel, y * pixel, px, py, light, dt, lag, bins, threshold=threshold)


def orientation_from_frames(x_um: FloatArray, y_um: FloatArray, px: FloatArray, py: FloatArray,
                            dt: float, lag: int = 10, bins: int = 8) -> dict[str, Any]:
    """As :func:`orientation_from_run` for a recording without known light: every step is
    taken as active (only the in-plane |p| and the speed-versus-|p| relation are meaningful)."""
    return _orientation(x_um, y_um, px, py, np.ones(len(x_um)), dt, lag, bins, threshold=0.0)


def _orientation(x: FloatArray, y: FloatArray, px: FloatArray, py: FloatArray,
                 light: FloatArray, dt: float, lag: int, bins: int,
                 threshold: float) -> dict[str, Any]:
    length = np.hypot(px, py)
    in_plane = in_plane_p_len_px(length[np.isfinite(length)])
    active_step = light[:-1] > threshold
    r = np.column_stack([x, y])
    p = np.column_stack([px, py]) / in_plane
    # speed along p, per |p| bin, active steps only (Fig. 2d)
    step = r[1:] - r[:-1]
    norm = np.hypot(p[:-1, 0], p[:-1, 1])
    ok = active_step & np.isfinite(step[:, 0]) & np.isfinite(norm) & (norm > 1e-9)
    along = np.sum(step[ok] * p[:-1][ok] / norm[ok][:, None], axis=1) / dt
    edges = np.linspace(0.0, max(1.0, float(np.nanmax(norm[ok], initial=1.0))), bins + 1)
    which = np.clip(np.digitize(norm[ok], edges) - 1, 0, bins - 1)
    centres, speeds, errors = [], [], []
    for b in range(bins):
        values = along[which == b]
        if len(values) >= 5:
            centres.append(float((edges[b] + edges[b + 1]) / 2))
            speeds.append(float(values.mean()))
            errors.append(float(values.std(ddof=1) / math.sqrt(len(values))))
    slope = intercept = math.nan
    if len(centres) >= 2:
        slope, intercept = (float(v) for v in np.polyfit(centres, speeds, 1))
    # angle between p and the displacement over `lag` steps (Fig. 2c)
    angles: dict[str, list[float]] = {"active": [], "passive": []}
    for k in range(0, len(x) - lag, lag):
        a, b = r[k], r[k + lag]
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.isfinite(p[k, 0])):
            continue
        if np.hypot(*p[k]) < 0.3:
            continue  # orientation unknown
        lit = light[k:k + lag]
        kind = "active" if np.all(lit > threshold) else "passive" if np.all(lit == 0) else ""
        if kind:
            move = math.atan2(b[1] - a[1], b[0] - a[0])
            heading = math.atan2(p[k, 1], p[k, 0])
            angles[kind].append(math.degrees((move - heading + math.pi) % (2 * math.pi)
                                             - math.pi))
    return {
        "in_plane_p_px": in_plane, "lag_s": lag * dt,
        "speed_vs_p": {"p": centres, "speed_um_s": speeds, "se_um_s": errors,
                       "slope_um_s": slope, "intercept_um_s": intercept},
        "angles_deg": angles,
        "angle_median_abs_deg": {k: (float(np.median(np.abs(v))) if v else None)
                                 for k, v in angles.items()},
    }


def write_orientation(result: dict[str, Any], path: Path, rig: str, source: str) -> Path:
    data = _meta("orientation", rig) | {"source": source} | result
    return write_result(path, json.dumps(json_safe(data), indent=2), "orientation calibration")



