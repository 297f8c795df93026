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
from typing import Any

from navctl.controller import signals
from navctl.controller.commands.settings import IMAGING, RUN, STEERING, STUDY, add
from navctl.controller.logs import Console, write_traceback
from navctl.controller.output import (
    EXIT_FAILED,
    EXIT_OK,
    EXIT_SIGINT,
    EXIT_SIGTERM,
    EXIT_USAGE,
    OneLineParser,
    add_figure_flags,
    one_line,
)
from navctl.controller.signals import RunAborted, SignalGuard
from navctl.hardware.errors import (
    ConfigError,
    HardwareError,
    InputFileError,
    NavctlError,
    PortError,
)

log = logging.getLogger("navctl")




# -- sub-commands ----------------------------------------------------------------------------

def _add_study_flags(p: argparse.ArgumentParser) -> None:
    """The flags that set a study's physics (their config keys: flags.STUDY), its seed and
    where it runs."""
    p.add_argument("--config", metavar="FILE", help="a rig.toml: its [sim] physics, "
                   "calibration, strategy.v_max_um_s, target.diameter_um, loop.period_s and "
                   "loop.max_duration_s are the study's (the flags win)")
    for name in STUDY:
        add(p, name)
    p.add_argument("--scheduler", metavar="ADDR",
                   help="run on Dask: tcp://HOST:PORT of a scheduler, or local:N for N local "
                   "worker processes, at most one per core (needs navctl[cluster]; default: "
                   "in this process)")


def _add_simulate(sub: Any) -> None:
    p = sub.add_parser(
        "simulate", help="run the vectorised ensemble (the paper's simulation study)",
        description="Simulate many independent runs per condition. Lists given to --alpha0 and "
        "--distance make a sweep: one condition per (alpha0, distance) pair. Every condition "
        "at one distance sees the same noise (common random numbers).",
    )
    add(p, "--strategy", required=True)
    add(p, "--alpha0s", option="--alpha0", dest="alpha0", default=[63.0])
    add(p, "--distances", option="--distance", dest="distance", default=[30.0])
    add(p, "--runs", default=600)
    add(p, "--particles")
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
    add(p, "--distances", option="--distance", dest="distance", default=[30.0],
        help="the distances l in µm to optimise over")
    add(p, "--weight-d", default=0.0)
    add(p, "--weight-e", default=0.0)
    add(p, "--runs", default=400, help="runs per distance and candidate (the winner is "
        "evaluated again on 3x as many fresh runs)")
    add(p, "--budget-s", default=300.0)
    add(p, "--start", help="the starting point: policy:NAME|FILE of the same family "
        "(default: OnOff 63 written in the family)")
    p.add_argument("--name", metavar="NAME", help="the table's name (default: from the file)")
    p.add_argument("--out", metavar="FILE", default="policy.json",
                   help="the policy file to write (default ./policy.json); an existing file "
                   "is replaced only if it is a policy table")
    p.add_argument("--force", action="store_true",
                   help="replace --out even if it is not a policy table")
    p.add_argument("--method", choices=("cem", "dp"), default="cem",
                   help="cem: the cross-entropy search over the cone family (default); dp: "
                   "value iteration of the Bellman equation on (distance, alpha, tilt), for T "
                   "and W_e E, on refined grids, or with --weight-d (one --distance) on "
                   "(progress, offset, heading, tilt) for T + lambda sum y^2 dt; --runs then "
                   "counts the fresh runs that measure the table (--budget-s, --start do not "
                   "apply)")
    _add_study_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.set_defaults(command="navctl.controller.commands.studies:optimize")


def _add_imaging_flags(p: argparse.ArgumentParser) -> None:
    for name in IMAGING:
        add(p, name)


def _add_analyze(sub: Any) -> None:
    p = sub.add_parser(
        "analyze", help="detect the particle in every frame of an image, TIFF, folder or video",
        description="Find the particle and its orientation in every frame of PATH (an image, "
        "a multi-page TIFF, a folder of images, a video OpenCV can read, or a navctl run), or "
        "with --particles every particle, each with an id kept from frame to frame. Axes: "
        "x = column, y = row, origin at the centre of pixel (0, 0); phi = atan2(py, px) in "
        "degrees.",
    )
    p.add_argument("path", metavar="PATH")
    _add_imaging_flags(p)
    p.add_argument("--track", action="store_true",
                   help="follow one particle from frame to frame (a window around the last "
                   "position; the nearest particle when there are several)")
    add(p, "analyze --particles")
    p.add_argument("--json", action="store_true",
                   help="print one JSON line per frame (per particle per frame with "
                   "--particles)")
    p.set_defaults(command="navctl.controller.commands.analyze:main")


