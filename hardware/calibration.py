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
