"""Calibration workflows: propulsion v(I) and orientation |p| (the paper's Figs. 1b, 2c, 2d).

Propulsion: the speeds of the intensity levels measured at the rig (a live procedure:
:mod:`navctl.controller.live.calibration`) are fitted with v = k (I - I_th) above the
threshold, 0 below, by weighted least squares (exact in k for each I_th, the hinge I_th
refined on a grid); uncertainties come from the fit's Jacobian and the scatter of the
residuals. A fit rests on at least :data:`MIN_LEVELS` usable levels, each of at least
``MIN_STEPS`` steps; fewer is refused, naming the minimum.

Orientation: from a run directory (or a recording): the in-plane |p| in px (a high quantile of
|p|, as in :func:`imaging.in_plane_p_len_px`), the mean speed along p in bins of |p| with its
linear fit (Fig. 2d), and the distribution of the angle between p and the displacement, active
(light on) versus passive (Fig. 2c).

AOD map: the spot positions measured at a grid of frequencies
(:func:`navctl.controller.live.calibration.measure_aod_grid`) are fitted with the affine map
x = a0 + a1 f_x + a2 f_y, y = b0 + b1 f_x + b2 f_y by least squares; a point farther than
max(2 px, 5 x the median distance) from the fit (a misdetection) is left out and the map
refitted (twice at most). The residual is the rms distance of the used points from the map;
a fit rests on at least :data:`MIN_AOD_POINTS` points that span both frequencies.

Calibration files are JSON, versioned: ``format``, ``kind``, ``created_utc``, ``rig``,
``navctl_version``, the values and what they were measured from. ``navctl run`` reads them with
``propulsion_calibration = "FILE"`` / ``orientation_calibration = "FILE"`` in rig.toml and
records them in the run's run.json.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navctl.controller.calibration_files import FORMAT
from navctl.controller.inputs import read_json_object
from navctl.controller.live.calibration import GridPoint, Level
from navctl.controller.live.recording import read_steps, versions
from navctl.controller.output import json_safe, write_result
from navctl.hardware.calibration import AODCalibration, PropulsionCalibration
from navctl.hardware.errors import InputFileError, NavctlError
from navctl.imaging import in_plane_p_len_px

FloatArray = NDArray[np.float64]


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


#: Fewest grid points with the spot found for an AOD map (6 parameters, and a residual).
MIN_AOD_POINTS = 6


@dataclass
class AODFit:
    """The AOD map fitted to a grid: the calibration (its residual in px rms), and for each
    point whether it was used (found, and not left out as an outlier)."""

    calibration: AODCalibration
    points: list[GridPoint]
    used: list[bool]

    @property
    def residual_px(self) -> float:
        return self.calibration.residual_px


def fit_aod_map(points: Sequence[GridPoint]) -> AODFit:
    """The affine frequency -> px map of the found points (see the module docstring);
    CalibrationError (exit 1) with too few, or with points that do not span both axes."""
    found = [p for p in points if p.found]
    if len(found) < MIN_AOD_POINTS:
        raise CalibrationError(f"the spot was found at {len(found)} of {len(points)} grid "
                               f"points, at least {MIN_AOD_POINTS} are needed (is the spot in "
                               "the field at those frequencies, and bright enough?)")
    use = np.ones(len(found), bool)
    for _ in range(2):  # fit, leave out what is far from it, fit again
        params, distance = _affine(found, use)
        limit = max(2.0, 5.0 * float(np.median(distance[use])))
        keep = distance <= limit
        if keep.sum() < MIN_AOD_POINTS or np.array_equal(keep, use):
            break
        use = keep
    params, distance = _affine(found, use)
    residual = float(np.sqrt(np.mean(distance[use] ** 2)))
    try:
        calibration = AODCalibration(x_px=tuple(params[0]), y_px=tuple(params[1]),
                                     residual_px=residual)
    except ValueError as exc:
        raise CalibrationError(f"the AOD map cannot be fitted: {exc}") from None
    used_of = {id(p): bool(u) for p, u in zip(found, use, strict=True)}
    return AODFit(calibration, list(points), [used_of.get(id(p), False) for p in points])


def _affine(found: Sequence[GridPoint], use: NDArray[np.bool_]
            ) -> tuple[list[list[float]], FloatArray]:
    """The map's parameters, [[a0, a1, a2], [b0, b1, b2]], fitted to the used points, and
    every found point's distance from it (px)."""
    f = np.array([(p.f_x_mhz, p.f_y_mhz) for p in found])
    xy = np.array([(p.x_px, p.y_px) for p in found])
    mean = f[use].mean(axis=0)  # centred: well conditioned at 100 MHz
    design = np.column_stack([np.ones(len(f)), f - mean])
    if np.linalg.matrix_rank(design[use]) < 3:
        raise CalibrationError("the grid points with the spot found do not span both "
                               "frequencies (all on one line): widen --fx and --fy")
    coef, *_ = np.linalg.lstsq(design[use], xy[use], rcond=None)  # (3, 2)
    distance = np.hypot(*(design @ coef - xy).T)
    params = []
    for axis in (0, 1):
        c0, c1, c2 = (float(v) for v in coef[:, axis])
        params.append([c0 - c1 * float(mean[0]) - c2 * float(mean[1]), c1, c2])
    return params, distance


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


