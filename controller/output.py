"""What every command prints and returns: exit codes, JSON on stdout, one-line errors.

Exit codes (docs/running.md): 0 success (or a run that ended reached/timeout), 1 a run that ended in
fault or lost, 2 bad usage or bad input (one line on stderr naming the value and what is
allowed, no traceback), 130 SIGINT (and Stop in the live view), 143 SIGTERM.

This module imports nothing heavy, so that ``navctl --help`` and the commands' argument
checks start at once.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import stat
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from navctl.hardware.errors import ConfigError

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_SIGINT, EXIT_SIGTERM = 0, 1, 2, 130, 143


class UsageError(ConfigError):
    """A command-line value is not allowed (exit 2)."""


#: The longest a value is quoted in an error line (longer ones are cut, their length said).
QUOTED_MAX_CHARS = 80
#: The longest an error line is (beyond it, its middle is cut).
LINE_MAX_CHARS = 400
#: Quoted values, paired left to right (so a closing quote never opens the next value).
_QUOTED = re.compile("'[^'\\n]*'|\"[^\"\\n]*\"")


def one_line(message: str) -> str:
    """The first line of ``message``, each quoted value longer than
    :data:`QUOTED_MAX_CHARS` cut (a 100 kB flag value is named, not echoed).

    Examples
    --------
    >>> one_line("--camera '" + "x" * 200 + "': no such file")[:40]
    "--camera 'xxxxxxxxxxxxxxxxxxxxxxxxxxxxxx"
    >>> one_line("--camera '" + "x" * 200 + "': no such file")[-40:]
    "xxxxx...' (202 characters): no such file"
    """
    first = message.splitlines()[0] if message else ""

    def cut(match: re.Match[str]) -> str:
        text = match.group(0)
        if len(text) <= QUOTED_MAX_CHARS + 2:  # the value within its quotes
            return text
        return f"{text[:QUOTED_MAX_CHARS - 5]}...{text[-1]} ({len(text)} characters)"

    line = _QUOTED.sub(cut, first)
    if len(line) > LINE_MAX_CHARS:  # an unquoted echo (a library's message): its middle cut
        line = f"{line[:LINE_MAX_CHARS - 60]} ... {line[-40:]} ({len(line)} characters)"
    return line


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise :class:`UsageError` with one line: a flag's bad
    value reads ``PROG: --alpha0 '0': must be greater than 0 ...``. The command line catches
    it (:func:`navctl.controller.commands.__main__.main`); a module run as a script reads
    ``run_parsed`` below."""

    def error(self, message: str) -> NoReturn:
        flag = re.match(r"argument (-[\w-]+)(?:/-[\w-]+)*: ('.*)", message)
        if flag is not None:  # a value our check refused: "--flag 'value': why"
            raise UsageError(f"{self.prog}: {flag.group(1)} {flag.group(2)}")
        raise UsageError(f"{self.prog}: {message}")


def run_parsed(main: Callable[[], int]) -> int:
    """A script's ``main`` whose parser is a :class:`OneLineParser`: a usage error is one line
    on stderr and exit code 2."""
    try:
        return main()
    except UsageError as exc:
        print(one_line(str(exc)), file=sys.stderr)
        return EXIT_USAGE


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


def check_output_file(path: Path, flag: str, is_ours: Callable[[Path], bool],
                      kind: str, force: bool = False) -> None:
    """Refuse, before any work, an output path that cannot take the result: a folder, a
    folder that does not exist or cannot be written, anything but a regular file, or an
    existing file that is not a ``kind`` (unless ``force``). UsageError naming ``flag``."""
    if path.is_dir():
        raise UsageError(f"{flag} {str(path)!r}: a folder; name a file")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise UsageError(f"{flag} {str(path)!r}: the folder {str(folder)!r} does not exist")
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise UsageError(f"{flag} {str(path)!r}: cannot write in {str(folder)!r} "
                         f"({exc.strerror or exc})") from None
    if os.path.lexists(path):
        mode = os.lstat(path).st_mode
        if not stat.S_ISREG(mode):
            raise UsageError(f"{flag} {str(path)!r}: not a regular file (a device, link, FIFO "
                             "or socket); navctl replaces only a regular file")
        if not force and not is_ours(path):
            raise UsageError(f"{flag} {str(path)!r}: the file exists and is not a {kind}; "
                             "name another file, or add --force to replace it")


def write_result(path: Path, text: str, what: str) -> Path:
    """Write ``text`` to ``path`` whole or not at all (a temporary file, then a rename). If
    that fails (a full disk, a folder gone), write it to the working directory, else to the
    temporary directory, and say where on stderr: a result that took hours is never lost.
    Returns where it is."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for where in (path, Path.cwd() / f"{path.stem}-{stamp}{path.suffix}",
                  Path(tempfile.gettempdir()) / f"{path.stem}-{stamp}{path.suffix}"):
        tmp = where.with_name(f".{where.name}.tmp")
        try:
            tmp.write_text(text)
            os.replace(tmp, where)
        except OSError as exc:
            print(f"navctl: warning: could not write the {what} to {str(where)!r} "
                  f"({exc.strerror or exc})", file=sys.stderr)
            with contextlib.suppress(OSError):
                tmp.unlink()
            continue
        if where != path:
            print(f"navctl: warning: the {what} is in {str(where)!r} instead", file=sys.stderr)
        return where
    raise OSError(f"the {what} could not be written anywhere")



# -- figures: the file formats and resolution every command that draws takes ---------------

#: The figure formats navctl writes (``--format``); the first is the default.
FIGURE_FORMATS = ("png", "pdf", "svg")
#: The default resolution of a figure (``--dpi``), in dots per inch.
DEFAULT_DPI = 150
#: The resolutions ``--dpi`` accepts, in dots per inch.
DPI_RANGE = (20, 1200)


def figure_format(text: str) -> str:
    """``--format``'s value, lower case; ``argparse.ArgumentTypeError`` for any other than
    :data:`FIGURE_FORMATS`.

    Examples
    --------
    >>> figure_format("SVG")
    'svg'
    """
    value = text.strip().lower()
    if value not in FIGURE_FORMATS:
        raise argparse.ArgumentTypeError(f"{text!r}: must be one of "
                                         f"{', '.join(FIGURE_FORMATS)}")
    return value


def figure_dpi(text: str) -> int:
    """``--dpi``'s value: a whole number of dots per inch in :data:`DPI_RANGE`;
    ``argparse.ArgumentTypeError`` otherwise."""
    low, high = DPI_RANGE
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a whole number of dots per inch "
                                         f"from {low} to {high}")
    return value


def add_figure_flags(parser: argparse.ArgumentParser) -> None:
    """``--format`` and ``--dpi``, as every command that draws takes them."""
    parser.add_argument("--format", type=figure_format, default=FIGURE_FORMATS[0],
                        metavar="|".join(FIGURE_FORMATS),
                        help="the figures' file format (default png)")
    parser.add_argument("--dpi", type=figure_dpi, default=DEFAULT_DPI, metavar="N",
                        help=f"the figures' dots per inch, {DPI_RANGE[0]} to {DPI_RANGE[1]} "
                        f"(default {DEFAULT_DPI}; in a PDF or SVG only the raster parts)")
