"""Every cheap example of the README runs as written.

The examples are the lines of the README's ``sh`` blocks that start with ``navctl``, ``mkdir``,
``cp`` or ``python -m``; those whose comment says ``needs the rig``, ``slow``, ``on a
cluster`` or ``until Ctrl-C`` are left out. They run in order, in a scratch copy of what they
read (the samples in tests/data and rig.example.toml), with the installed ``navctl`` first on
PATH, and must exit 0.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SKIP = ("needs the rig", "slow", "until Ctrl-C", "on a cluster")


def examples() -> list[str]:
    text = (ROOT / "README.md").read_text()
    lines = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            command = line.split("  #")[0].strip()
            if re.match(r"(navctl|mkdir|cp|python -m) ", command) and not any(
                    marker in line for marker in SKIP):
                lines.append(command)
    return lines


def python_examples() -> list[str]:
    """The README's ``python`` blocks (the Python API's examples), each a whole script."""
    return re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)


def test_every_python_example_of_the_readme_runs_as_written(tmp_path):
    found = python_examples()
    assert found, "the README shows the Python API"
    env = os.environ | {"MPLBACKEND": "Agg"}  # a notebook draws; a script on CI writes
    for code in found:
        result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                                text=True, capture_output=True, timeout=600)
        assert result.returncode == 0, f"{code}\n{result.stderr[-1500:]}"
        assert "Traceback" not in result.stderr


def test_the_readme_has_examples_and_marks_the_others():
    found = examples()
    assert len(found) >= 15 and any(c.startswith("navctl replay") for c in found)


def test_every_cheap_readme_example_runs_as_written(tmp_path):
    shutil.copytree(ROOT / "tests" / "data", tmp_path / "tests" / "data")
    shutil.copy(ROOT / "rig.example.toml", tmp_path)
    env = os.environ | {"PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    for command in examples():
        result = subprocess.run(command, shell=True, cwd=tmp_path, env=env, text=True,
                                capture_output=True, timeout=300)
        assert result.returncode == 0, f"{command}\n{result.stderr[-1500:]}"
        assert "Traceback" not in result.stderr, command