#: What an orientation calibration rests on, at least: frames with the particle found (for
#: the in-plane |p|: fewer is refused), samples in a |p| bin and bins for the speed-versus-|p|
#: line, and displacements of each kind for an angle's median (fewer: not given, and said).
MIN_FOUND_FRAMES = 50
MIN_BIN_SAMPLES = 10
MIN_BINS = 3
MIN_ANGLES = 20


def _orientation(x: FloatArray, y: FloatArray, px: FloatArray, py: FloatArray,
                 light: FloatArray, dt: float, lag: int, bins: int,
                 threshold: float) -> dict[str, Any]:
    length = np.hypot(px, py)
    found = int(np.sum(np.isfinite(length)))
    if found < MIN_FOUND_FRAMES:  # too little data in the file: bad input (exit 2)
        raise ValueError(f"the particle was found in {found} frames; the in-plane |p| needs "
                         f"at least {MIN_FOUND_FRAMES}")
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
    centres, speeds, errors, counts = [], [], [], []
    for b in range(bins):
        values = along[which == b]
        if len(values) >= MIN_BIN_SAMPLES:
            centres.append(float((edges[b] + edges[b + 1]) / 2))
            speeds.append(float(values.mean()))
            errors.append(float(values.std(ddof=1) / math.sqrt(len(values))))
            counts.append(len(values))
    slope = intercept = math.nan
    warnings: list[str] = []
    if len(centres) >= MIN_BINS:
        slope, intercept = (float(v) for v in np.polyfit(centres, speeds, 1))
    else:
        warnings.append(f"speed along p against |p|: {len(centres)} bins of at least "
                        f"{MIN_BIN_SAMPLES} lit steps ({int(np.sum(ok))} lit steps in all); the "
                        f"line needs at least {MIN_BINS}: not fitted")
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
    for kind, values in angles.items():
        if len(values) < MIN_ANGLES:
            warnings.append(f"angle between p and the motion, {kind}: {len(values)} "
                            f"displacements; a median needs at least {MIN_ANGLES}: not given")
    return {
        "in_plane_p_px": in_plane, "lag_s": lag * dt,
        "speed_vs_p": {"p": centres, "speed_um_s": speeds, "se_um_s": errors, "n": counts,
                       "slope_um_s": slope, "intercept_um_s": intercept},
        "angles_deg": angles,
        "angle_median_abs_deg": {k: (float(np.median(np.abs(v)))
                                     if len(v) >= MIN_ANGLES else None)
                                 for k, v in angles.items()},
        "rests_on": {"found_frames": found, "lit_steps": int(np.sum(ok)),
                     "bins": len(centres), "angles": {k: len(v) for k, v in angles.items()}},
        "warnings": warnings,
    }


def write_orientation(result: dict[str, Any], path: Path, rig: str, source: str) -> Path:
    data = _meta("orientation", rig) | {"source": source} | result
    return write_result(path, json.dumps(json_safe(data), indent=2), "orientation calibration")





def write_aod(fit: AODFit, path: Path, rig: str, power_w: float,
              grid: dict[str, Any]) -> Path:
    """``aod-calibration.json``: the 6 parameters (``x_px``, ``y_px``: x = x_px[0] + x_px[1]
    f_x + x_px[2] f_y, likewise y), the residual, the channels, the laser power, the grid
    with every point (found, used) and what the fit rests on."""
    cal = fit.calibration
    data = _meta("aod", rig) | {
        "x_px": list(cal.x_px), "y_px": list(cal.y_px), "residual_px": cal.residual_px,
        "map": "x_px = x_px[0] + x_px[1] f_x + x_px[2] f_y, y_px likewise; f_x: channel 1 "
               "(x deflector), f_y: channel 2 (y deflector), MHz; image px, y down",
        "channels": {"x": 1, "y": 2}, "power_w": power_w,
        "grid": grid | {"points": [
            {"f_x_mhz": p.f_x_mhz, "f_y_mhz": p.f_y_mhz, "x_px": p.x_px, "y_px": p.y_px,
             "snr": p.snr, "found": p.found, "used": used}
            for p, used in zip(fit.points, fit.used, strict=True)]},
        "rests_on": {"points": sum(fit.used), "of_points": len(fit.points),
                     "at_least": MIN_AOD_POINTS}}
    return write_result(path, json.dumps(json_safe(data), indent=2), "AOD calibration")
