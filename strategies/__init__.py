"""Navigation strategies: pure, vectorised laws (r, p, r0, r_t, params) -> v (µm/s).

Conventions: positions in µm in image axes (x = column direction, y = row direction, y down);
p is the in-plane orientation, |p| <= 1, of which only the direction is used; angles in radians.
No I/O, no state, numpy only: the live loop (one particle), the tests (arrays) and the ensemble
kernel (numba-compiled component laws, :mod:`navctl.strategies.laws`) run the same source.

    >>> from navctl.strategies import get_strategy, StrategyParams
    >>> float(get_strategy("onoff")([0, 0], [1, 0], [0, 0], [30, 0], StrategyParams()))
    0.2
"""


from __future__ import annotations

from typing import TYPE_CHECKING, Any

from navctl.strategies.params import StrategyParams

if TYPE_CHECKING:
    from navctl.strategies.registry import STRATEGIES, Strategy, get_strategy

#: The strategies' names, in the registry's order (without importing numpy: the command line's
#: help and the config's check use it).
NAMES = ("onoff", "linscl", "mindev", "always-on", "off")

__all__ = ["NAMES", "STRATEGIES", "Strategy", "StrategyParams", "get_strategy"]


def __getattr__(name: str) -> Any:
    if name in ("STRATEGIES", "Strategy", "get_strategy"):
        from navctl.strategies import registry

        return getattr(registry, name)
    raise AttributeError(f"module 'navctl.strategies' has no attribute {name!r}")
