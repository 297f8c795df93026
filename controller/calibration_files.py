"""Calibration files: their format, reading them back, and the propulsion procedure's defaults.

A light module (json only), so that reading a config that names calibration files, and the
command line's defaults, import nothing heavy. The procedures are in
:mod:`navctl.controller.offline.calibrate`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from navctl.hardware.errors import ConfigError, InputFileError

FORMAT = "navctl-calibration/1"

#: Default levels (W/mm²): two below the paper's threshold (0.28) to show that nothing moves
#: there, eight above it, up to the paper's maximum, where the slope and the hinge are decided.
DEFAULT_INTENSITIES = (0.10, 0.20, 0.30, 0.36, 0.42, 0.48, 0.54, 0.60, 0.64, 0.68)
#: Default time per level: the speed's error at a level is about sqrt(D_T / dwell), 0.004 µm/s
#: for 30 min with the paper's D_T, which brings the fit to a few percent.
DEFAULT_DWELL_S = 1800.0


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
    for kind in ("propulsion", "orientation"):
        try:
            read_calibration(path, kind)
        except ConfigError:
            continue
        return True
    return False
