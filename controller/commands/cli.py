"""The ``navctl`` command line.

``navctl --strategy S ...`` is ``navctl run --strategy S ...``. Exit codes are in
:mod:`navctl.controller.output`. Each command's module is imported only when that command runs (the
parser names it as ``"module:function"``), so ``navctl --help`` and the argument checks load
no OpenCV, numba, matplotlib or pydantic.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import signal
import sys
from collections.abc import Sequence
from importlib import import_module
from typing import Any, NoReturn

from navctl.controller.live.signals import RunAborted, SignalGuard
from navctl.controller.logs import Console, write_traceback
from navctl.controller.output import (
    EXIT_FAILED,
    EXIT_OK,
    EXIT_SIGINT,
    EXIT_SIGTERM,
    EXIT_USAGE,
    UsageError,
)
from navctl.controller.policy_files import check_strategy_name
from navctl.hardware.errors import (
    ConfigError,
    HardwareError,
    InputFileError,
    NavctlError,
    PortError,
)
from navctl.strategies import NAMES

STRATEGY_HELP = f"one of: {', '.join(NAMES)}, or policy:NAME (shipped) | policy:FILE.json"

log = logging.getLogger("navctl")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")


# -- value checks shared by the sub-commands ------------------------------------------------

def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{what} must be a finite number, got {text!r}")
    return value


def number(text: str) -> float:
    """A finite number; its range is the config key's rule (see config_cmd.FLAGS)."""
    return _number(text, "the value")


def integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None


def strategy_name(text: str) -> str:
    try:
        return check_strategy_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def alpha0_deg(text: str) -> float:
    value = _number(text, "alpha0")
    if not 0.0 < value <= 180.0:
        raise argparse.ArgumentTypeError(f"alpha0 must be in (0, 180] degrees, got {text}")
    return value


def positive_seconds(text: str) -> float:
    value = _number(text, "a duration")
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a number of seconds > 0, got {text}")
    return value


def distance_um(text: str) -> float:
    value = _number(text, "distance")
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"distance must be a number of µm > 0, got {text}")
    return value


def nonnegative(text: str) -> float:
    value = _number(text, "the value")
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text}")
    return value


def count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text}")
    return value


def seed_value(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        message = f"seed must be a whole number >= 0, got {text!r}"
        raise argparse.ArgumentTypeError(message) from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"seed must be a whole number >= 0, got {text}")
    return value


# -- sub-commands ----------------------------------------------------------------------------

def _add_study_flags(p: argparse.ArgumentParser) -> None:
    """The flags that set a study's physics (their config keys: STUDY_FLAGS), its seed and
    where it runs."""
    p.add_argument("--config", metavar="FILE", help="a rig.toml: its [sim] physics, "
                   "calibration, strategy.v_max_um_s, target.diameter_um, loop.period_s and "
                   "loop.max_duration_s are the study's (the flags win)")
    p.add_argument("--seed", type=seed_value, help="random seed (default 0)")
    p.add_argument("--dt", type=number, metavar="S",
                   help="sampling period in s, 0.01 to 60 (default 0.5)")
    p.add_argument("--epsilon", type=number, metavar="E",
                   help="rotation-control factor: D_R* = E D_R while v = 0 (default 1)")
    p.add_argument("--max-duration", type=number, metavar="S",
                   help="time limit of a run in s, at most a week (default 21600, six hours)")
    p.add_argument("--d-t", type=number, metavar="UM2_S",
                   help="translational diffusion in µm²/s (default 0.027)")
    p.add_argument("--d-r", type=number, metavar="1_S",
                   help="rotational diffusion in 1/s (default 1/120)")
    p.add_argument("--v-max", type=number, metavar="UM_S",
                   help="the speed at full propulsion in µm/s (default 0.2)")
    p.add_argument("--target-diameter", type=number, metavar="UM",
                   help="diameter of the target circle in µm (default 4.2)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="run on Dask: tcp://HOST:PORT of a scheduler, or local:N for N local "
                   "worker processes (needs navctl[cluster]; default: in this process)")