def _add_run_flags(p: argparse.ArgumentParser, for_run: bool = True,
                   steering: bool = True) -> None:
    """The flags of a run; without ``steering`` (a calibration) only those of the rig."""
    p.add_argument("--config", metavar="FILE", help="a rig.toml (see rig.example.toml)")
    for name in RUN:
        if steering or name not in STEERING:
            add(p, name)
    if for_run:
        record = p.add_mutually_exclusive_group()
        record.add_argument("--record", metavar="DIR", nargs="?", const="",
                            help="record the run in a new run directory inside DIR (alone: "
                            "inside [record] root, default runs/); a run with a real device "
                            "records there by default")
        record.add_argument("--no-record", action="store_true",
                            help="do not record, not even a run with real devices (the "
                            "summary says so)")
        p.add_argument("--note", type=_note, metavar="TEXT",
                       help="a note kept with the run: run.json, the frames' metadata, the "
                       "summary (besides the [experiment] table)")
        p.add_argument("--view", metavar="[HOST:]PORT",
                       help="serve a live view of the run in the browser (HOST defaults to "
                       "127.0.0.1, PORT 0 picks a free one); the run keeps real time")
        p.add_argument("--pick-target", action="store_true",
                       help="with --view: wait, light off, until the target (or a path of "
                       "waypoints; with --particles: a particle, then its target, for each) "
                       "is clicked on the image")
        p.add_argument("--json", action="store_true", help="print one JSON object at the end")


def _add_run(sub: Any) -> None:
    p = sub.add_parser(
        "run", help="steer the particle to the target (the default command)",
        description="Run the closed loop: every period grab a frame, find the particle and its "
        "orientation, ask the strategy for the speed and set the laser intensity. With no "
        "hardware configured it runs the simulated rig in virtual time.")
    _add_run_flags(p)
    p.set_defaults(command="navctl.controller.commands.run:main")


def _add_campaign(sub: Any) -> None:
    p = sub.add_parser(
        "campaign", help="collect a condition's statistics at the rig: legs until R are "
        "complete, beside the simulation's prediction",
        description="Steer particles leg after leg at one distance (each particle's next "
        "target l ahead of where it points, clear of the others), session after session, "
        "until --runs legs are complete; every leg is kept the moment it ends, so --resume "
        "DIR continues after a stop or a crash. The result sets T and D beside the ensemble's "
        "prediction for the same physics, in standard errors (z).")
    p.add_argument("--config", metavar="FILE", help="a rig.toml (see rig.example.toml)")
    for name in RUN:
        add(p, name)
    add(p, "--runs", help="legs to collect")
    p.add_argument("--record", metavar="DIR", nargs="?", const="",
                   help="the campaign's directory (new or empty; else a new campaign folder "
                   "inside it; alone: inside [record] root)")
    p.add_argument("--resume", metavar="DIR",
                   help="continue the campaign in DIR (its settings are kept)")
    p.add_argument("--note", type=_note, metavar="TEXT",
                   help="a note kept with every session")
    p.add_argument("--view", metavar="[HOST:]PORT",
                   help="serve a live view of the campaign (every particle, its id, target "
                   "and the legs so far; Stop ends it as Ctrl-C does); the sessions keep real "
                   "time")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.set_defaults(command="navctl.controller.commands.run:campaign_main")


def _add_config(sub: Any) -> None:
    p = sub.add_parser("config", help="print the resolved configuration",
                       description="Print the configuration a run would use (defaults, then "
                       "--config FILE, then the flags) as TOML.")
    p.add_argument("--show", action="store_true", help="print the resolved config (default)")
    _add_run_flags(p, for_run=False)
    p.set_defaults(command="navctl.controller.commands.settings:show_config")


