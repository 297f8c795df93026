"""``navctl config --show``, and the configuration a command line asks for (defaults, then
``--config FILE``, then the flags)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from controller.config import RigConfig, load_config, to_toml
from controller.output import EXIT_OK


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The config values the command line sets (as a nested dict)."""
    out: dict[str, Any] = {}

    def put(path: str, value: Any) -> None:
        if value is None:
            return
        *sections, key = path.split(".")
        node = out
        for section in sections:
            node = node.setdefault(section, {})
        node[key] = value

    put("strategy.name", args.strategy)
    put("strategy.alpha0_deg", args.alpha0)
    put("target.distance_um", args.distance)
    put("laser.port", args.laser_port)
    put("aod.port", args.aod_port)
    put("camera.source", args.camera)
    put("loop.max_duration_s", args.max_duration)
    put("loop.period_s", args.period)
    put("seed", args.seed)
    if args.realtime:
        put("realtime", True)
    return out


def resolve(args: argparse.Namespace) -> RigConfig:
    return load_config(Path(args.config) if args.config else None, overrides(args))


def show_config(args: argparse.Namespace) -> int:
    config = resolve(args)
    resolved = config.model_copy(update={"imaging": config.imaging_settings()})
    print(to_toml(resolved), end="")
    return EXIT_OK
