"""navctl's Python API: the commands, for notebooks and scripts.

Each function runs exactly what its command runs (the same parser, defaults, checks and
safety), with the flags' values as keyword arguments named after them in snake case with
their units (``--distance`` is ``distance_um``, ``--max-duration`` is ``max_duration_s``; see
:func:`settings_of`), and returns what the command prints with ``--json``, as objects. Bad
input raises :class:`~navctl.hardware.errors.ConfigError` (or ``InputFileError``), whose
message is the command's one line; an outcome (``fault``, ``lost``, ``aborted``, ...) is a
result, not an exception.

While a run or a study goes, SIGINT (Ctrl-C, a notebook's interrupt) and SIGTERM are recorded
and end it safely at the next safe point, with the light switched off and read back: the
result then says ``aborted``.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from navctl.controller import signals
from navctl.controller.commands.cli import build_parser
from navctl.controller.commands.settings import FLAGS
from navctl.controller.config import RigConfig
from navctl.controller.config import load_config as _load_config
from navctl.controller.live.events import StepCallback, Subscriber
from navctl.controller.live.loop import RunResult
from navctl.controller.live.steps import Step
from navctl.hardware.errors import ConfigError

#: Keyword arguments that are not value flags of the flag table, per command.
_EXTRA = {
    "run": {"record": "--record", "no_record": "--no-record", "note": "--note",
            "view": "--view", "pick_target": "--pick-target"},
    "simulate": {"scheduler": "--scheduler"},
    "replay": {"out": "--out"},
    "analyze": {"track": "--track"},
}


def settings_of(command: str) -> dict[str, str]:
    """{keyword: flag} that ``command``'s function takes (its flags, by their API names)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    options = {o for a in sub.choices[command]._actions for o in a.option_strings}
    names = {flag.api_name: flag.name for flag in FLAGS.values() if flag.name in options}
    return names | _EXTRA.get(command, {})


def _argv(command: str, settings: dict[str, Any]) -> list[str]:
    """The command line of ``settings`` (ConfigError naming an unknown keyword)."""
    known = settings_of(command)
    argv = [command]
    for name, value in settings.items():
        if value is None:
            continue
        if name not in known:
            raise ConfigError(f"navctl.{command}(): unknown setting {name!r}; choose from: "
                              f"{', '.join(sorted(known))}")
        flag = known[name]
        if value is True:
            argv.append(flag)
        elif value is False:
            continue
        elif isinstance(value, list | tuple):
            argv += [flag, *(_text(v) for v in value)]
        else:
            argv.append(f"{flag}={_text(value)}")
    return argv


def _text(value: Any) -> str:
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return str(value)


def _parse(argv: list[str]) -> Any:
    args = build_parser().parse_args(argv)
    args.console, args.guard = None, signals.installed()
    return args


@contextlib.contextmanager
def _guarded() -> Iterator[None]:
    """A signal guard for the call, unless one is installed (the console script's) or this
    is not the main thread (where no handler can be installed)."""
    if signals.installed() is not None or threading.current_thread() is not \
            threading.main_thread():
        yield
        return
    with signals.SignalGuard():
        yield


def run(strategy: str = "mindev", config: str | Path | RigConfig | None = None, *,
        on_step: Callable[[Step], Any] | Subscriber | None = None,
        **settings: Any) -> RunResult:
    """Steer the particle to the target: ``navctl run``.

    Parameters
    ----------
    strategy : str
        ``onoff``, ``linscl``, ``mindev``, ``always-on``, ``off`` or ``policy:NAME|FILE``.
    config : path or RigConfig, optional
        A rig.toml, or a configuration object (``navctl.load_config``); the settings below
        override it, as flags override the file.
    on_step : callable or Subscriber, optional
        Called with every tick's :class:`~navctl.controller.live.steps.Step` (a subscriber
        of the run: if it raises, it is logged once and dropped, and the run goes on).
    **settings
        The flags of ``navctl run`` by name: ``distance_um``, ``alpha0_deg``, ``seed``,
        ``max_duration_s``, ``period_s``, ``laser_port``, ``aod_port``, ``camera``,
        ``realtime``, ``record`` (True: ``[record] root``, or a folder), ``no_record``,
        ``note``, ``view`` (``"[HOST:]PORT"``), ``pick_target``.

    Returns
    -------
    RunResult
        ``.summary()`` is the ``navctl run --json`` object; ``.steps`` the typed steps
        (also ``.outcome``, ``.safe_off``, ``.devices``, ...).

    Examples
    --------
    >>> import navctl
    >>> result = navctl.run("onoff", distance_um=10, seed=1)
    >>> result.summary()["outcome"]
    'reached'
    """
    from navctl.controller.commands.run import execute

    base = config if isinstance(config, RigConfig) else None
    path = str(config) if config is not None and base is None else None
    args = _parse([*_argv("run", {"strategy": strategy, **settings}),
                   *(["--config", path] if path else [])])
    subscriber: list[Subscriber] = []
    if isinstance(on_step, Subscriber):
        subscriber.append(on_step)
    elif on_step is not None:
        subscriber.append(StepCallback(on_step))
    with _guarded():
        args.guard = signals.installed()
        result, _ = execute(args, subscriber, keep_steps=True, status_line=False, config=base)
    if result.usage_error is not None:
        raise ConfigError(result.usage_error)
    return result


