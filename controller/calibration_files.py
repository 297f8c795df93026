"""Calibration files: their format, reading them back, and the procedures' defaults.

A light module (json only), so that reading a config that names calibration files, and the
command line's defaults, import nothing heavy. The procedures are in
:mod:`navctl.controller.offline.calibrate`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from navctl.hardware.errors import ConfigError, InputFileError

if TYPE_CHECKING:
    from navctl.hardware.calibration import AODCalibration

FORMAT = "navctl-calibration/1"

#: Default levels (W/mm²): two below the paper's threshold (0.28) to show that nothing moves
#: there, eight above it, up to the paper's maximum, where the slope and the hinge are decided.
DEFAULT_INTENSITIES = (0.10, 0.20, 0.30, 0.36, 0.42, 0.48, 0.54, 0.60, 0.64, 0.68)
#: Default time per level: the speed's error at a level is about sqrt(D_T / dwell), 0.004 µm/s
#: for 30 min with the paper's D_T, which brings the fit to a few percent.
DEFAULT_DWELL_S = 1800.0

#: ``calibrate aod``'s default grid: 5 x 5 points over 85-105 MHz on both channels (around
#: the MPDS's 95 MHz; on the default simulated rig, most of the field), the laser at 1 mW.
DEFAULT_AOD_RANGE_MHZ = (85.0, 105.0)
DEFAULT_AOD_POINTS = 5
DEFAULT_AOD_POWER_W = 0.001


def read_calibration(path: Path, kind: str) -> dict[str, Any]:
    """A calibration file of ``kind``; ConfigError for a missing, foreign or wrong file."""
    from navctl.controller.inputs import parse_json, read_bytes

    try:
        data = parse_json(read_bytes(path, "calibration"), str(path))
    except InputFileError as exc:
        raise ConfigError(str(exc)) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ConfigError(f"{path}: not a navctl calibration file (format {FORMAT})")
    if data.get("kind") != kind:
        raise ConfigError(f"{path}: a {data.get('kind')} calibration, expected {kind}")
    return data


def is_calibration_file(path: Path) -> bool:
    """An existing navctl calibration file, of either kind (one that may be replaced)."""
    for kind in ("propulsion", "orientation", "aod"):
        try:
            read_calibration(path, kind)
        except ConfigError:
            continue
        return True
    return False


def read_aod_calibration(path: Path) -> AODCalibration:
    """The AOD map of an ``aod-calibration.json`` (``navctl calibrate aod``); ConfigError for
    a missing, foreign or damaged file."""
    from navctl.hardware.calibration import AODCalibration

    data = read_calibration(path, "aod")
    try:
        return AODCalibration(x_px=data.get("x_px"), y_px=data.get("y_px"),
                              residual_px=data.get("residual_px", 0.0))
    except ValueError as exc:
        reason = str(exc).splitlines()[0] if "validation error" not in str(exc) else \
            "x_px and y_px must be three numbers each"
        raise ConfigError(f"{path}: not a usable AOD calibration ({reason})") from None