def _add_simulate(sub: Any) -> None:
    p = sub.add_parser(
        "simulate", help="run the vectorised ensemble (the paper's simulation study)",
        description="Simulate many independent runs per condition. Lists given to --alpha0 and "
        "--distance make a sweep: one condition per (alpha0, distance) pair. Every condition "
        "at one distance sees the same noise (common random numbers).",
    )
    p.add_argument("--strategy", type=strategy_name, required=True, help=STRATEGY_HELP)
    p.add_argument("--alpha0", type=alpha0_deg, nargs="+", default=[63.0], metavar="DEG",
                   help="OnOff/LinScl cone half-angle in degrees, (0, 180] (default 63)")
    p.add_argument("--distance", type=distance_um, nargs="+", default=[30.0], metavar="UM",
                   help="start-to-target distance l in µm (default 30)")
    p.add_argument("--runs", type=count, default=600, help="runs per condition (default 600)")
    _add_study_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON line per condition")
    p.set_defaults(command="navctl.controller.commands.studies:simulate")


def _add_optimize(sub: Any) -> None:
    p = sub.add_parser(
        "optimize", help="find the policy table that minimises T + W_d D + W_e E",
        description="Search a family of policy tables with the cross-entropy method, every "
        "candidate evaluated by the ensemble on the same noise, for the table that minimises "
        "mean(T_s + W_d D_um + W_e E_J_mm2) over the distances (a run that does not arrive "
        "counts T as the time limit). The winner is evaluated again on fresh seeds and written "
        "as a navctl-policy/1 file with its provenance.")
    p.add_argument("--distance", type=distance_um, nargs="+", default=[30.0], metavar="UM",
                   help="the distances l in µm to optimise over (default 30)")
    p.add_argument("--weight-d", type=number, default=0.0, metavar="W",
                   help="seconds that one µm of D is worth, >= 0 (default 0: fastest)")
    p.add_argument("--weight-e", type=number, default=0.0, metavar="W",
                   help="seconds that one J/mm² of E is worth, >= 0 (default 0)")
    p.add_argument("--runs", type=count, default=400,
                   help="runs per distance and candidate (default 400; the winner is "
                   "evaluated again on 3x as many fresh runs)")
    p.add_argument("--budget-s", type=number, default=300.0, metavar="S",
                   help="the search's budget: simulated particle-steps worth S seconds at a "
                   "fixed nominal rate, so that a seed gives the same policy on any machine "
                   "(default 300)")
    p.add_argument("--start", type=strategy_name, metavar="STRATEGY",
                   help="the starting point: policy:NAME|FILE of the same family (default: "
                   "OnOff 63 written in the family)")
    p.add_argument("--name", metavar="NAME", help="the table's name (default: from the file)")
    p.add_argument("--out", metavar="FILE", default="policy.json",
                   help="the policy file to write (default ./policy.json)")
    p.add_argument("--method", choices=("cem", "dp"), default="cem",
                   help="cem: the cross-entropy search over the cone family (default); dp: "
                   "value iteration of the Bellman equation on (distance, alpha, tilt), for T "
                   "and W_e E (not --weight-d), on refined grids; --runs then counts the "
                   "fresh runs that measure the table (--budget-s, --start do not apply)")
    _add_study_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.set_defaults(command="navctl.controller.commands.studies:optimize")


def fraction(text: str) -> float:
    value = _number(text, "the fraction")
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a fraction in (0, 1), got {text}")
    return value


def positive(text: str) -> float:
    value = _number(text, "the value")
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text}")
    return value


def _add_imaging_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--threshold", type=fraction, metavar="F",
                   help="particle pixels are darker than F times the background (default 0.7)")
    p.add_argument("--fixed-threshold", type=positive, metavar="DN",
                   help="particle pixels are darker than this grey level instead")
    p.add_argument("--diameter-px", type=positive, metavar="PX",
                   help="expected particle diameter in pixels (default 13.8)")


