"""A campaign's record: what it is (campaign.json), every completed leg (legs.jsonl), and the
sessions that ran it (one run directory each), so that it can be resumed after any crash.

Layout of a campaign directory::

    campaign.json        what was asked (strategy, alpha0, distance, legs R, particles, seed,
                         the resolved configuration): written once, atomically, first
    legs.jsonl           one line per completed leg, appended and fsync'ed as it completes
    session-000/         the first session's run directory (run.json, steps.jsonl, frames, ...)
    session-001/         a resumed session's, and so on
    result.json          the result, once R legs are complete (atomically)
    .lock                held (flock) by the one navctl running the campaign: a second one
                         is refused; the kernel releases it however the first one ends

A leg is complete when it ends: ``reached`` (inside the target circle), ``timeout`` (longer
than the leg's time limit) or ``lost`` (its particle unseen for ``lost_timeout_s``); it is
written once, with its particle's id, session, start and end (rig time within its session),
r0, target, and T (reached only), D, E, S. A SIGKILL loses the legs in progress (they never
completed) and at most a torn last line (the leg completing at that instant); a resume skips a
torn line, counts each (session, leg) once, and runs new legs until R are complete. A line
that is not a leg (strict types: numbers are JSON numbers, a T exactly when reached) is
skipped; one before the last is said in the log. A new session's number is one above every
session on disk and in legs.jsonl, so a deleted session folder never gives its legs' keys
again; the result counts the first R legs.

Rig time: each session's is its last recorded tick's ``t_s`` (steps.jsonl; a killed session
counts up to its last full tick), summed over the sessions.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navctl.controller.inputs import parse_json, read_json_object
from navctl.controller.live.recording import read_steps, write_atomic
from navctl.hardware.errors import ConfigError, InputFileError

FORMAT = "navctl-campaign/1"
OUTCOMES = ("reached", "timeout", "lost")


@dataclass(frozen=True)
class Leg:
    """One completed leg (a line of legs.jsonl). Times in s of rig time within the session;
    positions in image µm."""

    session: int
    leg: int  # the leg's number within its session (0, 1, ...)
    particle: int  # the particle's id within the session
    outcome: str  # reached | timeout | lost
    started_s: float
    ended_s: float
    r0_um: tuple[float, float]
    target_um: tuple[float, float]
    T_s: float | None
    D_um: float
    E_J_mm2: float
    S_um: float

    @property
    def key(self) -> tuple[int, int]:
        return self.session, self.leg

    @classmethod
    def from_json(cls, data: Any) -> Leg:
        """A leg from its line; ValueError naming what is wrong."""
        if not isinstance(data, dict):
            raise ValueError("a leg is a JSON object")
        try:
            leg = cls(_whole(data["session"]), _whole(data["leg"]), _whole(data["particle"]),
                      str(data["outcome"]), _real(data["started_s"]), _real(data["ended_s"]),
                      _pair(data["r0_um"]), _pair(data["target_um"]),
                      None if data["T_s"] is None else _real(data["T_s"]),
                      _number(data["D_um"]), _number(data["E_J_mm2"]), _number(data["S_um"]))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a leg: {exc}") from None
        if leg.outcome not in OUTCOMES:
            raise ValueError(f"outcome {leg.outcome!r}: one of {', '.join(OUTCOMES)}")
        if (leg.outcome == "reached") != (leg.T_s is not None):
            raise ValueError("a leg has a T exactly when it reached its target")
        return leg


def _whole(value: Any) -> int:
    if type(value) is not int or value < 0:
        raise TypeError(f"{value!r} is not a whole number >= 0")
    return value


def _real(value: Any) -> float:
    """A JSON number (not a string, not a bool), finite."""
    if type(value) not in (int, float) or not math.isfinite(value):
        raise TypeError(f"{value!r} is not a finite number")
    return float(value)


def _pair(value: Any) -> tuple[float, float]:
    x, y = value
    return _real(x), _real(y)


def _number(value: Any) -> float:
    return math.nan if value is None else _real(value)


class LegLog:
    """legs.jsonl, appended one fsync'ed line per completed leg."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / "legs.jsonl"
        self._fh = open(self.path, "a+b")  # noqa: SIM115 (held open)
        if self._fh.tell() > 0:  # a line torn by a crash stays a bad line of its own
            self._fh.seek(self._fh.tell() - 1)
            if self._fh.read(1) != b"\n":
                self._fh.write(b"\n")


    def append(self, leg: Leg) -> None:
        data = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(leg).items()}
        self._fh.write((json.dumps(data, separators=(",", ":")) + "\n").encode())
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


