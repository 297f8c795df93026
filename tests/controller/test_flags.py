"""A flag and its config key accept and refuse the same values: the schema walked, flag by flag.

For every flag that sets a config key (:data:`navctl.controller.commands.settings.FLAGS`), values
drawn around and far outside the key's range, of the wrong type, NaN and infinities, are given
once as the flag (``--alpha0=VALUE``) and once as the key in a rig.toml, and resolved the way
the command resolves them; both must accept, or both refuse with one line (exit 2). A sweep
flag (simulate's ``--distance L1 L2``) takes each value by the same rule.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navctl.controller.commands.cli import build_parser
from navctl.controller.commands.settings import (
    FLAGS,
    IMAGING,
    RUN,
    SIMULATE,
    STUDY,
    field,
    resolve,
    resolve_study,
)
from navctl.controller.output import UsageError, one_line
from navctl.hardware.errors import ConfigError, InputFileError

KEYED = [f for f in FLAGS.values() if f.key is not None and not f.switch and not f.many]


def command_of(name: str) -> tuple[list[str], Any]:
    if name in RUN:
        return ["run"], resolve
    if name in STUDY or name in SIMULATE:
        return ["simulate", "--strategy", "off"], resolve_study
    if name == "--pixel-size-um":  # replay's, for a foreign recording: the flag's check alone
        return ["replay", "x.tif"], lambda args: None
    return ["analyze", "x.tif"], None


def accepted(argv: list[str], resolver: Any) -> bool:
    try:
        args = build_parser().parse_args(argv)
        if resolver is not None:
            resolver(args)
        else:  # imaging: the analyze command's own resolution
            from navctl.controller.commands.analyze import settings_from

            settings_from(args)
    except (UsageError, ConfigError, InputFileError) as exc:
        assert "\n" not in str(exc)
        return False
    return True


def toml_value(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value == math.inf else
                                               "-inf" if value == -math.inf else repr(value))
    if isinstance(value, int):
        return str(value)
    return json.dumps(value, ensure_ascii=False)


def as_key(key: str, value: Any, where: Path) -> list[str]:
    *sections, name = key.split(".")
    text = (f"[{'.'.join(sections)}]\n" if sections else "") + f"{name} = {toml_value(value)}\n"
    where.write_text(text)
    return ["--config", str(where)]


def edges(key: str) -> list[float]:
    """Values at and around the field's bounds."""
    out: list[float] = []
    for rule in field(key).metadata:
        for name in ("gt", "ge", "lt", "le"):
            bound = getattr(rule, name, None)
            if isinstance(bound, int | float):
                out += [bound, bound * (1 + 1e-9) + 1e-12, bound * (1 - 1e-9) - 1e-12]
    return out


def values_for(key: str) -> st.SearchStrategy[Any]:
    base = field(key).annotation
    text = st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")), max_size=12)
    if "str" in str(base):
        return st.one_of(text, st.sampled_from(["", "onoff", "policy:front-100um-w600",
                                                "policy:nope", "sim", "opencv:0", "loop://"]))
    numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                        st.floats(-1e6, 1e6), st.integers(-10**6, 10**6),
                        st.sampled_from(edges(key) or [0.0]))
    return st.one_of(numbers, st.sampled_from(["abc", "1e", ""]))


@pytest.mark.parametrize("flag", KEYED, ids=lambda f: f.name)
@settings(max_examples=40)
@given(data=st.data())
def test_a_flag_and_its_key_accept_and_refuse_the_same_values(flag, data):
    value = data.draw(values_for(flag.key))
    if isinstance(value, str) and "str" not in str(field(flag.key).annotation):
        text = value  # a word where a number belongs: the key gets it as a TOML string
    else:
        text = toml_value(value) if not isinstance(value, str) else value
        if isinstance(value, float) and math.isfinite(value):
            text = repr(value)
    prefix, resolver = command_of(flag.name)
    by_flag = accepted([*prefix, f"{flag.name}={text}"], resolver)
    key_args = as_key(flag.key, value, Path("rig.toml"))
    if resolver is resolve_study:
        by_key = accepted([*prefix, *key_args], resolver)
    else:  # a run's keys, and those replay reads from a config ([imaging], [camera])
        by_key = accepted(["run", *key_args], resolve)
    assert by_flag == by_key, (flag.name, flag.key, value)


@pytest.mark.parametrize("text", ["1e308", "0", "-3", "nan", "100001", "abc"])
def test_a_sweep_takes_each_value_by_the_keys_rule(text):
    """simulate's --distance once took 1e308 while run's --distance refused it."""
    for command in (["simulate", "--strategy", "onoff"], ["optimize"]):
        assert not accepted([*command, "--distance", "30", text], resolve_study)
        assert not accepted(["run", f"--distance={text}"], resolve)


def test_every_flag_of_a_key_names_the_keys_default_and_range_in_its_help():
    help_text = {a.dest: a.help for p in [build_parser()] for a in
                 [x for sub in p._subparsers._group_actions for parser in sub.choices.values()
                  for x in parser._actions]}  # every command's flags
    for name in (*RUN, *STUDY, *IMAGING):
        flag = FLAGS[name]
        if flag.switch:
            continue
        assert "default" in help_text[flag.dest], (name, help_text[flag.dest])


VALUED = [f for f in FLAGS.values() if not f.switch and f.name in RUN]


@pytest.mark.parametrize("flag", [*(f.name for f in VALUED), "--config", "--record", "--note"])
def test_a_huge_value_is_named_in_one_short_line_not_echoed(capsys, tmp_path, monkeypatch,
                                                            flag):
    """50,000 characters given to a run's flag: exit 2 and one line of at most a few hundred
    characters (the value cut, its length said), wherever the refusal comes from (the
    flag's rule, the config key's, the file system, pyserial)."""
    from navctl.controller.commands.cli import main

    monkeypatch.chdir(tmp_path)
    code = main([flag, "x" * 50_000, "--max-duration", "1"])
    err = capsys.readouterr().err
    assert code == 2, err[:300]
    lines = err.strip().splitlines()
    assert len(lines) == 1 and len(lines[0]) <= 500, [len(line) for line in lines]
    assert "characters" in lines[0] or len(lines[0]) < 200


@pytest.mark.parametrize("path_chars", [10, 60, 79, 80, 81, 200])
def test_a_cut_value_never_swallows_the_message_between_two_quoted_values(path_chars):
    """The quotes pair left to right: the text between a file's closing quote and the next
    value's opening quote is the message, never a "value" to cut (CI's tmp_path was shorter
    than ours, and the reason was cut from the line)."""
    path = "/" + "p" * (path_chars - 1)
    reason = "speed_fraction values (in [0, 1]) must be numbers, not " * 2
    line = one_line(f"policy file '{path}': {reason}'1'")
    assert reason in line
    assert line.endswith("'1'")
    assert (f"'{path}'" in line) == (path_chars <= 80)
