"""Every command-line flag that sets a value, in one table (its config key, its check and its
help are the key's own), the configuration a command line resolves to, and ``navctl config``.

A flag with a config key (``--alpha0`` -> ``strategy.alpha0_deg``) is checked with that key's
field rule (its type and range, its validators: the pydantic field itself), its help ends with
the field's default and range, and its value goes into the config at that key, where the
model's rules across keys (a distance beyond the target's radius, ...) apply to the flag and
the file alike. So a flag and its key accept and refuse the same values, and an error names
the flag the value came from. A flag without a key (``--runs``) has its own rule here, once.

The Python API (``navctl.run(distance_um=...)``) takes the same settings by :attr:`Flag.api`.
"""

from __future__ import annotations

import argparse
import functools
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Union, get_args, get_origin

if TYPE_CHECKING:
    from navctl.controller.config import RigConfig

#: The most runs per condition of a study (the ensemble's own limit).
MAX_RUNS = 10_000_000


@dataclass(frozen=True)
class Flag:
    """One flag: ``key`` the dotted config key it sets (None: the command's own value, checked
    by ``check``); ``api`` its name in the Python API; ``many``: a list (a sweep), each value
    under the key's rule."""

    name: str
    help: str
    key: str | None = None
    metavar: str | None = None
    many: bool = False
    switch: bool = False
    check: Callable[[str], Any] | None = None
    api: str = ""
    #: How the command line spells it, when not as ``name``: one spelling with two meanings
    #: in two commands needs two entries here (``--particles``: the particles steered, the
    #: key many.particles; ``analyze --particles``: analyze's all|N, the tracks it prints).
    option: str = ""

    @property
    def spelled(self) -> str:
        """The flag on the command line."""
        return self.option or self.name

    @property
    def dest(self) -> str:
        return self.spelled.removeprefix("--").replace("-", "_")

    @property
    def api_name(self) -> str:
        return self.api or (self.key.rsplit(".", 1)[-1] if self.key else self.dest)


def _whole(low: int, high: int, what: str = "a whole number") -> Callable[[str], int]:
    def check(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: must be {what} in [{low}, "
                                             f"{high}]") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text!r}: must be {what} in [{low}, {high}]")
        return value
    check.rule = f"in [{low}, {high}]"  # type: ignore[attr-defined]
    return check


def _real(low: float, high: float, low_open: bool = False,
          what: str = "a number") -> Callable[[str], float]:
    def check(text: str) -> float:
        bracket = "(" if low_open else "["
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        ok = math.isfinite(value) and (value > low if low_open else value >= low) \
            and value <= high
        if not ok:
            raise argparse.ArgumentTypeError(f"{text!r}: must be {what} in {bracket}{low:g}, "
                                             f"{high:g}]")
        return value
    check.rule = f"in {'(' if low_open else '['}{low:g}, {high:g}]"  # type: ignore[attr-defined]
    return check


def _strategy(text: str) -> str:
    from navctl.controller.policy_files import check_strategy_name

    try:
        return check_strategy_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _particles(text: str) -> int | str:
    """``all``, or a whole number of particles >= 1 (``--particles``)."""
    if text.strip().lower() == "all":
        return "all"
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be all or a whole number >= 1")
    return value


_particles.rule = "all or N >= 1"  # type: ignore[attr-defined]


STRATEGY_HELP = ("one of: onoff, linscl, mindev, always-on, off, or policy:NAME (shipped) | "
                 "policy:FILE.json")

def _table(flags: list[Flag]) -> dict[str, Flag]:
    """{name: flag}, refusing a name given twice (a dict would keep the last one silently,
    and the command of the first would get the other's rule)."""
    names = [f.name for f in flags]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ImportError(f"flags named twice in the flag table: {', '.join(twice)} (give one "
                          "a name of its own and its spelling as option=...)")
    return {f.name: f for f in flags}


