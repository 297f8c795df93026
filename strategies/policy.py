"""Policy tables (``navctl-policy/1``): a speed fraction looked up over bins of a few features.

A table has 1 to 4 axes, each a feature of the geometry and strictly increasing edges, and a
value in [0, 1] per cell; v = v_max x value. The features, in the run's image axes (µm), with
e_x = (r_T - r0) / |r_T - r0| and e_y = e_x turned by +90 degrees, (-e_x.y, e_x.x), as MinDev's
path frame:

* ``distance_um`` = |r_T - r|;
* ``alpha_deg`` = unsigned angle between p and r_T - r, in [0, 180];
* ``progress_um`` = (r - r0) . e_x;  ``lateral_um`` = (r - r0) . e_y;
* ``heading_deg`` = signed angle from e_x to p, in (-180, 180], positive towards e_y;
* ``p_fraction`` = |p|.

Lookup: on each axis the bin i with edges[i] <= value < edges[i+1]; a value below the first
edge takes the first bin, one at or above the last edge the last bin. v = 0 when |p| = 0 or
r = r_T. Angles are degrees in the file and radians inside: the edges of the two angle features
are converted once, so an ``alpha_deg`` axis with an edge at 63 decides exactly as OnOff 63
(alpha <= alpha0 on; the table is on for alpha < 63, off from 63: the two differ only at
alpha = 63 exactly).

The lookup (:func:`policy_speed`) is written for one particle on plain numbers with ``math``
and loops, so that the live loop calls it directly (a few µs) and the ensemble kernel compiles
the *same source* with numba; :class:`Policy` evaluates it over arrays for tests and plots.
No I/O here: reading and writing the files is the controller's.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from navctl.strategies.params import StrategyParams

FORMAT = "navctl-policy/1"
#: The features, in the order of their codes in the compiled table.
FEATURES = ("distance_um", "alpha_deg", "progress_um", "lateral_um", "heading_deg", "p_fraction")
_ANGLES = ("alpha_deg", "heading_deg")
MAX_AXES = 4
#: Cells of a table at most (a table is looked up, not stored: 2**20 cells is already 8 MiB).
MAX_CELLS = 1 << 20
#: The kernel's dispatch code of a policy (after the five named strategies' 0..4).
POLICY_CODE = 5


class CompiledPolicy(NamedTuple):
    """A table as flat arrays for :func:`policy_speed` (and the numba kernel).

    ``features[k]`` is the code of axis k (its index in :data:`FEATURES`); its edges are
    ``edges[offsets[k]:offsets[k + 1]]`` (radians for angles); the cell of bin indices
    (i_0, ..., i_k) is ``values[sum(i_k * strides[k])]``.
    """

    features: NDArray[np.int64]
    edges: NDArray[np.float64]
    offsets: NDArray[np.int64]
    strides: NDArray[np.int64]
    values: NDArray[np.float64]


@dataclass(frozen=True)
class PolicyTable:
    """One ``navctl-policy/1`` table (validated on construction; see the module docstring)."""

    name: str
    features: tuple[str, ...]
    edges: tuple[tuple[float, ...], ...]
    speed_fraction: NDArray[np.float64]
    description: str = ""
    trained: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 1 <= len(self.features) <= MAX_AXES:
            raise ValueError(f"a policy table has 1 to {MAX_AXES} axes, got "
                             f"{len(self.features)}")
        if len(self.edges) != len(self.features):
            raise ValueError(f"{len(self.features)} features but {len(self.edges)} edge lists")
        for k, (feature, edges) in enumerate(zip(self.features, self.edges, strict=True)):
            if feature not in FEATURES:
                raise ValueError(f"axis {k}: unknown feature {feature!r}; choose one of: "
                                 f"{', '.join(FEATURES)}")
            if len(edges) < 2:
                raise ValueError(f"axis {k} ({feature}): at least 2 edges (one bin), got "
                                 f"{len(edges)}")
            if not all(math.isfinite(e) for e in edges):
                raise ValueError(f"axis {k} ({feature}): edges must be finite numbers")
            if any(b <= a for a, b in itertools.pairwise(edges)):
                raise ValueError(f"axis {k} ({feature}): edges must be strictly increasing, "
                                 f"got {list(edges)}")
        shape = tuple(len(e) - 1 for e in self.edges)
        if math.prod(shape) > MAX_CELLS:
            raise ValueError(f"a table of {math.prod(shape)} cells is too large (at most "
                             f"{MAX_CELLS})")
        values = self.speed_fraction
        if values.shape != shape:
            raise ValueError(f"speed_fraction has shape {list(values.shape)}, but the edges "
                             f"give {list(shape)} (one value per bin: len(edges) - 1 per axis)")
        if not (np.all(np.isfinite(values)) and np.all((values >= 0) & (values <= 1))):
            raise ValueError("speed_fraction values must be numbers in [0, 1]")

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(e) - 1 for e in self.edges)

    @classmethod
    def from_mapping(cls, data: Any) -> PolicyTable:
        """A table from its JSON object; ``ValueError`` with one line naming what is wrong."""
        if not isinstance(data, Mapping):
            raise ValueError("a policy table is a JSON object")
        if data.get("format") != FORMAT:
            raise ValueError(f"format must be {FORMAT!r}, got {data.get('format')!r}")
        axes = data.get("axes")
        if not isinstance(axes, Sequence) or isinstance(axes, str) or not all(
                isinstance(a, Mapping) and "feature" in a and "edges" in a for a in axes):
            raise ValueError('axes must be a list of {"feature": F, "edges": [...]} objects')
        if not 1 <= len(axes) <= MAX_AXES:
            raise ValueError(f"a policy table has 1 to {MAX_AXES} axes, got {len(axes)}")
        edges = tuple(_numbers(a["edges"], f"axis {k}: edges") for k, a in enumerate(axes))
        shape = tuple(len(e) - 1 for e in edges)
        if any(n < 1 for n in shape):
            raise ValueError("every axis needs at least 2 edges (one bin)")
        if math.prod(shape) > MAX_CELLS:
            raise ValueError(f"a table of {math.prod(shape)} cells is too large (at most "
                             f"{MAX_CELLS})")
        values = np.array(_cells(data.get("speed_fraction"), shape), np.float64).reshape(shape)
        trained = data.get("trained", {})
        return cls(name=str(data.get("name", "")), features=tuple(str(a["feature"]) for a in axes),
                   edges=edges, speed_fraction=values,
                   description=str(data.get("description", "")),
                   trained=trained if isinstance(trained, Mapping) else {})

    def to_mapping(self) -> dict[str, Any]:
        """The JSON object of the table (``navctl-policy/1``)."""
        return {"format": FORMAT, "name": self.name, "description": self.description,
                "axes": [{"feature": f, "edges": list(e)}
                         for f, e in zip(self.features, self.edges, strict=True)],
                "speed_fraction": self.speed_fraction.tolist(), "trained": dict(self.trained)}

    def compiled(self) -> CompiledPolicy:
        flat: list[float] = []
        offsets = [0]
        for feature, edges in zip(self.features, self.edges, strict=True):
            flat.extend(math.radians(e) if feature in _ANGLES else e for e in edges)
            offsets.append(len(flat))
        shape = self.shape
        strides = [math.prod(shape[k + 1:]) for k in range(len(shape))]
        return CompiledPolicy(np.array([FEATURES.index(f) for f in self.features], np.int64),
                              np.array(flat, np.float64), np.array(offsets, np.int64),
                              np.array(strides, np.int64),
                              np.ascontiguousarray(self.speed_fraction, np.float64).ravel())


def feature_value(code: int, x: float, y: float, px: float, py: float, x0: float, y0: float,
                  xt: float, yt: float) -> float:
    """The feature ``FEATURES[code]`` of one particle (angles in radians)."""
    if code == 0:
        return math.hypot(xt - x, yt - y)
    if code == 1:
        dx, dy = xt - x, yt - y
        return math.atan2(abs(px * dy - py * dx), px * dx + py * dy)
    if code == 5:
        return math.hypot(px, py)
    length = math.hypot(xt - x0, yt - y0)
    ex, ey = (xt - x0) / length, (yt - y0) / length
    if code == 2:
        return (x - x0) * ex + (y - y0) * ey
    if code == 3:
        return (x - x0) * -ey + (y - y0) * ex
    heading = math.atan2(ex * py - ey * px, ex * px + ey * py)
    return math.pi if heading <= -math.pi else heading


def bin_index(value: float, edges: Any, lo: int, hi: int) -> int:
    """The bin of ``value`` among the edges ``edges[lo:hi]`` (clamped to the first and last
    bin): the number of inner edges <= value, by bisection."""
    a, b = lo + 1, hi - 1  # the inner edges edges[a:b]
    while a < b:
        mid = (a + b) // 2
        if edges[mid] <= value:
            a = mid + 1
        else:
            b = mid
    return a - (lo + 1)


def policy_speed(x: float, y: float, px: float, py: float, x0: float, y0: float, xt: float,
                 yt: float, v_max: float, features: Any, edges: Any, offsets: Any, strides: Any,
                 values: Any) -> float:
    """v (µm/s) of one particle under a compiled table (see :class:`CompiledPolicy`: its
    arrays, or the same as Python lists)."""
    if px * px + py * py <= 0.0 or (x == xt and y == yt):
        return 0.0
    cell = 0
    for k in range(len(features)):
        value = feature_value(features[k], x, y, px, py, x0, y0, xt, yt)
        cell += bin_index(value, edges, offsets[k], offsets[k + 1]) * strides[k]
    return float(v_max * values[cell])


@dataclass(frozen=True)
class Policy:
    """A policy table as a strategy: the same calls as :class:`navctl.strategies.registry.Strategy`.

    ``name`` is what the command line gave (``policy:NAME`` or ``policy:PATH``); alpha0 and the
    target diameter in the params are not used, only v_max.
    """

    name: str
    table: PolicyTable
    code: int = POLICY_CODE
    uses_alpha0: bool = False
    arrays: CompiledPolicy = field(init=False, repr=False, compare=False)
    _lists: tuple[list[Any], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "arrays", self.table.compiled())
        # the same lookup on Python lists: indexing a list is 3x faster than a numpy array
        object.__setattr__(self, "_lists", tuple(a.tolist() for a in self.arrays))

    def speed_one(self, r: Sequence[float] | NDArray[np.float64],
                  p: Sequence[float] | NDArray[np.float64],
                  r0: Sequence[float] | NDArray[np.float64],
                  r_t: Sequence[float] | NDArray[np.float64], params: StrategyParams) -> float:
        """v for one particle on plain numbers (the live loop's call)."""
        return float(policy_speed(float(r[0]), float(r[1]), float(p[0]), float(p[1]),
                                  float(r0[0]), float(r0[1]), float(r_t[0]), float(r_t[1]),
                                  params.v_max_um_s, *self._lists))

    def __call__(self, r: ArrayLike, p: ArrayLike, r0: ArrayLike, r_t: ArrayLike,
                 params: StrategyParams) -> NDArray[np.float64]:
        """v over arrays of shape (..., 2) that broadcast (one lookup per particle)."""
        parts = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (r, p, r0, r_t)))
        if parts[0].ndim == 0 or parts[0].shape[-1] != 2:
            raise ValueError(f"r, p, r0 and r_t must be 2-vectors with shape (..., 2), got "
                             f"{parts[0].shape}")
        r_, p_, r0_, rt_ = (a.reshape(-1, 2) for a in parts)
        if np.any(np.all(rt_ == r0_, axis=1)):
            raise ValueError("the target r_t must differ from the start r0")
        v = [self.speed_one(a, b, c, d, params) for a, b, c, d in zip(r_, p_, r0_, rt_,
                                                                     strict=True)]
        return np.array(v, np.float64).reshape(parts[0].shape[:-1])


