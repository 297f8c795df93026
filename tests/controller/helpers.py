"""A small simulated rig for loop tests (256 x 192 px: cheap frames, room for l = 30 µm)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from navctl.controller.config import load_config
from navctl.controller.live.loop import ControlLoop
from navctl.controller.live.rig_factory import Rig, build_loop, build_rig


def small(**overrides: Any) -> dict[str, Any]:
    """Config overrides for a small simulated field, merged with ``overrides``."""
    base: dict[str, Any] = {"sim": {"width_px": 256, "height_px": 192, "start_px": [60.0, 96.0]}}
    for key, value in overrides.items():
        if isinstance(value, dict):
            base[key] = base.get(key, {}) | value
        else:
            base[key] = value
    return base


def make_loop(record: Path | None = None, on_step: Any = None, **overrides: Any
              ) -> tuple[ControlLoop, Rig]:
    config = load_config(None, small(**overrides))
    rig = build_rig(config)
    return build_loop(config, rig, record, on_step=on_step), rig