#: Every flag that sets a value. Commands pick theirs by name (:func:`add`).
FLAGS: dict[str, Flag] = _table([
    # a run's (and a calibration's) flags: config keys
    Flag("--strategy", STRATEGY_HELP, "strategy.name", api="strategy"),
    Flag("--alpha0", "cone half-angle in degrees; MinDev uses it for its OnOff case, off and "
         "always-on ignore it", "strategy.alpha0_deg", "DEG"),
    Flag("--distance", "target distance from the start in µm", "target.distance_um", "UM"),
    Flag("--laser-port", "the laser's serial port (a device path or pyserial URL); given, the "
         "laser is real, else simulated", "laser.port", "URL", api="laser_port"),
    Flag("--aod-port", "the AOD driver's serial port, likewise", "aod.port", "URL",
         api="aod_port"),
    Flag("--camera", "sim | opencv:N | mmcore:CONFIG (a Micro-Manager configuration: loading "
         "it runs the Python code its #py lines name) | a recording to play as if live",
         "camera.source", "SOURCE", api="camera"),
    Flag("--max-duration", "time limit of a run in s", "loop.max_duration_s", "S"),
    Flag("--period", "sampling period in s", "loop.period_s", "S"),
    Flag("--seed", "random seed (the simulated rig; a study's noise)", "seed", "N"),
    Flag("--realtime", "pace the simulated rig at the period (default: virtual time)",
         "realtime", switch=True),
    # a study's physics: config keys
    Flag("--dt", "sampling period of the study in s", "loop.period_s", "S", api="dt_s"),
    Flag("--epsilon", "rotation control: D_R* = E D_R while v = 0", "sim.epsilon", "E"),
    Flag("--d-t", "translational diffusion in µm²/s", "sim.d_t_um2_s", "UM2_S"),
    Flag("--d-r", "rotational diffusion in 1/s", "sim.d_r_1_s", "1_S"),
    Flag("--v-max", "the speed at full propulsion in µm/s", "strategy.v_max_um_s", "UM_S"),
    Flag("--target-diameter", "diameter of the target circle in µm", "target.diameter_um",
         "UM"),
    Flag("--particles", "particles steered at once, each to its own target l ahead of where "
         "it points (a run, a campaign: by spots of light; simulate: N interacting particles "
         "per run, the statistics over the runs x N legs): 1 to 500, or all in a run (every "
         "one found at the start); the simulated rig places as many", "many.particles",
         "N|all"),
    Flag("--alpha0s", "OnOff/LinScl cone half-angles in degrees: one condition each",
         "strategy.alpha0_deg", "DEG", many=True),
    Flag("--distances", "start-to-target distances l in µm: one condition each",
         "target.distance_um", "UM", many=True),
    # imaging (analyze, replay): config keys of [imaging]
    Flag("--threshold", "particle pixels are darker than F times the background",
         "imaging.relative_threshold", "F"),
    Flag("--fixed-threshold", "particle pixels are darker than this grey level instead",
         "imaging.fixed_threshold", "DN"),
    Flag("--diameter-px", "expected particle diameter in pixels",
         "imaging.particle_diameter_px", "PX"),
    Flag("--pixel-size-um", "µm per pixel of a foreign recording (default: the config's)",
         "camera.pixel_size_um", "X"),
    # a command's own values
    Flag("--runs", "runs per condition", check=_whole(1, MAX_RUNS), metavar="N"),
    Flag("--weight-d", "seconds that one µm of D is worth", check=_real(0, 1e9), metavar="W"),
    Flag("--weight-e", "seconds that one J/mm² of E is worth", check=_real(0, 1e9),
         metavar="W"),
    Flag("--budget-s", "the search's budget: simulated particle-steps worth S seconds at a "
         "fixed nominal rate, so that a seed gives the same policy on any machine",
         check=_real(0, 7 * 86_400.0, low_open=True), metavar="S"),
    Flag("--start", "the starting point: policy:NAME|FILE of the same family", check=_strategy,
         metavar="STRATEGY"),
    Flag("--intensities", "levels in W/mm²", check=_real(0, 100.0), metavar="W_MM2",
         many=True),
    Flag("--dwell", "time at each level in s, after 5 s to settle",
         check=_real(0, 86_400.0, low_open=True), metavar="S"),
    Flag("analyze --particles", "every particle (all), or the N seen in the most frames "
         "(ties: the first seen), each with an id kept from frame to frame: one row per "
         "particle per frame; implies --track", check=_particles, metavar="all|N",
         option="--particles"),
    Flag("--fx", "the grid's low and high frequency of channel 1 (the x deflector) in MHz",
         check=_real(0, 1000.0, low_open=True), metavar="MHZ", many=True),
    Flag("--fy", "likewise for channel 2 (the y deflector)",
         check=_real(0, 1000.0, low_open=True), metavar="MHZ", many=True),
    Flag("--grid", "grid points on each axis", check=_whole(3, 21), metavar="N"),
    Flag("--power-w", "the laser's power while the spot is imaged, in W (low: the spot is "
         "focused)", check=_real(0, 1.0, low_open=True), metavar="W"),
    Flag("--settle", "wait after each change before a frame is taken, in s",
         check=_real(0, 60.0), metavar="S"),
])


