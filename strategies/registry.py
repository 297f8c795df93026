"""One list of strategies, by CLI name, for the CLI, the closed loop and the ensemble."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from navctl.strategies.laws import always_on_law, linscl_law, mindev_law, off_law, onoff_law
from navctl.strategies.params import StrategyParams

Pair = Sequence[float] | NDArray[np.float64]
"""One 2-vector: a tuple, a list or an array of shape (2,)."""

Law = Callable[..., Any]
"""law(x, y, px, py, x0, y0, xt, yt, v_max, alpha0, sigma_t) -> v; see
:mod:`navctl.strategies.laws`."""


def _components(name: str, value: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise ValueError(f"{name} must be 2-vectors with shape (..., 2), got shape {arr.shape}")
    return arr[..., 0], arr[..., 1]


@dataclass(frozen=True)
class Strategy:
    """A navigation law as a pure, vectorised function (r, p, r0, r_t, params) -> v (µm/s).

    r, p, r0 and r_t have shape (..., 2) and broadcast against each other (µm for positions,
    image axes; p unit-free with |p| <= 1, of which only the direction counts); v has the
    broadcast leading shape and 0 <= v <= v_max. ``law`` is the component form that the
    ensemble compiles; ``code`` is its index in the ensemble kernel's dispatch.
    """

    name: str
    law: Law
    code: int
    uses_alpha0: bool

    def __call__(
        self, r: ArrayLike, p: ArrayLike, r0: ArrayLike, r_t: ArrayLike, params: StrategyParams
    ) -> NDArray[np.float64]:
        x, y = _components("r", r)
        px, py = _components("p", p)
        x0, y0 = _components("r0", r0)
        xt, yt = _components("r_t", r_t)
        if np.any((xt == x0) & (yt == y0)):
            raise ValueError("the target r_t must differ from the start r0")
        shape = np.broadcast_shapes(x.shape, px.shape, x0.shape, xt.shape,
                                    np.shape(params.alpha0_rad))
        v = self.law(x, y, px, py, x0, y0, xt, yt, params.v_max_um_s, params.alpha0_rad,
                     params.target_diameter_um)
        return np.array(np.broadcast_to(np.asarray(v, dtype=np.float64), shape))

    def speed_one(
        self, r: Pair, p: Pair, r0: Pair, r_t: Pair, params: StrategyParams,
    ) -> float:
        """The same law for one particle, on plain numbers (the live loop's call: no array
        machinery). r_t must differ from r0."""
        return float(self.law(float(r[0]), float(r[1]), float(p[0]), float(p[1]),
                              float(r0[0]), float(r0[1]), float(r_t[0]), float(r_t[1]),
                              params.v_max_um_s, params.alpha0_rad, params.target_diameter_um))


STRATEGIES: MappingProxyType[str, Strategy] = MappingProxyType({
    s.name: s
    for s in (
        Strategy("onoff", onoff_law, 0, uses_alpha0=True),
        Strategy("linscl", linscl_law, 1, uses_alpha0=True),
        Strategy("mindev", mindev_law, 2, uses_alpha0=True),
        Strategy("always-on", always_on_law, 3, uses_alpha0=False),
        Strategy("off", off_law, 4, uses_alpha0=False),
    )
})


def get_strategy(name: str) -> Strategy:
    """The strategy called ``name``; ``ValueError`` naming the valid choices otherwise."""
    try:
        return STRATEGIES[name]
    except KeyError:
        raise ValueError(
            f"unknown strategy {name!r}; choose one of: {', '.join(STRATEGIES)}"
        ) from None
