"""Reading the files navctl is given: bounded, regular files only, one clear line otherwise.

Every file navctl reads whole has a size bound (:data:`LIMITS`), and only a regular file is
read: ``/dev/zero``, a FIFO or a terminal is refused before a byte is read (they never end, or
block). A file over its bound is refused after reading one byte more than the bound, so
nothing unbounded is ever held in memory. Line-by-line files (steps.jsonl) are streamed with a
bound per line and on the number of lines.

JSON is parsed strictly for what a person or a program may have damaged: nesting deeper than
Python's recursion allows, integers with more digits than the interpreter converts, NaN and
Infinity are all ``InputFileError`` (exit 2), never an internal error.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

from navctl.hardware.errors import InputFileError

MiB = 1 << 20
#: The most navctl reads of a file of each kind (bytes).
LIMITS = {
    "config": 1 * MiB,  # a rig.toml is a few kB
    "policy": 16 * MiB,  # the shipped tables are 20 kB to 2 MB
    "calibration": 4 * MiB,
    "run.json": 64 * MiB,  # holds the config, the calibration and the policy table
    "summary.json": 16 * MiB,
    "json": 64 * MiB,
}
#: steps.jsonl: the longest line and the most lines read (a week of ticks at 0.5 s is
#: 1.2 million).
MAX_STEP_LINE_BYTES = 4 * MiB
MAX_STEP_LINES = 2_000_000


def _refuse_special(path: Path, what: str) -> None:
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise InputFileError(f"{what} {str(path)!r} does not exist") from None
    except OSError as exc:
        raise InputFileError(f"{what} {str(path)!r} cannot be read: "
                             f"{exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        kind = "a folder" if stat.S_ISDIR(mode) else "not a regular file (a device, FIFO " \
            "or socket)"
        raise InputFileError(f"{what} {str(path)!r} is {kind}; give a file")


def read_bytes(path: Path, kind: str, what: str | None = None) -> bytes:
    """The whole of a regular file of ``kind`` (a key of :data:`LIMITS`), or InputFileError
    naming it (``what``: how the message names the file, default ``kind``)."""
    what = what or f"{kind} file"
    limit = LIMITS[kind]
    _refuse_special(path, what)
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise InputFileError(f"{what} {str(path)!r} cannot be read: "
                             f"{exc.strerror or exc}") from None
    if len(data) > limit:
        raise InputFileError(f"{what} {str(path)!r} is larger than {limit // MiB} MiB, the "
                             f"most navctl reads of a {kind} file")
    return data


def read_text(path: Path, kind: str, what: str | None = None) -> str:
    what = what or f"{kind} file"
    try:
        return read_bytes(path, kind, what).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{what} {str(path)!r} is not UTF-8 text ({exc})") from None


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def parse_json(text: str | bytes, where: str) -> Any:
    """JSON, strictly (see the module docstring); InputFileError naming ``where``."""
    try:
        return json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        raise InputFileError(f"{where}: nested too deeply to be navctl's JSON") from None
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError, digit limits
        text_of = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputFileError(f"{where}: not valid JSON ({text_of[:200]})") from None


def read_json(path: Path, kind: str = "json") -> Any:
    """A bounded JSON file, parsed strictly."""
    return parse_json(read_bytes(path, kind, f"{kind} file" if kind != "json" else "file"),
                      str(path))


def read_json_object(path: Path, kind: str = "json") -> dict[str, Any]:
    """A bounded JSON file holding one object; InputFileError naming the file otherwise."""
    if kind == "json" and path.name in LIMITS:
        kind = path.name
    try:
        data = read_json(path, kind)
    except InputFileError as exc:
        if "does not exist" in str(exc):
            raise InputFileError(f"{path}: no such file") from None
        raise
    if not isinstance(data, dict):
        raise InputFileError(f"{path}: holds a JSON {type(data).__name__}, not an object")
    return data
