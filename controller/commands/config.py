"""``navctl config --show``, and the configuration a command line asks for (defaults, then
``--config FILE``, then the flags)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from navctl.controller.config import RigConfig, load_config, to_toml
from navctl.controller.output import EXIT_OK
from navctl.controller.policy_files import table_of

#: The config key each run flag sets: one rule for both (the config's), and an error names the
#: flag when the flag gave the value.
FLAGS = {
    "strategy.name": "--strategy", "strategy.alpha0_deg": "--alpha0",
    "target.distance_um": "--distance", "laser.port": "--laser-port", "aod.port": "--aod-port",
    "camera.source": "--camera", "loop.max_duration_s": "--max-duration",
    "loop.period_s": "--period", "seed": "--seed", "realtime": "--realtime",
}

#: Likewise for the study flags of simulate and optimize.
STUDY_FLAGS = {
    "seed": "--seed", "loop.period_s": "--dt", "sim.epsilon": "--epsilon",
    "loop.max_duration_s": "--max-duration", "sim.d_t_um2_s": "--d-t", "sim.d_r_1_s": "--d-r",
    "strategy.v_max_um_s": "--v-max", "target.diameter_um": "--target-diameter",
}


def overrides(args: argparse.Namespace, flags: dict[str, str] = FLAGS) -> dict[str, Any]:
    """The config values the command line sets (as a nested dict); a command without some of
    the run flags (calibrate orientation) sets only those it has."""
    out: dict[str, Any] = {}
    for path, flag in flags.items():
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
    resolved = load_config(Path(config) if config else None, overrides(args), FLAGS)
    table_of(resolved.strategy.name)  # a policy table that does not load: exit 2, before a device
    return resolved


def resolve_study(args: argparse.Namespace) -> RigConfig:
    """The configuration of a study (simulate, optimize): defaults, --config, the study
    flags."""
    config = getattr(args, "config", None)
    return load_config(Path(config) if config else None, overrides(args, STUDY_FLAGS),
                       STUDY_FLAGS)


def show_config(args: argparse.Namespace) -> int:
    config = resolve(args)
    resolved = config.model_copy(update={"imaging": config.imaging_settings()})
    print(to_toml(resolved), end="")
    return EXIT_OK