def _add_analyze(sub: Any) -> None:
    p = sub.add_parser(
        "analyze", help="detect the particle in every frame of an image, TIFF, folder or video",
        description="Find the particle and its orientation in every frame of PATH (an image, "
        "a multi-page TIFF, a folder of images, or a video OpenCV can read). Axes: x = column, "
        "y = row, origin at the centre of pixel (0, 0); phi = atan2(py, px) in degrees.",
    )
    p.add_argument("path", metavar="PATH")
    _add_imaging_flags(p)
    p.add_argument("--track", action="store_true",
                   help="follow one particle from frame to frame (a window around the last "
                   "position; the nearest particle when there are several)")
    p.add_argument("--json", action="store_true", help="print one JSON line per frame")
    p.set_defaults(command="navctl.controller.commands.analyze:main")


def _add_run_flags(p: argparse.ArgumentParser, for_run: bool = True,
                   steering: bool = True) -> None:
    """The flags of a run; without ``steering`` (a calibration) only those of the rig."""
    p.add_argument("--config", metavar="FILE", help="a rig.toml (see rig.example.toml)")
    if steering:
        p.add_argument("--strategy", type=strategy_name, help=STRATEGY_HELP)
        p.add_argument("--alpha0", type=number, metavar="DEG",
                       help="cone half-angle in degrees, (0, 180]; MinDev uses it for its "
                       "OnOff case, off and always-on ignore it (default 63)")
        p.add_argument("--distance", type=number, metavar="UM",
                       help="target distance from the start in µm (default 30)")
    p.add_argument("--laser-port", metavar="URL",
                   help="the laser's serial port (a device path or pyserial URL); given, the "
                   "laser is real, else simulated")
    p.add_argument("--aod-port", metavar="URL", help="the AOD driver's serial port, likewise")
    p.add_argument("--camera", metavar="SOURCE",
                   help="sim | opencv:N | a recording to play as if live (default sim)")
    if steering:
        p.add_argument("--max-duration", type=number, metavar="S",
                       help="time limit in s, at most a week (default 21600)")
    p.add_argument("--period", type=number, metavar="S",
                   help="sampling period in s, 0.01 to 60 (default 0.5)")
    p.add_argument("--seed", type=integer, help="seed of the simulated rig (default 0)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the simulated rig at the period (default: virtual time)")
    if for_run:
        p.add_argument("--record", metavar="DIR",
                       help="record the run in a new run directory inside DIR")
        p.add_argument("--view", metavar="[HOST:]PORT",
                       help="serve a live view of the run in the browser (HOST defaults to "
                       "127.0.0.1, PORT 0 picks a free one); the run keeps real time")
        p.add_argument("--pick-target", action="store_true",
                       help="with --view: wait, light off, until the target (or a path of "
                       "waypoints) is clicked on the image")
        p.add_argument("--json", action="store_true", help="print one JSON object at the end")


def _add_run(sub: Any) -> None:
    p = sub.add_parser(
        "run", help="steer the particle to the target (the default command)",
        description="Run the closed loop: every period grab a frame, find the particle and its "
        "orientation, ask the strategy for the speed and set the laser intensity. With no "
        "hardware configured it runs the simulated rig in virtual time.")
    _add_run_flags(p)
    p.set_defaults(command="navctl.controller.commands.run:main")


def _add_config(sub: Any) -> None:
    p = sub.add_parser("config", help="print the resolved configuration",
                       description="Print the configuration a run would use (defaults, then "
                       "--config FILE, then the flags) as TOML.")
    p.add_argument("--show", action="store_true", help="print the resolved config (default)")
    _add_run_flags(p, for_run=False)
    p.set_defaults(command="navctl.controller.commands.config:show_config")


