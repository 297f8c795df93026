"""The family of policy tables that ``navctl optimize`` searches: cones that depend on where the
particle is and where it is heading.

OnOff propels while alpha, the angle between p and the direction to the target, is inside a cone
of half-angle alpha0. Here the half-angle depends on three things the camera sees:

* how far the particle is from the target (``distance_um`` bins),
* how far it is from the line r0 -> r_T (bins of |lateral_um|),
* whether p takes it back towards the line or away from it (the sign of ``heading_deg``
  against the side of the line it is on).

So a particle beside the line and heading back to it may propel over a wide cone and one
heading away only over a narrow one (MinDev's idea, with the widths left to the optimiser).
The family is mirror-symmetric about the line by construction. A member is written as an
ordinary ``navctl-policy/1`` table over (distance_um, lateral_um, heading_deg, alpha_deg), with
1-degree alpha bins; its cones are whole degrees, and the cell of alpha in [a, a + 1) is on when
a + 1 <= the cone, i.e. alpha < cone (OnOff's alpha <= alpha0 but for alpha = alpha0 exactly).
The parameters and the family's bins are kept in the table's ``trained`` section, so a table
can be the start of a further search.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navctl.strategies.policy import PolicyTable

#: An edge far beyond any run (µm): the last bin of an axis reaches it (and beyond, clamped).
_FAR_UM = 100_000.0
MIN_CONE_DEG, MAX_CONE_DEG = 1.0, 180.0


@dataclass(frozen=True)
class ConeFamily:
    """Cones over (distance bin, |lateral| bin, back-to-the-line or not).

    ``distance_edges_um`` are the inner edges of the distance bins (increasing, > 0);
    ``lateral_edges_um`` those of |lateral| (increasing, > 0). A parameter vector holds one cone
    half-angle (degrees) per cell, in the order (distance bin, |lateral| bin, [away, back]).
    """

    distance_edges_um: tuple[float, ...] = (8.0,)
    lateral_edges_um: tuple[float, ...] = (0.5, 1.5)

    def __post_init__(self) -> None:
        for name in ("distance_edges_um", "lateral_edges_um"):
            edges = getattr(self, name)
            if any(e <= 0 for e in edges) or list(edges) != sorted(set(edges)):
                raise ValueError(f"{name} must be increasing numbers > 0, got {list(edges)}")

    @property
    def shape(self) -> tuple[int, int, int]:
        return (len(self.distance_edges_um) + 1, len(self.lateral_edges_um) + 1, 2)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def uniform(self, cone_deg: float) -> NDArray[np.float64]:
        """The parameters of OnOff with the cone ``cone_deg`` everywhere."""
        return np.full(self.size, float(cone_deg))

    def clip(self, cones_deg: NDArray[np.float64]) -> NDArray[np.float64]:
        """Whole degrees in [1, 180]: the cones a table can hold."""
        return np.clip(np.round(cones_deg), MIN_CONE_DEG, MAX_CONE_DEG)

    def table(self, cones_deg: NDArray[np.float64], name: str, description: str = "",
              trained: Mapping[str, Any] | None = None) -> PolicyTable:
        """The policy table of the parameters ``cones_deg`` (clipped, see :meth:`clip`)."""
        cones = self.clip(np.asarray(cones_deg, np.float64)).reshape(self.shape)
        n_d, n_l, _ = self.shape
        lateral = tuple(self.lateral_edges_um)
        lateral_edges = (-_FAR_UM, *(-e for e in reversed(lateral)), 0.0, *lateral, _FAR_UM)
        # lateral bin j (of 2 n_l): side = below the line for j < n_l; |lateral| level
        level = [n_l - 1 - j for j in range(n_l)] + list(range(n_l))
        below = [True] * n_l + [False] * n_l
        alpha_upper = np.arange(1.0, 181.0)  # alpha bin a is [a, a + 1) degrees
        values = np.zeros((n_d, 2 * n_l, 2, 180))
        for d in range(n_d):
            for j in range(2 * n_l):
                for h in range(2):  # heading bin 0: towards -e_y, 1: towards +e_y
                    back = (h == 1) if below[j] else (h == 0)
                    values[d, j, h] = alpha_upper <= cones[d, level[j], int(back)]
        return PolicyTable(
            name=name, description=description,
            features=("distance_um", "lateral_um", "heading_deg", "alpha_deg"),
            edges=((0.0, *self.distance_edges_um, _FAR_UM), lateral_edges,
                   (-180.0, 0.0, 180.0), tuple(float(a) for a in range(181))),
            speed_fraction=values,
            trained={"family": self.describe(), "cones_deg": cones.ravel().tolist()}
            | dict(trained or {}))

    def describe(self) -> dict[str, Any]:
        return {"kind": "cones", "distance_edges_um": list(self.distance_edges_um),
                "lateral_edges_um": list(self.lateral_edges_um),
                "order": "distance bin, |lateral| bin, [away from the line, back to it]"}

    @classmethod
    def of_table(cls, table: PolicyTable) -> tuple[ConeFamily, NDArray[np.float64]]:
        """The family and parameters a table of this family was made from (its ``trained``
        section); ValueError for a table that is not one."""
        family = table.trained.get("family")
        cones = table.trained.get("cones_deg")
        if not isinstance(family, Mapping) or family.get("kind") != "cones" or cones is None:
            raise ValueError(f"policy {table.name!r} is not of the optimiser's cone family "
                             "(no trained.family and trained.cones_deg)")
        made = cls(tuple(float(e) for e in family["distance_edges_um"]),
                   tuple(float(e) for e in family["lateral_edges_um"]))
        params = np.asarray(cones, np.float64)
        if params.shape != (made.size,):
            raise ValueError(f"policy {table.name!r}: {params.size} cones for a family of "
                             f"{made.size}")
        return made, params

