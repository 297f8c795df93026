"""``navctl config --show``, and the configuration a command line asks for (defaults, then
``--config FILE``, then the flags)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from controller.config import RigConfig, load_config, to_toml
from controller.output import EXIT_OK

#: The config key each run flag sets: one rule for both (the config's), and an error names the
#: flag when the flag gave the value.
FLAGS = {
    "strategy.name": "--strategy", "strategy.alpha0_deg": "--alpha0",
    "target.distance_um": "--distance", "laser.port": "--laser-port", "aod.port": "--aod-port",
    "camera.source": "--camera", "loop.max_duration_s": "--max-duration",
    "loop.period_s": "--period", "seed": "--seed", "realtime": "--realtime",
}


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The config values the command line sets (as a nested dict); a command without some of
    the run flags (calibrate orientation) sets only those it has."""
    out: dict[str, Any] = {}
    for path, flag in FLAGS.items():
        value = getattr(args, flag.removeprefix("--").replace("-", "_"), None)
        if value is None or value is False:
            continue
        *sections, key = path.split(".")
        node = out
        for section in sections:
            node = node.setdefault(section, {})
        node[key] = value
    return out


def resolve(args: argparse.Namespace) -> RigConfig:
    config = getattr(args, "config", None)
    return load_config(Path(config) if config else None, overrides(args), FLAGS)


def show_config(args: argparse.Namespace) -> int:
    config = resolve(args)
    resolved = config.model_copy(update={"imaging": config.imaging_settings()})
    print(to_toml(resolved), end="")
    return EXIT_OK
