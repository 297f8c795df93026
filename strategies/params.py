"""Parameters every strategy receives."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

#: The paper's time-optimal OnOff cone at l = 30 µm, 63 degrees.
DEFAULT_ALPHA0_RAD = math.radians(63.0)


@dataclass(frozen=True)
class StrategyParams:
    """What a navigation law needs besides the geometry.

    ``alpha0_rad`` may be a float or an array broadcastable to the number of particles, so one
    call evaluates a whole sweep of alpha0 values. It must lie in (0, pi]; the CLI and the config
    check that before a strategy sees it. Strategies that do not use alpha0 ignore it.
    """

    v_max_um_s: float = 0.2
    alpha0_rad: float | NDArray[np.float64] = DEFAULT_ALPHA0_RAD
    target_diameter_um: float = 4.2  # the paper's target circle; callers pass the configured one
