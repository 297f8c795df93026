"""The propulsion calibration: speed v (µm/s) versus the intensity I (W/mm²) at the sample.

Model (paper, Fig. 1b): v = k (I - I_th) for I > I_th, and 0 below. Its inverse maps a speed the
strategy asks for to the intensity that gives it; v = 0 means the beam is *blanked* (I = 0), not
held at the threshold, because light below the threshold heats the sample for nothing.
Intensities are clamped to ``max_intensity_w_mm2``, the most the rig may deliver.

The same model describes the simulated particle (its truth) and the controller's belief about
the real one (a calibration file); they are separate instances so a calibration can be checked
against the truth.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

#: Paper / simulated particle defaults: threshold 0.28 W/mm², slope 0.5 µm/s per W/mm².
DEFAULT_THRESHOLD_W_MM2 = 0.28
DEFAULT_SLOPE_UM_S_PER_W_MM2 = 0.5


def speed_for_intensity(intensity: Any, threshold: Any, slope: Any) -> Any:
    """v = slope (I - threshold) above the threshold, 0 below (numbers or arrays; numba-safe)."""
    return np.maximum(intensity - threshold, 0.0) * slope


def intensity_for_speed(speed: Any, threshold: Any, slope: Any, max_intensity: Any) -> Any:
    """I = min(threshold + v / slope, max_intensity) for v > 0, and 0 (blanked) for v = 0.

    Numbers or arrays, no validation (see :meth:`PropulsionCalibration.intensity_w_mm2`);
    arithmetic only, so the ensemble kernel compiles it with numba.
    """
    # clamp the speed first: min(th + v / k, max) without overflow for a huge v
    clamped = np.minimum(speed, (max_intensity - threshold) * slope)
    return (threshold + clamped / slope) * (speed > 0.0)


class PropulsionCalibration(BaseModel):
    """v = slope (I - threshold) above the threshold; intensities clamped to the maximum."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    threshold_w_mm2: float = Field(DEFAULT_THRESHOLD_W_MM2, ge=0.0, le=100.0)
    slope_um_s_per_w_mm2: float = Field(DEFAULT_SLOPE_UM_S_PER_W_MM2, gt=0.0, le=1000.0)
    max_intensity_w_mm2: float = Field(0.68, gt=0.0, le=1000.0)

    @model_validator(mode="after")
    def _max_above_threshold(self) -> PropulsionCalibration:
        if self.max_intensity_w_mm2 <= self.threshold_w_mm2:
            raise ValueError(
                f"max_intensity_w_mm2 ({self.max_intensity_w_mm2}) must exceed "
                f"threshold_w_mm2 ({self.threshold_w_mm2}), or the particle can never move"
            )
        return self

    @property
    def max_speed_um_s(self) -> float:
        """The speed at the maximum intensity."""
        return float(self.speed_um_s(self.max_intensity_w_mm2))

    def speed_um_s(self, intensity_w_mm2: ArrayLike) -> NDArray[np.float64]:
        """Propulsion speed (µm/s) at intensity I (W/mm²): k (I - I_th) above I_th, else 0."""
        intensity = np.asarray(intensity_w_mm2, dtype=np.float64)
        return np.asarray(
            speed_for_intensity(intensity, self.threshold_w_mm2, self.slope_um_s_per_w_mm2),
            dtype=np.float64,
        )

    def intensity_w_mm2(self, speed_um_s: ArrayLike) -> NDArray[np.float64]:
        """Intensity (W/mm²) that gives ``speed_um_s``: 0 for v = 0, else I_th + v / k, clamped.

        Raises ``ValueError`` for a NaN, infinite or negative speed: a strategy never asks for
        one, so it is a fault to stop on, not a value to clamp.
        """
        speed = np.asarray(speed_um_s, dtype=np.float64)
        if not np.all(np.isfinite(speed)) or np.any(speed < 0.0):
            bad = speed[~np.isfinite(speed) | (speed < 0.0)].flat[0]
            raise ValueError(f"speed must be a finite number >= 0 µm/s, got {bad!r}")
        return np.asarray(intensity_for_speed(
            speed, self.threshold_w_mm2, self.slope_um_s_per_w_mm2, self.max_intensity_w_mm2
        ), dtype=np.float64)


class AODCalibration(BaseModel):
    """The AOD's frequency -> image position map, affine (``navctl calibrate aod``)::

        x_px = x_px[0] + x_px[1] f_x + x_px[2] f_y
        y_px = y_px[0] + y_px[1] f_x + y_px[2] f_y

    f_x is channel 1's frequency (the x deflector), f_y channel 2's (the y deflector), in MHz;
    positions in image axes (x = column, y = row, y down, origin at the centre of pixel
    (0, 0)). Cross terms carry a rotation or shear of the deflectors against the camera.
    ``residual_px``: the fit's rms distance between the measured and the mapped spots.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    x_px: tuple[float, float, float]
    y_px: tuple[float, float, float]
    residual_px: float = Field(0.0, ge=0.0)

    @model_validator(mode="after")
    def _invertible(self) -> AODCalibration:
        det = self.x_px[1] * self.y_px[2] - self.x_px[2] * self.y_px[1]
        if not abs(det) > 1e-9:
            raise ValueError(f"the AOD map is singular (x_px {list(self.x_px)}, y_px "
                             f"{list(self.y_px)}): the two channels do not span the image")
        return self

    def position_px(self, f_x_mhz: ArrayLike, f_y_mhz: ArrayLike
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Where the beam lands for the frequencies (MHz): (x_px, y_px), as arrays."""
        fx = np.asarray(f_x_mhz, dtype=np.float64)
        fy = np.asarray(f_y_mhz, dtype=np.float64)
        (a0, a1, a2), (b0, b1, b2) = self.x_px, self.y_px
        return a0 + a1 * fx + a2 * fy, b0 + b1 * fx + b2 * fy

    def frequencies_mhz(self, x_px: ArrayLike, y_px: ArrayLike
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The frequencies (f_x, f_y) in MHz that put the beam at (x_px, y_px): the inverse."""
        x = np.asarray(x_px, dtype=np.float64)
        y = np.asarray(y_px, dtype=np.float64)
        (a0, a1, a2), (b0, b1, b2) = self.x_px, self.y_px
        det = a1 * b2 - a2 * b1
        dx, dy = x - a0, y - b0
        return (b2 * dx - a2 * dy) / det, (a1 * dy - b1 * dx) / det
