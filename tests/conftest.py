"""Shared fixtures, and deterministic hypothesis runs (the same examples every time)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("navctl", derandomize=True, deadline=None)
settings.load_profile("navctl")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)
