"""Shared fixtures, and deterministic hypothesis runs (the same examples every time)."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

# numba's OpenMP threads spin while they wait for work. The suite runs in two processes (xdist)
# on CI's two shared cores, each with two numba threads: when both run a parallel kernel, each
# one's waiting threads spin on the cores the other needs. Measured on the three dp test files
# with -n 2: more than 400 s (stopped) with the default, 27 s with passive threads, 21 s with
# one numba thread each. Set before numba loads its OpenMP library, and inherited by the
# commands the tests start.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
import pytest
from hypothesis import settings
from hypothesis.configuration import set_hypothesis_home_dir

# no example database: the runs are derandomized, and a test writes only under its tmp_path
settings.register_profile("navctl", derandomize=True, deadline=None, database=None)
settings.load_profile("navctl")
# Hypothesis also keeps a cache of each test module's constants in its home directory, by
# default .hypothesis/ in the working directory (the repository's root), whatever the
# database says, and from the moment a test module is collected: a temporary one instead.
_HYPOTHESIS_HOME = tempfile.mkdtemp(prefix="navctl-hypothesis-")
atexit.register(shutil.rmtree, _HYPOTHESIS_HOME, ignore_errors=True)
set_hypothesis_home_dir(_HYPOTHESIS_HOME)


@pytest.fixture(autouse=True)
def _in_tmp_path(tmp_path, monkeypatch) -> None:
    """Every test runs in its own empty folder: a file written to a relative path (a command's
    default output, for instance) lands there, never in the working tree."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)
