"""Every cheap example of the README runs as written after exactly the README's set-up line,
and every cheap example of the reference pages (docs/*.md) with the dev extra.

The examples are the lines of the ``sh`` blocks that start with ``navctl``, ``mkdir``, ``cp``
or ``python -m``, and the ``python`` blocks, each a whole script; lines whose comment says
``needs the rig``, ``slow``, ``on a cluster`` or ``until Ctrl-C`` are left out. They run in
order, in a scratch copy of what they read (the samples in tests/data and rig.example.toml),
and must exit 0 without a traceback.

The README's run in a venv made by its set-up line, run as written (``python3 -m venv .venv &&
.venv/bin/pip install -e . && ...``) in a copy of the repository's files: so an example that
needs an extra the set-up line does not install fails here. That costs a minute (the install,
from the package index's cache once CI's own install has filled it, and the kernels' first
compile); the reference pages' examples run with the installed dev extra, which they may need.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP = ("needs the rig", "slow", "until Ctrl-C", "on a cluster")
#: The reference pages (the generated reports have no examples).
PAGES = sorted((ROOT / "docs").glob("*.md"))


def shell_examples(path: Path) -> list[str]:
    lines = []
    for block in re.findall(r"```sh\n(.*?)```", path.read_text(), flags=re.S):
        for line in block.splitlines():
            command = line.split("  #")[0].strip()
            if re.match(r"(navctl|mkdir|cp|python -m) ", command) and not any(
                    marker in line for marker in SKIP):
                lines.append(command)
    return lines


def python_examples(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


def setup_line() -> str:
    """The README's set-up line: the first line of its first ``sh`` block."""
    block = re.search(r"```sh\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    assert block is not None
    line = block.group(1).splitlines()[0]
    assert line.startswith("python3 -m venv .venv && ") and "pip install -e ." in line, line
    return line


def tracked_files() -> list[str]:
    """The repository's files as the working tree has them (git's list, or all but the venv
    and the caches outside a checkout)."""
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                             check=True, timeout=60).stdout
        return [name for name in out.decode().split("\0")
                if name and (ROOT / name).is_file()]
    except (OSError, subprocess.CalledProcessError):
        skip = {".venv", ".git", "__pycache__", "runs", ".pytest_cache"}
        return [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
                if p.is_file() and not skip & set(p.relative_to(ROOT).parts)]


@pytest.fixture(scope="module")
def fresh_bin(tmp_path_factory) -> Path:
    """The bin folder of a venv made by the README's set-up line, in a copy of the repo."""
    repo = tmp_path_factory.mktemp("fresh") / "navctl"
    for name in tracked_files():
        (repo / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, repo / name)
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    base = Path(getattr(sys, "_base_executable", sys.executable)).parent  # not this venv's
    env["PATH"] = os.pathsep.join([str(base), *[
        p for p in env.get("PATH", "").split(os.pathsep)
        if not Path(p, "activate").exists()]])
    result = subprocess.run(setup_line(), shell=True, cwd=repo, env=env, text=True,
                            capture_output=True, timeout=900)
    assert result.returncode == 0, result.stdout[-1500:] + result.stderr[-3000:]
    assert "Traceback" not in result.stderr
    assert "outcome" in result.stderr  # the main job ran: its summary table
    return repo / ".venv" / "bin"


def scratch(tmp_path: Path) -> Path:
    shutil.copytree(ROOT / "tests" / "data", tmp_path / "tests" / "data")
    shutil.copy(ROOT / "rig.example.toml", tmp_path)
    return tmp_path


def run_all(commands: list[str], scripts: list[str], where: Path, bin_dir: Path) -> None:
    env = os.environ | {"PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
                        "MPLBACKEND": "Agg"}  # a notebook draws; a script on CI writes
    for command in commands:
        result = subprocess.run(command, shell=True, cwd=where, env=env, text=True,
                                capture_output=True, timeout=300)
        assert result.returncode == 0, f"{command}\n{result.stderr[-1500:]}"
        assert "Traceback" not in result.stderr, command
    for code in scripts:
        result = subprocess.run([str(bin_dir / "python"), "-c", code], cwd=where, env=env,
                                text=True, capture_output=True, timeout=600)
        assert result.returncode == 0, f"{code}\n{result.stderr[-1500:]}"
        assert "Traceback" not in result.stderr


def test_the_readme_has_examples_and_marks_the_others():
    found = shell_examples(ROOT / "README.md")
    assert len(found) >= 15 and any(c.startswith("navctl replay") for c in found)
    assert python_examples(ROOT / "README.md"), "the README shows the Python API"


def test_every_readme_example_runs_after_exactly_its_set_up_line(tmp_path, fresh_bin):
    run_all(shell_examples(ROOT / "README.md"), python_examples(ROOT / "README.md"),
            scratch(tmp_path), fresh_bin)


@pytest.mark.parametrize("page", [p for p in PAGES if shell_examples(p) or python_examples(p)],
                         ids=lambda p: p.name)
def test_every_example_of_a_reference_page_runs_with_the_dev_extra(tmp_path, page):
    run_all(shell_examples(page), python_examples(page), scratch(tmp_path),
            Path(sys.executable).parent)