def read_legs(directory: Path, bad_lines: list[int] | None = None) -> list[Leg]:
    """The completed legs, each (session, leg) once; a line that is not a leg (a torn last
    line) is skipped and its number appended to ``bad_lines``."""
    path = directory / "legs.jsonl"
    legs: dict[tuple[int, int], Leg] = {}
    if not path.exists():
        return []
    with open(path, "rb") as fh:
        for number, raw in enumerate(_lines(fh), start=1):
            if not raw.strip():
                continue
            try:
                leg = Leg.from_json(parse_json(raw, str(path)))
            except (InputFileError, ValueError):
                if bad_lines is not None:
                    bad_lines.append(number)
                continue
            legs.setdefault(leg.key, leg)
    return sorted(legs.values(), key=lambda leg: leg.key)


def _lines(fh: Any, limit: int = 1 << 16) -> Iterator[bytes]:
    while raw := fh.readline(limit + 1):
        if len(raw) > limit and not raw.endswith(b"\n"):
            while (rest := fh.readline(limit + 1)) and not rest.endswith(b"\n"):
                pass
            yield b"\0"  # too long: not a leg
            continue
        yield raw


def write_header(directory: Path, header: dict[str, Any]) -> None:
    write_atomic(directory / "campaign.json", json.dumps({"format": FORMAT} | header,
                                                         indent=1))


def read_header(directory: Path) -> dict[str, Any]:
    """campaign.json, or InputFileError naming what is wrong (exit 2)."""
    path = directory / "campaign.json"
    if not path.is_file():
        raise InputFileError(f"{directory}: not a navctl campaign (no campaign.json)")
    header = read_json_object(path, "run.json")
    if header.get("format") != FORMAT:
        raise InputFileError(f"{path}: format {header.get('format')!r}, expected {FORMAT!r}")
    return header


def sessions(directory: Path) -> list[Path]:
    """The session run directories, in order."""
    return sorted(p for p in directory.glob("session-*") if p.is_dir())


def next_session(directory: Path, legs: Sequence[Leg]) -> int:
    """The next session's number: one above every session on disk and in legs.jsonl (a
    session folder deleted or damaged must not give its number, and its legs' keys, again)."""
    numbers = [leg.session for leg in legs]
    for path in directory.glob("session-*"):
        number = path.name.removeprefix("session-").split("-")[0]
        if number.isdigit():
            numbers.append(int(number))
    return max(numbers, default=-1) + 1


class CampaignLock:
    """One navctl at a time in a campaign directory: an exclusive lock on ``.lock`` in it,
    held while the campaign runs (the kernel drops it when the process ends, however it ends:
    a SIGKILL leaves nothing to clean up). ConfigError when another process holds it."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / ".lock"

    def __enter__(self) -> CampaignLock:
        import fcntl

        self._fh = open(self.path, "a+")
        try:
            fcntl.flock(self._fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._fh.seek(0)
            holder = self._fh.read().strip() or "another process"
            self._fh.close()
            raise ConfigError(f"{self.path.parent}: the campaign is being run by {holder}; "
                              "wait for it to end (or stop it) before resuming") from None
        self._fh.seek(0)
        self._fh.truncate()
        self._fh.write(f"navctl pid {os.getpid()}")
        self._fh.flush()
        return self

    def __exit__(self, *exc: object) -> None:
        self._fh.close()  # closing releases the lock


def rig_seconds(directory: Path) -> float:
    """The rig time of every session, summed (see the module docstring)."""
    total = 0.0
    for session in sessions(directory):
        summary = session / "summary.json"
        if summary.is_file():
            try:
                total += float(read_json_object(summary, "summary.json").get("elapsed_s") or 0)
                continue
            except (InputFileError, TypeError, ValueError):
                pass
        steps = read_steps(session) if (session / "steps.jsonl").is_file() else []
        total += steps[-1].t_s if steps else 0.0
    return total


def figures(legs: Sequence[Leg]) -> dict[str, Any]:
    """The legs as a ``simulate --json`` row's statistics: ``runs`` (legs), ``arrived_fraction``
    and T, D, E, S as {mean, std} over the legs that arrived (null when none did)."""
    arrived = [leg for leg in legs if leg.outcome == "reached"]
    row: dict[str, Any] = {"runs": len(legs),
                           "arrived_fraction": len(arrived) / len(legs) if legs else 0.0}
    for key in ("T_s", "D_um", "E_J_mm2", "S_um"):
        values = np.array([getattr(leg, key) for leg in arrived], dtype=float)
        row[key] = {"mean": float(values.mean()) if len(values) else None,
                    "std": float(values.std(ddof=1)) if len(values) > 1 else None}
    return row


def z_score(ours: dict[str, Any], n_ours: int, theirs: dict[str, Any], n_theirs: int) -> \
        float | None:
    """How many standard errors apart two {mean, std} statistics of n_ours and n_theirs
    samples are; None when either is undefined."""
    if None in (ours.get("mean"), ours.get("std"), theirs.get("mean"), theirs.get("std")) \
            or n_ours < 2 or n_theirs < 2:
        return None
    se = math.hypot(ours["std"] / math.sqrt(n_ours), theirs["std"] / math.sqrt(n_theirs))
    return (ours["mean"] - theirs["mean"]) / se if se > 0 else None
