"""What every command prints and returns: exit codes, JSON on stdout, one-line errors.

Exit codes (DESIGN.md): 0 success (or a run that ended reached/timeout), 1 a run that ended in
fault or lost, 2 bad usage or bad input (one line on stderr naming the value and what is
allowed, no traceback), 130 SIGINT (and Stop in the live view), 143 SIGTERM.

This module imports nothing heavy, so that ``navctl --help`` and the commands' argument
checks start at once.
"""

from __future__ import annotations

import json
import math
from typing import Any

from navctl.hardware.errors import ConfigError

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_SIGINT, EXIT_SIGTERM = 0, 1, 2, 130, 143


class UsageError(ConfigError):
    """A command-line value is not allowed (exit 2)."""


def json_safe(obj: Any) -> Any:
    """``obj`` with NaN and infinities replaced by None and numpy scalars by Python numbers,
    so it is valid JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if getattr(obj, "ndim", None) == 0 and hasattr(obj, "item"):  # a numpy scalar
        return json_safe(obj.item())
    return obj


def print_json(obj: Any) -> None:
    """One JSON object on one line of stdout (NaN becomes null)."""
    print(json.dumps(json_safe(obj), separators=(", ", ": ")), flush=True)