def _add_replay(sub: Any) -> None:
    p = sub.add_parser(
        "replay", help="re-detect a recording and rebuild its trajectory and figures of merit",
        description="PATH is a navctl run directory, a multi-page TIFF, a folder of images or "
        "a video. Re-detects every frame (with the recorded or the given imaging settings), "
        "writes trajectory.csv and summary.json, and for a run directory redoes every "
        "decision and compares it with the recorded one.")
    p.add_argument("path", metavar="PATH")
    p.add_argument("--pixel-size-um", type=positive, metavar="X",
                   help="µm per pixel of a foreign recording (default: the config's)")
    p.add_argument("--period", type=positive_seconds, metavar="S",
                   help="frame interval of a foreign recording (default: the video's frame "
                   "rate, else the config's period)")
    _add_imaging_flags(p)
    p.add_argument("--config", metavar="FILE", help="defaults for foreign recordings")
    p.add_argument("--out", metavar="DIR", help="where to write (default: RUN/replay, or "
                   "./NAME-replay for a foreign recording; -2, -3, ... rather than over an "
                   "earlier replay)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(command="navctl.controller.commands.replay:main")


def _add_plot(sub: Any) -> None:
    p = sub.add_parser(
        "plot", help="draw PNG figures of a run, a replay, or a simulate sweep",
        description="PATH is a run directory (the trajectory coloured by time, with the start, "
        "the direct path and the target to scale; the distance, the angle to the target and "
        "the duty cycle over time), a replay's trajectory.csv, a calibration file, or a file "
        "of navctl simulate --json lines (figure-of-merit curves, fingerprints).")
    p.add_argument("path", metavar="PATH")
    p.add_argument("--out", metavar="DIR", help="where to write the PNGs")
    p.set_defaults(command="navctl.controller.commands.replay:plot")


def _add_calibrate(sub: Any) -> None:
    from navctl.controller.calibration_files import DEFAULT_DWELL_S, DEFAULT_INTENSITIES

    p = sub.add_parser("calibrate", help="measure the rig's propulsion v(I) or orientation |p|",
                       description="Calibration workflows whose results navctl run uses.")
    kinds = p.add_subparsers(title="what", metavar="WHAT", parser_class=_Parser)
    prop = kinds.add_parser(
        "propulsion", help="step the intensity, measure the speed, fit v = k (I - I_th)",
        description="Steps the intensity through a list of levels, tracks the particle at each "
        "for DWELL seconds, estimates its speed from the displacement along p, and fits "
        "v = k (I - I_th). Writes a calibration file that navctl run reads "
        "(propulsion_calibration = FILE in rig.toml).")
    prop.add_argument("--intensities", type=nonnegative, nargs="+", metavar="W_MM2",
                      default=list(DEFAULT_INTENSITIES), help="levels in W/mm² (default "
                      f"{' '.join(f'{i:g}' for i in DEFAULT_INTENSITIES)})")
    prop.add_argument("--dwell", type=positive_seconds, default=DEFAULT_DWELL_S, metavar="S",
                      help=f"time at each level, after 5 s to settle (default {DEFAULT_DWELL_S:g})")
    prop.add_argument("--out", metavar="FILE", default="propulsion-calibration.json",
                      help="the calibration file to write (default ./propulsion-calibration.json)")
    _add_run_flags(prop, for_run=False, steering=False)
    prop.add_argument("--json", action="store_true", help="print one JSON object")
    prop.set_defaults(command="navctl.controller.commands.calibrate:propulsion")
    orient = kinds.add_parser(
        "orientation", help="in-plane |p|, speed versus |p|, p against the motion",
        description="From a run directory (or a recording): the |p| in px of an in-plane "
        "particle (loop.in_plane_p_px), the speed along p against |p|, and the angle between "
        "p and the displacement for active and passive steps.")
    orient.add_argument("path", metavar="RUN_DIR|VIDEO")
    orient.add_argument("--pixel-size-um", type=positive, metavar="X")
    orient.add_argument("--period", type=positive_seconds, metavar="S")
    orient.add_argument("--config", metavar="FILE")
    orient.add_argument("--out", metavar="FILE", default="orientation-calibration.json")
    orient.add_argument("--json", action="store_true", help="print one JSON object")
    orient.set_defaults(command="navctl.controller.commands.calibrate:orientation")


def _add_view(sub: Any) -> None:
    p = sub.add_parser(
        "view", help="serve the live view's page for a recorded run, with a time slider",
        description="Serve the page of navctl run --view for a recorded run directory: its "
        "frames, detections and decisions tick by tick, with a time slider and no control "
        "that touches a device. Serves until Ctrl-C.")
    p.add_argument("path", metavar="RUN_DIR")
    p.add_argument("--view", metavar="[HOST:]PORT", default="0",
                   help="where to serve (default: a free port on 127.0.0.1)")
    p.set_defaults(command="navctl.controller.commands.view:main")


def _add_warmup(sub: Any) -> None:
    p = sub.add_parser(
        "warmup", help="compile navctl's kernels now (the first command otherwise does it)",
        description="Compile, or load from numba's cache, the ensemble kernel, the imaging "
        "kernels and the renderer's kernel, so that the first run or simulation starts at once. "
        "The compiled code is cached beside the installed sources.")
    p.set_defaults(command="navctl.controller.commands.warmup:main")


class _Version(argparse.Action):
    """``--version``: the installed version, looked up only when asked for."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="print navctl's version and exit")

    def __call__(self, parser: argparse.ArgumentParser, *args: Any) -> None:
        from importlib.metadata import PackageNotFoundError, version

        try:
            text = version("navctl")
        except PackageNotFoundError:
            text = "unknown (not installed)"
        print(f"navctl {text}")
        parser.exit()


def build_parser() -> _Parser:
    parser = _Parser(
        prog="navctl",
        description="Closed-loop navigation of a light-driven Janus microswimmer. "
        "`navctl --strategy S` is `navctl run --strategy S`.",
    )
    parser.add_argument("--version", action=_Version)
    parser.add_argument("--debug", action="store_true",
                        help="log everything, tracebacks included, to stderr (any command)")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=_Parser)
    _add_run(sub)
    _add_simulate(sub)
    _add_optimize(sub)
    _add_analyze(sub)
    _add_replay(sub)
    _add_plot(sub)
    _add_calibrate(sub)
    _add_config(sub)
    _add_view(sub)
    _add_warmup(sub)
    return parser


def _commands(parser: _Parser) -> set[str]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return set(action.choices)
    return set()


def main(argv: Sequence[str] | None = None, guard: SignalGuard | None = None) -> int:
    """Run one command; returns the exit code. ``guard``: the console script's signal guard,
    installed before anything was imported (else one is installed here)."""
    with contextlib.ExitStack() as stack:
        guard = guard or stack.enter_context(SignalGuard())
        code = _main(list(sys.argv[1:] if argv is None else argv), guard)
        if guard.received is not None:  # a signal that arrived late still says it stopped
            return EXIT_SIGTERM if guard.received == signal.SIGTERM else EXIT_SIGINT
        return code


def _main(args_list: list[str], guard: SignalGuard) -> int:
    debug = "--debug" in args_list  # before parsing: a bad flag's error is logged too
    args_list = [a for a in args_list if a != "--debug"]
    console = Console(debug)
    try:
        parser = build_parser()
        if args_list and args_list[0] not in _commands(parser) and args_list[0] not in (
                "-h", "--help", "--version"):
            args_list.insert(0, "run")
        args = parser.parse_args(args_list)
        if not hasattr(args, "command"):
            parser.print_help()
            return EXIT_OK
        args.console, args.guard = console, guard
        module, function = args.command.split(":")
        return int(getattr(import_module(module), function)(args))
    except RunAborted as exc:  # outside a run (a run turns it into its outcome)
        guard.shielded = True
        print(f"navctl: interrupted by {exc}", file=sys.stderr)
        return EXIT_SIGTERM if exc.signum == signal.SIGTERM else EXIT_SIGINT
    except BrokenPipeError:  # the reader went away (navctl analyze ... | head): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that flushing at exit does not fail again
        return EXIT_OK
    except (ConfigError, InputFileError, PortError) as exc:
        return _fail(exc, EXIT_USAGE, debug)
    except (HardwareError, NavctlError) as exc:
        return _fail(exc, EXIT_FAILED, debug)
    except SystemExit as exc:  # --help, --version
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
    except Exception as exc:  # a bug: one line, and where its traceback went
        if debug:
            log.exception("internal error")
            where = "above"
        else:
            where = str(write_traceback(exc))
        print(f"navctl: internal error (a bug): {type(exc).__name__}: {exc} "
              f"(the traceback is {'above' if debug else 'in ' + where})", file=sys.stderr)
        return EXIT_FAILED
    finally:
        console.close()


def _fail(exc: BaseException, code: int, debug: bool = False) -> int:
    if debug:
        log.error("%s", exc, exc_info=exc)
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    print(text if text.startswith("navctl") else f"navctl: error: {text}", file=sys.stderr)
    return code