def _add_replay(sub: Any) -> None:
    p = sub.add_parser(
        "replay", help="re-detect a recording and rebuild its trajectory and figures of merit",
        description="PATH is a navctl run directory, a multi-page TIFF, a folder of images or "
        "a video. Re-detects every frame (with the recorded or the given imaging settings), "
        "writes trajectory.csv and summary.json, and for a run directory redoes every "
        "decision and compares it with the recorded one.")
    p.add_argument("path", metavar="PATH")
    add(p, "--pixel-size-um")
    add(p, "--period", help="frame interval of a foreign recording (default: the video's "
        "frame rate, else the config's period)")
    _add_imaging_flags(p)
    p.add_argument("--config", metavar="FILE", help="defaults for foreign recordings")
    p.add_argument("--out", metavar="DIR", help="where to write (default: RUN/replay, or "
                   "./NAME-replay for a foreign recording; -2, -3, ... rather than over an "
                   "earlier replay)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(command="navctl.controller.commands.replay:main")


def _add_export(sub: Any) -> None:
    p = sub.add_parser(
        "export", help="a run's frames as OME-TIFF or OME-Zarr (a run of any navctl)",
        description="Write the frames of a run directory (an earlier navctl's one TIFF a tick, "
        "or OME-TIFF files) as OME-TIFF (a run directory like today's, steps naming their "
        "frames) or OME-Zarr (an NGFF image with the pixel size and the period; frame times "
        "and crop offsets in its attributes), for napari, Fiji and bioio.")
    p.add_argument("path", metavar="RUN_DIR")
    p.add_argument("--to", required=True, choices=("ome-tiff", "ome-zarr"),
                   help="the format to write")
    p.add_argument("out", metavar="OUT", help="a new folder (ome-tiff) or store (ome-zarr)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(command="navctl.controller.commands.replay:export")


def _add_plot(sub: Any) -> None:

    p = sub.add_parser(
        "plot", help="draw figures (PNG, PDF or SVG) of a run, a replay, or a simulate sweep",
        description="PATH is a run directory (the trajectory coloured by time, with the start, "
        "the direct path and the target to scale; the distance, the angle to the target and "
        "the duty cycle over time), a replay's trajectory.csv, a calibration file, or a file "
        "of navctl simulate --json lines (figure-of-merit curves, fingerprints).")
    p.add_argument("path", metavar="PATH")
    p.add_argument("--out", metavar="DIR", help="where to write the figures (default: beside "
                   "PATH, or PATH/plots for a run directory)")
    add_figure_flags(p)
    p.set_defaults(command="navctl.controller.commands.plot:main")


def _add_calibrate(sub: Any) -> None:
    from navctl.controller.calibration_files import (
        DEFAULT_AOD_POINTS,
        DEFAULT_AOD_POWER_W,
        DEFAULT_AOD_RANGE_MHZ,
        DEFAULT_DWELL_S,
        DEFAULT_INTENSITIES,
    )

    p = sub.add_parser("calibrate", help="measure the rig's propulsion v(I), orientation |p| "
                       "or AOD map",
                       description="Calibration workflows whose results navctl run uses.")
    kinds = p.add_subparsers(title="what", metavar="WHAT", parser_class=OneLineParser)
    prop = kinds.add_parser(
        "propulsion", help="step the intensity, measure the speed, fit v = k (I - I_th)",
        description="Steps the intensity through a list of levels, tracks the particle at each "
        "for DWELL seconds, estimates its speed from the displacement along p, and fits "
        "v = k (I - I_th). Writes a calibration file that navctl run reads "
        "(propulsion_calibration = FILE in rig.toml).")
    add(prop, "--intensities", default=list(DEFAULT_INTENSITIES))
    add(prop, "--dwell", default=DEFAULT_DWELL_S)
    prop.add_argument("--out", metavar="FILE", default="propulsion-calibration.json",
                      help="the calibration file to write (default ./propulsion-calibration.json)")
    prop.add_argument("--force", action="store_true",
                      help="replace --out even if it is not a navctl calibration file")
    _add_run_flags(prop, for_run=False, steering=False)
    prop.add_argument("--record", metavar="DIR", help="record the calibration as a run is "
                      "recorded: a run directory inside DIR (replay re-detects its frames)")
    prop.add_argument("--view", metavar="[HOST:]PORT", help="serve the live view of the "
                      "calibration (the level in progress, the particle, the light); real time")
    prop.add_argument("--json", action="store_true", help="print one JSON object")
    prop.set_defaults(command="navctl.controller.commands.calibrate:propulsion")
    orient = kinds.add_parser(
        "orientation", help="in-plane |p|, speed versus |p|, p against the motion",
        description="From a run directory (or a recording): the |p| in px of an in-plane "
        "particle (loop.in_plane_p_px), the speed along p against |p|, and the angle between "
        "p and the displacement for active and passive steps.")
    orient.add_argument("path", metavar="RUN_DIR|VIDEO")
    add(orient, "--pixel-size-um")
    add(orient, "--period", help="frame interval of a recording (default: the video's frame "
        "rate, else the config's period)")
    orient.add_argument("--config", metavar="FILE")
    orient.add_argument("--out", metavar="FILE", default="orientation-calibration.json",
                        help="the calibration file to write (default "
                        "./orientation-calibration.json)")
    orient.add_argument("--force", action="store_true",
                        help="replace --out even if it is not a navctl calibration file")
    orient.add_argument("--json", action="store_true", help="print one JSON object")
    orient.set_defaults(command="navctl.controller.commands.calibrate:orientation")
    aod = kinds.add_parser(
        "aod", help="image the beam spot at a grid of frequencies, fit frequency -> px",
        description="Images the beam spot at a grid of AOD frequencies (channel 1 deflects in "
        "x, channel 2 in y), the laser at a low power: at each point a dark frame and a lit "
        "one, the spot the bright blob of their difference. Fits the affine map from the two "
        "frequencies to image px and writes it with its residual (px rms), for spot mode. On "
        "the simulated rig the camera shows the spot. Ends with RF and the laser off, read "
        "back.")
    add(aod, "--fx", default=list(DEFAULT_AOD_RANGE_MHZ))
    add(aod, "--fy", default=list(DEFAULT_AOD_RANGE_MHZ))
    add(aod, "--grid", default=DEFAULT_AOD_POINTS)
    add(aod, "--power-w", default=DEFAULT_AOD_POWER_W)
    add(aod, "--settle", default=0.2)
    aod.add_argument("--out", metavar="FILE", default="aod-calibration.json",
                     help="the calibration file to write (default ./aod-calibration.json)")
    aod.add_argument("--force", action="store_true",
                     help="replace --out even if it is not a navctl calibration file")
    _add_run_flags(aod, for_run=False, steering=False)
    aod.add_argument("--json", action="store_true", help="print one JSON object")
    aod.set_defaults(command="navctl.controller.commands.calibrate:aod")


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


def _add_check(sub: Any) -> None:
    p = sub.add_parser(
        "check", help="bring a rig up: identify each device, read it, switch it off, read back",
        description="Open every device the config and the flags name (one without a port is "
        "the simulated one, and says so), identify it, read its state, switch it off and read "
        "it back. --dry-run S then grabs frames for S seconds with the light at the "
        "threshold intensity (lit, not driven) and reports the frame rate, the frames dropped "
        "and how often the particle was found. Exit 0 when every device answered and ended "
        "off, 1 otherwise.")
    p.add_argument("--config", metavar="FILE", help="a rig.toml (see rig.example.toml)")
    for name in ("--laser-port", "--aod-port", "--camera", "--seed"):
        add(p, name)
    p.add_argument("--dry-run", type=_seconds, metavar="S",
                   help="grab frames for S seconds, light at the threshold (0 < S <= 3600)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(command="navctl.controller.commands.check:check")


def _note(text: str) -> str:
    if len(text) > 2000 or not text.isprintable():
        raise argparse.ArgumentTypeError(f"{text[:40]!r}: must be one line of at most 2000 "
                                         "printable characters")
    return text


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= 3600:
        raise argparse.ArgumentTypeError(f"{text!r}: must be seconds in (0, 3600]")
    return value


def _add_warmup(sub: Any) -> None:
    p = sub.add_parser(
        "warmup", help="compile navctl's kernels now (the first command otherwise does it)",
        description="Compile, or load from numba's cache, the ensemble kernel, the imaging "
        "kernels and the renderer's kernel, so that the first run or simulation starts at once. "
        "The compiled code is cached beside the installed sources.")
    p.set_defaults(command="navctl.controller.commands.check:warmup")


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


def build_parser() -> OneLineParser:
    parser = OneLineParser(
        prog="navctl",
        description="Closed-loop navigation of a light-driven Janus microswimmer. "
        "`navctl --strategy S` is `navctl run --strategy S`.",
    )
    parser.add_argument("--version", action=_Version)
    parser.add_argument("--debug", action="store_true",
                        help="log everything, tracebacks included, to stderr (any command)")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=OneLineParser)
    _add_run(sub)
    _add_campaign(sub)
    _add_simulate(sub)
    _add_optimize(sub)
    _add_analyze(sub)
    _add_replay(sub)
    _add_export(sub)
    _add_plot(sub)
    _add_calibrate(sub)
    _add_config(sub)
    _add_view(sub)
    _add_check(sub)
    _add_warmup(sub)
    return parser


def _commands(parser: OneLineParser) -> set[str]:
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
        signals.check()  # a safe point: a signal during the imports and the parsing
        if not hasattr(args, "command"):
            parser.print_help()
            return EXIT_OK
        args.console, args.guard = console, guard
        module, function = args.command.split(":")
        return int(getattr(import_module(module), function)(args))
    except RunAborted as exc:  # outside a run (a run turns it into its outcome)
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
    text = one_line(str(exc)) if str(exc) else type(exc).__name__
    print(text if text.startswith("navctl") else f"navctl: error: {text}", file=sys.stderr)
    return code
