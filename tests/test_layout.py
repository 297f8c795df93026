"""The layout the README describes: the rooms, and the arrows between them, read from the
imports of every module (module-level and function-level alike; ``if TYPE_CHECKING:`` imports
are for the type checker and do not count). The repository's folders are installed under one
import name, ``navctl`` (``navctl.hardware`` is the folder ``hardware/``): every import of
navctl's code says ``navctl.``, and the rooms below are named by their folders."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("controller", "hardware", "imaging", "strategies", "sim_camera")
SHARED = {"controller", "controller.config", "controller.merit", "controller.output",
          "controller.logs", "controller.progress", "controller.calibration_files",
          "controller.policy_files", "controller.signals", "controller.inputs"}
#: Which rooms a room may import, besides its own (README, Layout). Keys are module prefixes.
ALLOWED = {
    "strategies": set(),
    "imaging": set(),
    "hardware": set(),
    "sim_camera": {"hardware"},
    "controller.shared": {"hardware", "imaging", "strategies", "sim_camera"},
    "controller.live": {"controller.shared", "hardware", "imaging", "strategies", "sim_camera"},
    "controller.offline": {"controller.live", "controller.shared", "hardware", "imaging",
                           "strategies", "sim_camera"},
    "controller.studies": {"controller.offline", "controller.shared", "hardware", "imaging",
                           "strategies", "sim_camera"},
    "controller.campaign": {"controller.live", "controller.offline", "controller.studies",
                            "controller.shared", "hardware", "imaging", "strategies",
                            "sim_camera"},
    "controller.view": {"controller.live", "controller.shared", "hardware"},
    "controller.commands": {"controller.live", "controller.offline", "controller.studies",
                            "controller.campaign", "controller.view", "controller.shared",
                            "hardware", "imaging", "strategies", "sim_camera"},
}


def modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


def _type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def imports(path: Path, known: set[str]) -> set[str]:
    """The product modules ``path`` imports."""
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        if _type_checking(node):
            return
        if isinstance(node, ast.Import):
            out.update(_ours(a.name) for a in node.names if _ours(a.name))
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and _ours(node.module):
            module = _ours(node.module)
            for alias in node.names:
                child = f"{module}.{alias.name}" if module else alias.name
                out.add(child if child in known else module)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text()))
    return out


def _ours(name: str) -> str:
    """The folder-relative module of an import of navctl's (``navctl.hardware.laser`` ->
    ``hardware.laser``), or "" for anything else (``navctl`` itself, the Python API, is the
    top of the house and imports every room; no room imports it)."""
    head, _, rest = name.partition(".")
    return rest if head == "navctl" and rest.split(".")[0] in PACKAGES else ""


def room(module: str) -> str:
    if module.startswith("controller."):
        if module in SHARED:
            return "controller.shared"
        return ".".join(module.split(".")[:2])
    return "controller.shared" if module == "controller" else module.split(".")[0]


def graph() -> dict[str, set[str]]:
    found = modules()
    return {name: imports(path, set(found)) - {name} for name, path in found.items()}


def test_there_is_no_import_circle():
    edges = graph()
    state: dict[str, int] = {}  # 1: on the path, 2: done

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                cycle = [*path[path.index(nxt):], node, nxt] if nxt in path else [node, nxt]
                raise AssertionError("import circle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt, [*path, node])
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node, [])


def test_every_arrow_points_the_way_the_readme_says():
    wrong = []
    for module, targets in graph().items():
        mine = room(module)
        for target in targets:
            theirs = room(target)
            if theirs != mine and theirs not in ALLOWED[mine]:
                wrong.append(f"{module} -> {target} ({mine} -> {theirs})")
    assert not wrong, "\n".join(wrong)


def test_every_import_of_navctls_code_goes_through_the_navctl_name():
    """``import hardware`` would work from the repository's root and nowhere else."""
    bare = []
    for name, path in modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.module
                     and node.level == 0 else [])
            bare += [f"{name}: {n}" for n in names if n.split(".")[0] in PACKAGES]
    assert not bare, "\n".join(bare)


def test_every_package_folder_is_installed_under_navctl():
    """pyproject.toml lists the packages (setuptools' package-dir maps each to its folder)."""
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {".".join(p.relative_to(ROOT).parts) for pkg in PACKAGES
               for p in [ROOT / pkg, *(ROOT / pkg).rglob("*")]
               if (p / "__init__.py").is_file()}
    assert set(project["packages"]) == {"navctl"} | {f"navctl.{f}" for f in folders}
    for folder in PACKAGES:
        assert project["package-dir"][f"navctl.{folder}"] == folder


def test_no_package_directory_holds_more_than_ten_modules():
    for package in PACKAGES:
        for folder in [ROOT / package, *(p for p in (ROOT / package).rglob("*")
                                          if p.is_dir() and p.name != "__pycache__")]:
            names = [p.name for p in folder.glob("*.py")
                     if p.name not in ("__init__.py", "__main__.py")]
            assert len(names) <= 10, f"{folder.relative_to(ROOT)}: {len(names)} modules"


def test_the_strategy_names_match_the_registry():
    from navctl.strategies import NAMES, STRATEGIES

    assert tuple(STRATEGIES) == NAMES


def test_the_install_adds_one_top_level_import_name(tmp_path):
    """After the install, navctl's folders are importable as navctl.* only: a lab's own
    ``controller`` or ``imaging`` module is never shadowed."""
    import subprocess
    import sys
    from importlib.metadata import distribution

    assert distribution("navctl").read_text("top_level.txt").split() == ["navctl"]
    for bare in PACKAGES:
        probe = subprocess.run([sys.executable, "-c", f"import {bare}"], cwd=tmp_path,
                               capture_output=True, text=True)
        assert probe.returncode != 0 and "ModuleNotFoundError" in probe.stderr, bare
    ok = subprocess.run([sys.executable, "-c", "import navctl.controller.live.loop"],
                        cwd=tmp_path, capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