def simulate(strategy: str, config: str | Path | None = None, **settings: Any
             ) -> list[dict[str, Any]]:
    """The ensemble study: ``navctl simulate``; one dict per condition (its ``--json`` row).

    Parameters
    ----------
    strategy : str
        As for :func:`run`.
    config : path, optional
        A rig.toml whose physics the study takes.
    **settings
        ``alpha0_deg`` and ``distance_um`` (a number or a list: a sweep), ``runs``, ``seed``,
        ``dt_s``, ``epsilon``, ``max_duration_s``, ``d_t_um2_s``, ``d_r_1_s``,
        ``v_max_um_s``, ``diameter_um``, ``scheduler``.

    Examples
    --------
    >>> rows = navctl.simulate("onoff", alpha0_deg=[32, 63], runs=100)
    >>> [row["alpha0_deg"] for row in rows]
    [32.0, 63.0]
    """
    from navctl.controller.commands.studies import study

    for sweep in ("alpha0_deg", "distance_um"):
        if sweep in settings and not isinstance(settings[sweep], list | tuple):
            settings[sweep] = [settings[sweep]]
    args = _parse([*_argv("simulate", {"strategy": strategy, **settings}),
                   *(["--config", str(config)] if config else [])])
    with _guarded():
        results, seed = study(args, progress=False)
    return [r.summary() | {"seed": seed} for r in results]


def replay(path: str | Path, **settings: Any) -> dict[str, Any]:
    """Re-detect a recording and redo its decisions: ``navctl replay``; its ``--json``
    object (``frames``, ``found``, ``S_um``, ``D_um``, ``T_s``, ``trajectory``, and for a run
    directory ``decisions``).

    ``settings``: ``pixel_size_um``, ``period_s``, ``relative_threshold``,
    ``fixed_threshold``, ``particle_diameter_px``, ``out`` (where to write; default beside
    the run)."""
    from navctl.controller.commands.replay import replayed

    args = _parse([*_argv("replay", settings), str(path)])
    with _guarded():
        return replayed(args).summary()


def analyze(path: str | Path, **settings: Any) -> list[dict[str, Any]]:
    """The particle in every frame of an image, a stack or a video: ``navctl analyze``; one
    dict per frame (its ``--json`` row), or with ``particles="all"`` (or N) one per particle
    per frame, with its ``id``. ``settings``: ``track``, ``particles``,
    ``relative_threshold``, ``fixed_threshold``, ``particle_diameter_px``."""
    from navctl.controller.commands.analyze import rows

    args = _parse([*_argv("analyze", settings), str(path)])
    with _guarded():
        return list(rows(args))


def load_config(path: str | Path | None = None, **settings: Any) -> RigConfig:
    """The configuration a run would use: defaults, then ``path`` (a rig.toml), then the
    settings of :func:`run` (``navctl config --show``)."""
    from navctl.controller.commands.settings import resolve

    if path is None and not settings:
        return _load_config(None)
    args = _parse([*_argv("run", settings), *(["--config", str(path)] if path else [])])
    return resolve(args)


__all__ = ["RunResult", "Step", "analyze", "load_config", "replay", "run", "settings_of",
           "simulate"]