def _number(value: Any, what: str) -> float:
    """A JSON number as a float: not a string, not a boolean, finite."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{what} must be numbers, got {str(value)[:40]!r}")
    try:
        number = float(value)
    except OverflowError:
        raise ValueError(f"{what} must be finite numbers, got one of "
                         f"{len(str(value))} digits") from None
    if not math.isfinite(number):
        raise ValueError(f"{what} must be finite numbers, got {value!r}")
    return number


def _numbers(value: Any, what: str) -> tuple[float, ...]:
    if not isinstance(value, list):
        raise ValueError(f"{what} must be a list of numbers, got {type(value).__name__}")
    return tuple(_number(v, what) for v in value)


def _cells(value: Any, shape: tuple[int, ...]) -> list[float]:
    """The values of nested lists of ``shape`` (validated level by level, iteratively: no
    recursion, whatever the nesting), flattened row-major."""
    level: list[Any] = [value]
    for depth, n in enumerate(shape):
        nxt: list[Any] = []
        for item in level:
            if not isinstance(item, list) or len(item) != n:
                found = f"a list of {len(item)}" if isinstance(item, list) else \
                    type(item).__name__
                raise ValueError(f"speed_fraction must be nested lists of shape "
                                 f"{list(shape)} (one value per bin), got {found} at depth "
                                 f"{depth}")
            nxt.extend(item)
        level = nxt
    return [_number(v, "speed_fraction values (in [0, 1])") for v in level]
