"""Policy files: ``policy:NAME`` (shipped) and ``policy:PATH``, read, resolved and written.

``--strategy policy:NAME`` names a table shipped in ``strategies/policies/NAME.json``;
``policy:PATH`` any file (a spec with a slash or ending in ``.json`` is a path). The format is
:mod:`navctl.strategies.policy`'s ``navctl-policy/1``. A run records the table it used in run.json,
so that a replay decides with the very table of the run, whatever the file holds later.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from navctl.hardware.errors import ConfigError, InputFileError

if TYPE_CHECKING:
    from navctl.strategies.policy import Policy, PolicyTable
    from navctl.strategies.registry import Strategy

PREFIX = "policy:"


def check_strategy_name(name: str) -> str:
    """``name`` if it is a strategy's name or ``policy:NAME|PATH`` (the table itself is read
    when the run starts: a recorded config must load even where the file is gone)."""
    from navctl.strategies import NAMES

    if name in NAMES or (name.startswith(PREFIX) and len(name) > len(PREFIX)):
        return name
    raise ValueError(f"unknown strategy {name!r}; choose one of: {', '.join(NAMES)}, "
                     "policy:NAME (shipped) or policy:FILE.json")


def uses_alpha0(name: str) -> bool:
    """Whether the strategy called ``name`` uses alpha0 (a policy table does not: its cones
    are in the table)."""
    return not name.startswith(PREFIX) and name not in ("off", "always-on")


def shipped_folder() -> Path:
    """The folder of the shipped policies (in the installed ``strategies`` package)."""
    from importlib import resources  # 2 ms: only when a shipped policy is looked for

    return Path(str(resources.files("navctl.strategies") / "policies"))


def shipped_names() -> list[str]:
    """The names of the shipped policies, sorted."""
    folder = shipped_folder()
    if not folder.is_dir():
        return []
    return sorted(p.name.removesuffix(".json") for p in folder.iterdir()
                  if p.name.endswith(".json"))


def is_path(spec: str) -> bool:
    return "/" in spec or os.sep in spec or spec.endswith(".json")


def read_policy(spec: str) -> PolicyTable:
    """The table ``spec`` names (``NAME`` or ``PATH``, without the ``policy:`` prefix);
    ConfigError in one line for a missing, unreadable or invalid table."""
    from navctl.controller.inputs import parse_json, read_bytes
    from navctl.strategies.policy import PolicyTable

    if is_path(spec):
        source, path = f"policy file {spec!r}", Path(spec)
    else:
        names = shipped_names()
        if spec not in names:
            raise ConfigError(f"unknown shipped policy {spec!r}; shipped: "
                              f"{', '.join(names) or 'none'} (or give a path: policy:FILE.json)")
        source, path = f"shipped policy {spec!r}", shipped_folder() / f"{spec}.json"
    try:
        data = parse_json(read_bytes(path, "policy", "policy file"), source)
        return PolicyTable.from_mapping(data)
    except InputFileError as exc:
        raise ConfigError(str(exc)) from None
    except ValueError as exc:
        raise ConfigError(f"{source}: not a navctl-policy/1 table: {exc}") from None


def table_of(name: str, recorded: Mapping[str, Any] | None = None) -> PolicyTable | None:
    """The table of strategy ``name`` (None for a named strategy): ``recorded`` (a run's
    ``policy`` entry) when given, else the file."""
    if not name.startswith(PREFIX):
        return None
    if recorded is not None:
        from navctl.strategies.policy import PolicyTable

        try:
            return PolicyTable.from_mapping(recorded)
        except ValueError as exc:
            raise ConfigError(f"the recorded policy table is damaged: {exc}") from None
    return read_policy(name.removeprefix(PREFIX))


def resolve_strategy(name: str, recorded: Mapping[str, Any] | None = None) -> Strategy | Policy:
    """The strategy called ``name``: a named one, or a ``policy:`` table (see
    :func:`table_of`)."""
    table = table_of(name, recorded)
    if table is None:
        from navctl.strategies import get_strategy

        return get_strategy(name)
    from navctl.strategies.policy import Policy

    return Policy(name, table)


def policy_text(table: PolicyTable) -> str:
    """The table as the file navctl writes: readable, with the cells compact on one line
    (whole numbers, as on/off tables have, written without a decimal point: a lattice
    policy of a million cells is half the size)."""
    mapping = table.to_mapping()
    values = mapping.pop("speed_fraction")
    fractions = table.speed_fraction
    if bool((fractions == fractions.round()).all()):
        values = fractions.astype("int64").tolist()
    cells = json.dumps(values, separators=(",", ":"))
    text = json.dumps(mapping, indent=1)
    return text[:text.rindex("}")].rstrip() + f',\n "speed_fraction": {cells}\n}}\n'


def write_policy(path: Path, table: PolicyTable) -> Path:
    """Write ``table`` to ``path`` whole or not at all; if that fails, somewhere it can be
    found, said on stderr (:func:`~navctl.controller.output.write_result`). Where it is."""
    from navctl.controller.output import write_result

    return write_result(path, policy_text(table), "policy table")


def is_policy_file(path: Path) -> bool:
    """An existing file that is a navctl-policy/1 table (one that may be replaced)."""
    try:
        read_policy(str(path) if is_path(str(path)) else f"./{path}")
    except ConfigError:
        return False
    return True