#: The flags of a run (config keys), those only a steered run has, a study's, imaging's.
RUN = ("--strategy", "--alpha0", "--distance", "--laser-port", "--aod-port", "--camera",
       "--max-duration", "--period", "--seed", "--realtime", "--particles")
STEERING = ("--strategy", "--alpha0", "--distance", "--max-duration")
STUDY = ("--seed", "--dt", "--epsilon", "--max-duration", "--d-t", "--d-r", "--v-max",
         "--target-diameter")
IMAGING = ("--threshold", "--fixed-threshold", "--diameter-px")
#: What only ``navctl simulate`` adds to a study's flags (config keys).
SIMULATE = ("--particles",)


def field(key: str) -> Any:
    """The pydantic FieldInfo of a dotted config key."""
    from navctl.controller.config import RigConfig

    model: Any = RigConfig
    *sections, name = key.split(".")
    for section in sections:
        model = model.model_fields[section].annotation
    return model.model_fields[name]


def _base(annotation: Any) -> Any:
    """``float`` of ``float | None`` (the type a flag's text becomes)."""
    if get_origin(annotation) in (Union, type(int | None)):
        args = [a for a in get_args(annotation) if a is not type(None)]
        return _base(args[0]) if len(args) == 1 else annotation
    if get_origin(annotation) is Annotated:
        return _base(get_args(annotation)[0])
    return annotation


@functools.cache
def _adapter(key: str) -> Any:
    """The pydantic validator of the config key's field (built once: a parser has hundreds
    of flags, and building them all took most of the time of a command's start)."""
    from pydantic import ConfigDict, TypeAdapter

    info = field(key)
    annotated: Any = Annotated[info.annotation, *info.metadata] if info.metadata else \
        info.annotation
    return TypeAdapter(annotated, config=ConfigDict(allow_inf_nan=False))


def key_checker(flag: Flag) -> Callable[[str], Any]:
    """The argparse type of a flag with a key: the text as the field's type, validated by the
    field itself (type, range, validators), with the message naming the key's rule."""
    assert flag.key is not None
    from pydantic import ValidationError

    base = _base(field(flag.key).annotation)
    adapter = _adapter(flag.key)

    allowed = describe_rule(flag.key).partition("; ")[2]
    allowed = f", {allowed}" if allowed else ""

    def check(text: str) -> Any:
        value: Any = text
        if base in (float, int):
            try:  # a whole number's field takes "3.0" as a TOML key takes 3.0: by its rule
                value = int(text) if base is int else float(text)
            except ValueError:
                try:
                    value = float(text)
                except ValueError:
                    value = None
            if value is None:
                kind = "a whole number" if base is int else "a number"
                raise argparse.ArgumentTypeError(
                    f"{text!r}: must be {kind}{allowed} (the rule of the config key "
                    f"{flag.key})")
        try:
            return adapter.validate_python(value)
        except ValidationError as exc:
            message = exc.errors()[0]["msg"].removeprefix("Value error, ").replace(
                "Input should be", "must be")
            raise argparse.ArgumentTypeError(f"{text!r}: {message}{allowed} (the rule of "
                                             f"the config key {flag.key})") from None
    return check


def describe_rule(key: str) -> str:
    """The field's default and range, for a help text: ``default 63; in (0, 180]``."""
    info = field(key)
    default = info.get_default(call_default_factory=True)
    parts = [f"default {_shown(default)}" if default is not None else "default: not set"]
    low = high = None
    low_open = high_open = False
    for rule in info.metadata:  # annotated-types' Gt, Ge, Lt, Le (what Field(gt=...) makes)
        for name in ("gt", "ge", "lt", "le"):
            value = getattr(rule, name, None)
            if value is None:
                continue
            if name in ("gt", "ge"):
                low, low_open = value, name == "gt"
            else:
                high, high_open = value, name == "lt"
    if low is not None and high is not None:
        parts.append(f"in {'(' if low_open else '['}{_shown(low)}, {_shown(high)}"
                     f"{')' if high_open else ']'}")
    elif low is not None:
        parts.append(f"{'>' if low_open else '>='} {_shown(low)}")
    elif high is not None:
        parts.append(f"{'<' if high_open else '<='} {_shown(high)}")
    return "; ".join(parts)


