"""Figures of merit T, D, E, S (paper, "Figures of merit"), accumulated step by step.

A run is a sequence of N steps of length dt. Step i (i = 1..N) takes the particle from r_{i-1}
to r_i while the commanded intensity I_i is on (the intensity decided at r_{i-1}).

* T = N dt, the time to target (s);
* D = sqrt((1/N) sum_i y_i^2), the rms signed distance y_i of r_i from the line r0 -> r_T (µm);
* E = sum_i I_i dt, the delivered propulsion energy per area (J/mm²);
* S = sum_i |r_i - r_{i-1}|, the path length (µm).

The start r_0 = r0 does not enter D (its y is 0 by definition). The same
:class:`MeritAccumulator` serves the ensemble (thousands of particles), the live loop (one) and
replay, so there is one definition of each figure.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FiguresOfMerit:
    """T (s), D (µm), E (J/mm²), S (µm) and the step count N, one entry per particle."""

    time_s: FloatArray
    deviation_um: FloatArray
    energy_j_mm2: FloatArray
    path_um: FloatArray
    steps: NDArray[np.int64]


def step_terms(
    x_before: Any, y_before: Any, x_after: Any, y_after: Any,
    x0: Any, y0: Any, nx: Any, ny: Any, intensity: Any, dt_s: Any,
) -> tuple[Any, Any, Any]:
    """What one step adds to the sums behind D, E and S: (y_i^2, I_i dt, |r_i - r_{i-1}|).

    (nx, ny) is e_y of the path frame. Numbers or arrays, arithmetic and ufuncs only: the
    ensemble kernel compiles this same function with numba.
    """
    y = (x_after - x0) * nx + (y_after - y0) * ny
    dx, dy = x_after - x_before, y_after - y_before
    return y * y, intensity * dt_s, np.sqrt(dx * dx + dy * dy)


def figures_from_sums(
    steps: NDArray[np.int64], sum_y2: FloatArray, energy: FloatArray, path: FloatArray,
    dt_s: float,
) -> FiguresOfMerit:
    """T, D, E, S from the running sums; D is NaN where no step was made."""
    with np.errstate(invalid="ignore", divide="ignore"):
        deviation = np.where(steps > 0, np.sqrt(sum_y2 / steps), np.nan)
    return FiguresOfMerit(
        time_s=np.asarray(steps * dt_s, dtype=np.float64),
        deviation_um=deviation,
        energy_j_mm2=np.array(energy, dtype=np.float64),
        path_um=np.array(path, dtype=np.float64),
        steps=np.array(steps, dtype=np.int64),
    )


def _unit_normal(r0: FloatArray, r_t: FloatArray) -> FloatArray:
    """e_y of the path frame: (r_T - r0) / |r_T - r0| rotated by +90 degrees (image axes)."""
    path = r_t - r0
    length = np.hypot(path[..., 0], path[..., 1])[..., np.newaxis]
    if np.any(length == 0.0):
        raise ValueError("the target must differ from the start (r_T == r0)")
    e_x = path / length
    return np.stack([-e_x[..., 1], e_x[..., 0]], axis=-1)


class MeritAccumulator:
    """Running sums for T, D, E, S of ``n`` particles.

    ``r0_um`` and ``r_t_um`` are shape (2,) for a common path or (n, 2) for one each.
    """

    def __init__(self, r0_um: ArrayLike, r_t_um: ArrayLike, dt_s: float, n: int = 1) -> None:
        self.dt_s = float(dt_s)
        self._r0 = np.asarray(r0_um, dtype=np.float64)
        self._e_y = _unit_normal(self._r0, np.asarray(r_t_um, dtype=np.float64))
        self.steps = np.zeros(n, dtype=np.int64)
        self._sum_y2 = np.zeros(n)
        self._energy = np.zeros(n)
        self._path = np.zeros(n)

    def deviation_um(self, r_um: ArrayLike) -> FloatArray:
        """Signed distance (µm) of r from the line r0 -> r_T, positive on the +e_y side."""
        rel = np.asarray(r_um, dtype=np.float64) - self._r0
        return rel[..., 0] * self._e_y[..., 0] + rel[..., 1] * self._e_y[..., 1]

    def add_step(
        self,
        r_before_um: ArrayLike,
        r_after_um: ArrayLike,
        intensity_w_mm2: ArrayLike,
        active: NDArray[np.bool_] | None = None,
    ) -> None:
        """Account one step; particles where ``active`` is False are left untouched."""
        before = np.asarray(r_before_um, dtype=np.float64)
        after = np.asarray(r_after_um, dtype=np.float64)
        y2, energy, ds = step_terms(
            before[..., 0], before[..., 1], after[..., 0], after[..., 1],
            self._r0[..., 0], self._r0[..., 1], self._e_y[..., 0], self._e_y[..., 1],
            np.asarray(intensity_w_mm2, dtype=np.float64), self.dt_s,
        )
        weight = np.ones(len(self.steps), dtype=bool) if active is None else active
        self.steps += weight
        self._sum_y2 += weight * y2
        self._energy += weight * energy
        self._path += weight * ds

    def result(self) -> FiguresOfMerit:
        """The figures so far. D is NaN for a particle that has made no step."""
        return figures_from_sums(self.steps, self._sum_y2, self._energy, self._path, self.dt_s)


def combined(parts: Sequence[MeritAccumulator]) -> FiguresOfMerit:
    """The figures of a run made of several legs (one accumulator each, one particle): T, E
    and S add up, D is the rms deviation over all steps, each from its own leg's line."""
    steps = np.sum([p.steps for p in parts], axis=0)
    return figures_from_sums(steps, np.sum([p._sum_y2 for p in parts], axis=0),
                             np.sum([p._energy for p in parts], axis=0),
                             np.sum([p._path for p in parts], axis=0), parts[0].dt_s)


def from_trajectory(
    positions_um: ArrayLike,
    r0_um: ArrayLike,
    r_t_um: ArrayLike,
    dt_s: float,
    intensities_w_mm2: ArrayLike | None = None,
) -> FiguresOfMerit:
    """Figures of one trajectory r_0..r_N (shape (N+1, 2)); I_1..I_N (shape (N,)) if known.

    Without intensities E is reported as NaN.
    """
    r = np.asarray(positions_um, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != 2:
        raise ValueError(f"positions must have shape (N+1, 2), got {r.shape}")
    n_steps = len(r) - 1
    known = intensities_w_mm2 is not None
    intensity = np.asarray(intensities_w_mm2 if known else np.zeros(n_steps), dtype=np.float64)
    if intensity.shape != (n_steps,):
        raise ValueError(f"need {n_steps} intensities for {n_steps} steps, got {intensity.shape}")
    acc = MeritAccumulator(r0_um, r_t_um, dt_s, n=1)
    for i in range(n_steps):
        acc.add_step(r[i], r[i + 1], intensity[i])
    merit = acc.result()
    if known:
        return merit
    return FiguresOfMerit(
        merit.time_s, merit.deviation_um, np.full(1, np.nan), merit.path_um, merit.steps
    )
