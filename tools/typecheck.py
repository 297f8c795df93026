"""``python tools/typecheck.py``: mypy --strict over navctl, as it is installed.

mypy does not follow setuptools' package-dir mapping (``navctl.hardware`` is the folder
``hardware/``), so this stages the package as symlinks in a temporary folder and checks it
there, with the project's mypy settings (pyproject.toml). Extra arguments go to mypy.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("controller", "hardware", "imaging", "strategies", "sim_camera")


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="navctl-mypy-") as tmp:
        package = Path(tmp) / "navctl"
        package.mkdir()
        for module in (ROOT / "navctl").glob("*.py"):  # the API, at the top of the house
            (package / module.name).symlink_to(module)
        for folder in FOLDERS:
            (package / folder).symlink_to(ROOT / folder, target_is_directory=True)
        return subprocess.call([sys.executable, "-m", "mypy", "--config-file",
                                str(ROOT / "pyproject.toml"), "--cache-dir",
                                str(ROOT / ".mypy_cache"), "-p", "navctl", *sys.argv[1:]],
                               cwd=tmp)


if __name__ == "__main__":
    sys.exit(main())