def _shown(value: Any) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, int) and value >= 2**62:
        return "2^63" if value == 2**63 else f"{value:.3g}"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def add(parser: argparse.ArgumentParser, name: str, *, dest: str | None = None,
        option: str | None = None, help: str | None = None, default: Any = None,
        many: bool | None = None, required: bool = False) -> None:
    """Add the flag ``name`` of :data:`FLAGS` to ``parser`` (as ``option``, when a command
    spells it otherwise: a study's ``--alpha0`` is the sweep ``--alpha0s``)."""
    flag = FLAGS[name]
    text = help or flag.help
    if flag.key is not None and not flag.switch:
        rule = describe_rule(flag.key)
        if required:  # no default to speak of
            rule = rule.partition("; ")[2]
        text += f" ({rule})" if rule else ""
    else:
        shown = " ".join(map(_shown, default)) if isinstance(default, list) else \
            _shown(default)
        said = [f"default {shown}"] if default is not None else []
        said += [getattr(flag.check, "rule", "")] if getattr(flag.check, "rule", "") else []
        text += f" ({'; '.join(said)})" if said else ""
    kwargs: dict[str, Any] = {"help": text, "dest": dest or FLAGS[name].dest}
    if flag.switch:
        parser.add_argument(option or flag.spelled, action="store_true", **kwargs)
        return
    kwargs |= {"type": key_checker(flag) if flag.key else flag.check,
               "metavar": flag.metavar, "required": required}
    if many if many is not None else flag.many:
        kwargs["nargs"] = "+"
    if default is not None:
        kwargs["default"] = default
    parser.add_argument(option or flag.spelled, **kwargs)


def keyed(names: Iterable[str]) -> dict[str, str]:
    """{config key: flag} of the flags ``names`` that set a config key (the message of a rule
    across keys names the flag)."""
    return {FLAGS[n].key: n for n in names if FLAGS[n].key is not None}  # type: ignore[misc]


def overrides(args: argparse.Namespace, names: Iterable[str]) -> dict[str, Any]:
    """The config values the command line sets (as a nested dict) through the flags
    ``names`` (by their dest on ``args``)."""
    out: dict[str, Any] = {}
    for name in names:
        flag = FLAGS[name]
        value = getattr(args, flag.dest, None)
        if flag.key is None or flag.many or value is None or value is False:
            continue
        *sections, key = flag.key.split(".")
        node = out
        for section in sections:
            node = node.setdefault(section, {})
        node[key] = value
    return out


# -- the configuration of a command line ---------------------------------------------------

def resolve(args: argparse.Namespace, base: RigConfig | None = None) -> RigConfig:
    """The configuration of a run (or a calibration): defaults (or ``base``), --config, the
    run flags."""
    from navctl.controller.config import load_config
    from navctl.controller.policy_files import table_of

    config = getattr(args, "config", None)
    resolved = load_config(Path(config) if config else None, overrides(args, RUN), keyed(RUN),
                           base=base.model_dump(mode="json", exclude_unset=True)
                           if base is not None else None)
    table_of(resolved.strategy.name)  # a policy table that does not load: exit 2, before a device
    return resolved


def resolve_study(args: argparse.Namespace) -> RigConfig:
    """The configuration of a study (simulate, optimize): defaults, --config, the study
    flags (and simulate's own: a command without one has no such attribute, which sets
    nothing)."""
    from navctl.controller.config import load_config

    config = getattr(args, "config", None)
    names = STUDY + SIMULATE
    return load_config(Path(config) if config else None, overrides(args, names),
                       keyed(names))


def show_config(args: argparse.Namespace) -> int:
    """``navctl config --show``: the resolved configuration as TOML."""
    from navctl.controller.config import to_toml
    from navctl.controller.output import EXIT_OK

    config = resolve(args)
    resolved = config.model_copy(update={"imaging": config.imaging_settings()})
    print(to_toml(resolved), end="")
    return EXIT_OK
