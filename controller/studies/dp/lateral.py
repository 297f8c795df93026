"""Bellman-optimal policies for the path deviation: the state (progress, lateral offset, heading,
tilt) in the run's path frame.

D is a root mean square over a run, sqrt(sum y_k^2 / steps), not a sum of step costs, so no
Bellman equation has mean D as its value. What dp solves is the additive objective next to it,

    J_lambda = E[ sum over steps of dt (1 + lambda y_k^2 + W_e I_k) ],

(y_k the lateral offset after step k, as the ensemble sums it for D; lambda in 1/µm^2): for
each lambda the policy that minimises J_lambda is a corner of the front of (E T, E sum y^2 dt),
and the ensemble measures its (T, D). Sweeping lambda gives the dp front; ``--weight-d W``
solves one lambda, from W by the first-order condition of mean(T + W D) (see
:func:`navctl.controller.studies.dp.front.lambda_for`), and the fresh runs measure the table.

The state x (progress along e_x from the start), y (offset along e_y), phi (heading of p from
e_x) and psi (tilt; |p| = cos psi) is the whole state of the model for this objective; the
lattice and its one-step kernel are in :mod:`navctl.controller.studies.dp._lateral_kernel`.
The target is the disc of radius sigma_T / 2 around (l, 0); a node inside it is absorbed (the
midpoint rule, as on the polar lattice). The walls of the lattice (``behind_um`` behind the
start, ``beyond_um`` past the target, ``side_um`` from the line) reflect, which shortens the
runs that reach them: the start value is a little below the model's, by an amount that falls
as the walls move out (on the test physics of ``tests/controller/test_dp_lateral.py``, 12 %
with walls 6 µm out, 0.8 % at 10 µm). The ensemble, which has no walls, measures the table.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navctl.controller.studies.dp import _lateral_kernel as kernel
from navctl.controller.studies.dp import _polar_kernel as polar_kernel
from navctl.controller.studies.dp.anderson import anderson, error_bound
from navctl.controller.studies.dp.polar import check_spacings, rotation_weights, step_costs
from navctl.controller.studies.ensemble import EnsembleSettings
from navctl.strategies.policy import MAX_CELLS, PolicyTable

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
#: The coarse problem (:attr:`LateralProblem.coarse`): a step this many times as long, on a
#: lattice twice as coarse on every axis; the coarse start is it solved to within COARSE_TOL_S.
COARSE_DT_FACTOR = 4
COARSE_TOL_S = 1.0
#: The two-level cycle of :meth:`LateralProblem.iterate`: this many Anderson sweeps on the
#: fine lattice, then a coarse correction of their error, solved in this many coarse sweeps
#: (each 1/16 of a fine one). Plain Anderson sweeps leave a smooth error that falls slowly
#: (at 100 µm it stalled near a residual of 0.01 s for 600 sweeps); the coarse lattice, whose
#: steps are COARSE_DT_FACTOR as long, removes most of it per correction. Measured with the
#: front's lattices and TOL_S, with a prototype of this cycle: at 30 µm, lambda
#: 0.01, 95 sweeps and 38 s (620 sweeps plain; 50 + 200 took 164 sweeps and 63 s, 10 + 50 88
#: and 33 s); at 100 µm, lambda 0.003, 158 sweeps and 221 s (50 + 200: 215 sweeps, 233 s),
#: where 450 plain sweeps had left every value within 72 s.
CYCLE_SWEEPS = 20
CORRECTION_SWEEPS = 100


@dataclass(frozen=True)
class LateralGrid:
    """Lattice spacings (µm for x and y, degrees for heading and tilt) and the walls (µm)."""

    h_um: float = 0.25
    h_phi_deg: float = 7.5
    h_psi_deg: float = 7.5
    behind_um: float = 6.0
    beyond_um: float = 6.0
    side_um: float = 14.0

    def label(self) -> str:
        return f"{self.h_um:g} µm x {self.h_phi_deg:g}° x {self.h_psi_deg:g}°"


@dataclass
class LateralSolution:
    grid: LateralGrid
    distance_um: float
    weight_y2: float
    values_s: FloatArray  # (n_phi, n_psi, n_x, n_y)
    action: IntArray
    start_value_s: float
    sweeps: int
    residual_s: float
    error_bound_s: float  # of every value (the stopping rule)
    converged: bool
    build_s: float
    solve_s: float
    start_bound_s: float = math.inf  # of the start value alone (see :meth:`LateralProblem.solve`)


def _outside(x_nodes: FloatArray, y_nodes: FloatArray, cx: float, radius: float
             ) -> FloatArray:
    """1 where the node is outside the disc (cx, 0), radius; 0 inside (absorbed).

    The midpoint rule, as the polar lattice absorbs: a cell's fraction outside would be a
    finer picture of the disc, but a walker that stays on a partly covered cell is absorbed
    with that fraction at every step it stays, which the continuous model never does (on
    l = 10 µm it made OnOff 4 % faster than the ensemble).
    """
    dist2 = (x_nodes[:, None] - cx) ** 2 + y_nodes[None, :] ** 2
    return np.asarray(dist2 >= radius * radius, np.float64)


def _stencil(mean: FloatArray, var: float, h: float, taps: int) -> tuple[IntArray, FloatArray]:
    lo = np.zeros(mean.shape, np.int64)
    w = np.zeros((*mean.shape, taps))
    buf = np.empty(taps)
    for idx in np.ndindex(mean.shape):
        # node-to-node displacements: the lattice n h, i.e. offset -h/2 + (n + 1/2) h
        lo[idx] = polar_kernel.sampled_gaussian(float(mean[idx]), var, h, -0.5 * h, taps, buf)
        w[idx] = buf
    return lo, w


class LateralProblem:
    """The lattice chain of one distance, grid and lambda (the stencils are built once)."""

    def __init__(self, distance_um: float, grid: LateralGrid, settings: EnsembleSettings,
                 weight_y2: float = 0.0, weight_e: float = 0.0,
                 speeds: tuple[float, ...] = (0.0, 1.0), coarse_levels: int = 1) -> None:
        began = time.perf_counter()
        self.grid, self.settings, self.distance_um = grid, settings, distance_um
        self.weight_y2, self.weight_e = weight_y2, weight_e
        self.speeds = np.asarray(speeds, np.float64)
        d = settings.diffusion
        dt = settings.dt_s
        self.radius = 0.5 * settings.target_diameter_um
        sigma = math.sqrt(2 * d.translational_um2_s * dt)
        eps = d.epsilon
        active_rot = math.sqrt(2 * d.rotational_1_s * dt)
        sig_cls = [math.sqrt(eps) * active_rot, active_rot] if eps != 1.0 else [active_rot]
        check_spacings([("position", grid.h_um, sigma, "µm"),
                        ("heading", math.radians(grid.h_phi_deg), min(sig_cls), "°"),
                        ("tilt", math.radians(grid.h_psi_deg), min(sig_cls), "°")])
        h = grid.h_um
        n_x = round((distance_um + grid.behind_um + grid.beyond_um) / h)
        n_y = round(grid.side_um / h)
        n_p = 2 * round(180.0 / grid.h_phi_deg)
        n_s = round(90.0 / grid.h_psi_deg)
        self.h = h
        self.h_phi, self.h_psi = 2 * math.pi / n_p, 0.5 * math.pi / n_s
        self.x_edges = -grid.behind_um + np.arange(n_x + 1) * h
        self.y_edges = np.arange(n_y + 1) * h
        self.x_nodes = 0.5 * (self.x_edges[1:] + self.x_edges[:-1])
        self.y_nodes = 0.5 * (self.y_edges[1:] + self.y_edges[:-1])
        self.phi_nodes = -math.pi + (np.arange(n_p) + 0.5) * self.h_phi
        self.psi_nodes = (np.arange(n_s) + 0.5) * self.h_psi
        self.mask = _outside(self.x_nodes, self.y_nodes, distance_um, self.radius)
        self.classes = np.array([int(eps != 1.0 and s > 0) for s in self.speeds], np.int64)
        self.phi_w = rotation_weights(sig_cls, self.h_phi)
        self.psi_w = rotation_weights(sig_cls, self.h_psi)
        # the translation of a step from heading j, tilt m under action a
        step_um = math.sqrt(2.0) * self.speeds * settings.v_max_um_s * dt
        c = np.cos(self.psi_nodes)[None, :, None]
        ax = step_um[None, None, :] * c * np.cos(self.phi_nodes)[:, None, None]
        ay = step_um[None, None, :] * c * np.sin(self.phi_nodes)[:, None, None]
        taps = 2 * math.ceil(4.5 * sigma / h) + 2
        self.sigma_um = sigma
        self.x_lo, self.x_w = _stencil(ax, sigma * sigma, h, taps)
        self.y_lo, self.y_w = _stencil(ay, sigma * sigma, h, taps)
        self.step_costs = step_costs(self.speeds * settings.v_max_um_s, settings, weight_e)
        # E y'^2 = (y + a_y)^2 + sigma^2: the lateral offset after the step, as D sums it
        y2 = (self.y_nodes[None, None, :, None] + ay[:, :, None, :]) ** 2 + sigma * sigma
        self.y2_step = np.ascontiguousarray(dt * y2)
        self.costs = np.ascontiguousarray(self.step_costs[None, None, None, :]
                                          + weight_y2 * self.y2_step)
        #: Coarse problems below this one (:attr:`coarse`: they start and correct the
        #: iteration); 0: none, the plain start and plain Anderson sweeps.
        self.coarse_levels = coarse_levels
        self.build_s = time.perf_counter() - began

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(heading, tilt, progress, lateral): the layout of values and actions."""
        return (len(self.phi_nodes), len(self.psi_nodes), len(self.x_nodes), len(self.y_nodes))

    def initial(self) -> FloatArray:
        """A start for the iteration: the distance at a typical 0.04 µm/s."""
        dist = np.hypot(self.x_nodes[:, None] - self.distance_um, self.y_nodes[None, :])
        base = np.maximum(dist - self.radius, 0.0) / (0.2 * self.settings.v_max_um_s)
        return np.ascontiguousarray(np.broadcast_to(base[None, None], self.shape))

    @cached_property
    def coarse(self) -> LateralProblem | None:
        """The same problem coarse in time and space: a step :data:`COARSE_DT_FACTOR` times as
        long, on a lattice twice as coarse on every axis (the steps' standard deviations grow
        as the square root of dt); None when ``coarse_levels`` is 0. It starts the iteration
        (:meth:`coarse_start`) and corrects it (:meth:`correction`)."""
        if self.coarse_levels <= 0:
            return None
        g = self.grid
        return LateralProblem(
            self.distance_um, replace(g, h_um=2 * g.h_um, h_phi_deg=2 * g.h_phi_deg,
                                      h_psi_deg=2 * g.h_psi_deg),
            replace(self.settings, dt_s=COARSE_DT_FACTOR * self.settings.dt_s),
            weight_y2=self.weight_y2, weight_e=self.weight_e, speeds=tuple(self.speeds),
            coarse_levels=self.coarse_levels - 1)

    def coarse_start(self) -> FloatArray:
        """A start for the iteration: :attr:`coarse` (itself started from a coarser one while
        ``coarse_levels`` lasts) solved to within COARSE_TOL_S and interpolated onto this
        lattice; :meth:`initial` without a coarse problem.

        From :meth:`initial`, value iteration spends most of its sweeps filling the values in:
        a sweep adds about one step to the horizon of the values, and the values are runs of
        thousands of steps. A coarse step is :data:`COARSE_DT_FACTOR` fine ones and a coarse
        sweep touches 1/16 of the nodes, so the values fill in for a small part of the cost.
        The start changes the sweeps only, not the fixed point or its error bound.
        """
        coarse = self.coarse
        if coarse is None:
            return self.initial()
        values = coarse.iterate(coarse.coarse_start(), coarse.costs, None, COARSE_TOL_S,
                                20000)[0]
        return _resample(values, coarse, self)

    def correction(self, residual: FloatArray, action: IntArray) -> FloatArray:
        """The coarse lattice's estimate of e = V_pi - V, the error of an iterate V whose
        residual under the policy pi = ``action`` is ``residual`` = T_pi V - V.

        e solves e = g + P_pi e, i.e. (I - P_pi) e = g. I - P is dt times minus the generator
        of the motion, so on the coarse lattice, whose step is COARSE_DT_FACTOR as long,
        (I - P_c) e = COARSE_DT_FACTOR g, with g and pi restricted by interpolation (a block
        mean where the lattices align; the coarse action the nearest to the block's mean).
        That is a policy evaluation of the costs COARSE_DT_FACTOR g, CORRECTION_SWEEPS coarse
        sweeps long, interpolated back. It corrects the smooth part of the error, which fine
        sweeps remove slowest; like the start, it changes the sweeps, not the fixed point or
        the error bound, which the fine sweeps after it measure.
        """
        coarse = self.coarse
        assert coarse is not None
        act = np.rint(_resample(action.astype(np.float64), self, coarse)).astype(np.int64)
        costs = COARSE_DT_FACTOR * _resample(residual, self, coarse)
        apply, _ = coarse.operator(np.zeros_like(coarse.costs), act)
        # no stopping rule: the costs have either sign, so no error bound; a fixed count
        error = anderson(lambda e: apply(e) + costs, None, np.zeros(coarse.shape), 0.0, 0.0,
                         CORRECTION_SWEEPS)[0]
        return _resample(error, coarse, self)

    def operator(self, costs: FloatArray, fixed: IntArray | None = None
                 ) -> tuple[Any, IntArray]:
        """T (the Bellman operator, or the policy ``fixed``'s) as a function of V, and the array
        it writes its minimising actions to.

        The function writes into two arrays of its own, in turn (a fresh array of this size a
        sweep cost about a seventh of the sweep, in page faults): a result stays valid
        through the next call, and is overwritten by the one after, which is all that
        :func:`anderson` and :meth:`iterate` keep of it."""
        fixed_arr = np.full((1, 1, 1, 1), -1, np.int64) if fixed is None else fixed
        by_action = np.ascontiguousarray(costs.transpose(0, 1, 3, 2))  # the kernel's layout
        w = np.empty((self.phi_w.shape[0], *self.shape))
        act = np.zeros(self.shape, np.int64)
        outs = [np.empty(self.shape), np.empty(self.shape)]

        def apply(v: FloatArray) -> FloatArray:
            outs.reverse()
            out = outs[0]
            kernel.rotate(np.ascontiguousarray(v), self.mask, self.phi_w, self.psi_w, w)
            kernel.bellman(w, by_action, self.classes, fixed_arr, self.x_lo, self.x_w,
                           self.y_lo, self.y_w, out, act)
            return out

        return apply, act

    def iterate(self, values: FloatArray, costs: FloatArray, fixed: IntArray | None,
                tol_s: float, max_sweeps: int
                ) -> tuple[FloatArray, int, float, float, bool, IntArray]:
        """Value iteration (or the evaluation of the policy ``fixed``) until the error bound is
        below ``tol_s`` (see :func:`anderson`), or ``max_sweeps`` fine sweeps (one fewer where
        the last would measure a residual left uncorrected): with a coarse problem, in cycles
        of CYCLE_SWEEPS Anderson sweeps and a :meth:`correction` (one more sweep measures the
        residual it corrects)."""
        apply, act = self.operator(costs, fixed)
        min_cost = float(np.min(costs))
        v = np.ascontiguousarray(values, np.float64)
        done = 0
        while True:
            budget = max_sweeps - done
            if self.coarse is not None:
                budget = min(budget, CYCLE_SWEEPS)
            # apply is T: its change is the residual r
            v, sweeps, r, bound, ok = anderson(apply, None, v, tol_s, min_cost, budget)
            done += sweeps
            if ok or done + 1 >= max_sweeps:  # a correction needs a fine sweep after it
                return v, done, r, bound, ok, act
            residual = apply(v) - v
            done += 1
            v = v + self.correction(residual, act if fixed is None else fixed)

    def start_index(self) -> tuple[int, int, int, int]:
        """The lattice cell of the start as the table looks it up (x = 0, y = 0+, phi = 0+,
        p = 1)."""
        i = int(np.searchsorted(self.x_edges, 0.0, side="right") - 1)
        return (self.shape[0] // 2, 0, i, 0)

    def start_value(self, values: FloatArray, action: int, costs: FloatArray | None = None
                    ) -> float:
        """Q(s0, action): one step from the exact start (0, 0, heading 0, in the plane); its
        cost is exact for :attr:`costs`, and for other ``costs`` that of the nearest node
        (y = h/2)."""
        d = self.settings.diffusion
        dt = self.settings.dt_s
        v = float(self.speeds[action] * self.settings.v_max_um_s)
        d_rot = d.rotational_1_s * (d.epsilon if v == 0 else 1.0)
        sig_rot = math.sqrt(2 * d_rot * dt)
        s2 = self.sigma_um ** 2

        def weights(nodes: FloatArray, mean: float, var: float) -> FloatArray:
            w = np.exp(-0.5 * (nodes - mean) ** 2 / var)
            return np.asarray(w / w.sum(), np.float64)

        wx = weights(self.x_nodes, math.sqrt(2.0) * v * dt, s2)
        y_full = np.concatenate([-self.y_nodes[::-1], self.y_nodes])
        wy = weights(y_full, 0.0, s2)
        wp = weights(self.phi_nodes, 0.0, sig_rot ** 2)
        ws = weights(self.psi_nodes, 0.0, sig_rot ** 2)  # a Gaussian at 0, folded: a half one
        vm = values * self.mask[None, None]
        full = np.concatenate([vm[::-1, :, :, ::-1], vm], axis=3)
        expected = float(np.einsum("j,m,i,k,jmik->", wp, ws, wx, wy, full))
        if costs is None:
            step = float(self.step_costs[action]) + self.weight_y2 * dt * s2
        else:
            step = float(costs[self.shape[0] // 2, 0, 0, action])
        return step + expected

    def solve(self, tol_s: float = 0.05, max_sweeps: int = 20000,
              initial: FloatArray | None = None) -> LateralSolution:
        """Value iteration to the error bound ``tol_s`` of every value, or ``max_sweeps``;
        the solution carries both that bound and the start value's own, r V(s0) / (c - r)
        (r the last residual, c the smallest step cost), which is smaller where the values
        are larger than at the start (behind it, far from the line)."""
        began = time.perf_counter()
        v0 = self.coarse_start() if initial is None else initial
        v, sweeps, delta, bound, ok, act = self.iterate(v0, self.costs, None, tol_s, max_sweeps)
        start = self.start_value(v, int(act[self.start_index()]))
        # the bound of anderson() at one state s, N(s) <= V(s) / (c - r): the start value
        # averages the values one step on, each at most r V(s') / (c - r), and exceeds them
        start_bound = error_bound(delta, start, float(np.min(self.costs)))
        return LateralSolution(self.grid, self.distance_um, self.weight_y2, v, act, start,
                               sweeps, delta, bound, ok, self.build_s,
                               time.perf_counter() - began, start_bound)

    def evaluate(self, action: IntArray, costs: FloatArray, tol_s: float = 0.05,
                 max_sweeps: int = 20000, initial: FloatArray | None = None
                 ) -> tuple[float, FloatArray, bool]:
        """The start value of the policy ``action`` (an action per node) for the step costs
        ``costs`` (shaped as :attr:`costs`)."""
        v0 = self.initial() if initial is None else initial
        v, _, _, _, ok, _ = self.iterate(v0, costs, action, tol_s, max_sweeps)
        return self.start_value(v, int(action[self.start_index()]), costs), v, ok

    def time_costs(self) -> FloatArray:
        """Step costs of T alone (dt a step), to evaluate a policy's E[T]."""
        return np.ascontiguousarray(np.full(self.costs.shape, self.settings.dt_s))

    def y2_costs(self) -> FloatArray:
        """Step costs dt E[y'^2]: a policy's E[sum y^2 dt] (µm^2 s)."""
        return self.y2_step

    def cone_action(self, alpha0_deg: float) -> IntArray:
        """OnOff alpha0 on this lattice: full speed where the angle between p and the
        direction to the target is below alpha0."""
        on = int(np.argmax(self.speeds))
        bearing = np.arctan2(-self.y_nodes[None, :], self.distance_um - self.x_nodes[:, None])
        diff = self.phi_nodes[None, None, :] - bearing[:, :, None]
        alpha = np.abs(np.angle(np.exp(1j * diff)))
        act = np.where(alpha < math.radians(alpha0_deg), on, 0).transpose(2, 0, 1)[:, None]
        return np.ascontiguousarray(np.broadcast_to(act, self.shape), np.int64)


def _resample(values: FloatArray, src: LateralProblem, dst: LateralProblem) -> FloatArray:
    """Values on the lattice of ``src`` linearly interpolated to that of ``dst`` (heading
    periodic; the other axes held past their end nodes)."""
    for axis, (a, b) in enumerate([(src.phi_nodes, dst.phi_nodes),
                                   (src.psi_nodes, dst.psi_nodes),
                                   (src.x_nodes, dst.x_nodes), (src.y_nodes, dst.y_nodes)]):
        values = _interpolate(values, axis, a, b, 2 * math.pi if axis == 0 else None)
    return np.ascontiguousarray(values)


def _interpolate(values: FloatArray, axis: int, src: FloatArray, dst: FloatArray,
                 period: float | None) -> FloatArray:
    """``values`` (nodes ``src`` along ``axis``) linearly interpolated to the nodes ``dst``:
    periodic with ``period``, else held constant past the end nodes."""
    if period is not None:
        src = np.concatenate([src[-1:] - period, src, src[:1] + period])
        values = np.concatenate([np.take(values, [-1], axis), values,
                                 np.take(values, [0], axis)], axis=axis)
    i = np.clip(np.searchsorted(src, dst) - 1, 0, len(src) - 2)
    t = np.clip((dst - src[i]) / (src[i + 1] - src[i]), 0.0, 1.0)
    shape = [1] * values.ndim
    shape[axis] = len(dst)
    lo, hi = np.take(values, i, axis), np.take(values, i + 1, axis)
    return np.asarray(lo + (hi - lo) * t.reshape(shape), np.float64)


def _merge_runs(values: NDArray[Any], edges: FloatArray, axis: int
                ) -> tuple[NDArray[Any], FloatArray]:
    """Merge runs of identical adjacent slabs along ``axis`` (their edges in between go)."""
    n = values.shape[axis]
    keep = [0] + [i for i in range(1, n)
                  if not np.array_equal(np.take(values, i, axis), np.take(values, i - 1, axis))]
    new_edges = np.concatenate([edges[keep], edges[-1:]])
    return np.take(values, keep, axis), new_edges


def _pair_counts(values: NDArray[Any], axis: int) -> IntArray:
    """The number of differing cells between each pair of adjacent slabs along ``axis``."""
    moved = np.moveaxis(values, axis, 0)
    return np.asarray(np.count_nonzero(moved[1:] != moved[:-1],
                                       axis=tuple(range(1, values.ndim))), np.int64)


def _coarsen(values: NDArray[Any], edges: list[FloatArray], max_cells: int
             ) -> tuple[NDArray[Any], list[FloatArray]]:
    """Merge adjacent slabs, on whichever axis they are most alike (the fewest differing cells
    per cell of the slab; the merged slab keeps the first's values), until the array has at
    most ``max_cells`` cells: the lossy step, used only when the exact merge does not fit.

    The counts of differing cells are kept up to date, not counted again after each merge:
    merging slab i + 1 into slab i on one axis replaces that axis's two pairs around it by the
    pair (i, i + 2), and takes the cells of slab i + 1 out of every other axis's counts."""
    edges = [np.asarray(e, np.float64) for e in edges]
    counts = [_pair_counts(values, axis) for axis in range(values.ndim)]
    while values.size > max_cells:
        best: tuple[float, int, int] | None = None
        for axis in range(values.ndim):
            if values.shape[axis] <= 2:
                continue
            differing = counts[axis] / (values.size / values.shape[axis])
            i = int(np.argmin(differing))
            if best is None or differing[i] < best[0]:
                best = (float(differing[i]), axis, i)
        if best is None:
            break
        _, axis, i = best
        gone = np.take(values, [i + 1], axis)
        for other in range(values.ndim):
            if other != axis:
                counts[other] = counts[other] - _pair_counts(gone, other)
        values = np.delete(values, i + 1, axis)
        edges[axis] = np.delete(edges[axis], i + 1)
        c = counts[axis]
        if i + 1 < len(c):  # slab i + 2 is now slab i + 1, beside slab i
            joined = _pair_counts(np.take(values, [i, i + 1], axis), axis)
            counts[axis] = np.concatenate([c[:i], joined, c[i + 2:]])
        else:
            counts[axis] = c[:i]
    return values, edges


def table(problem: LateralProblem, solution: LateralSolution, name: str, description: str,
          trained: dict[str, Any], max_cells: int = MAX_CELLS,
          window_um: tuple[float, float, float] = (3.0, 4.0, 8.0)) -> PolicyTable:
    """The policy as a navctl-policy/1 table on (progress_um, lateral_um, heading_deg,
    p_fraction): the lattice's cells over signed y (the mirror of the lattice's y >= 0).

    The table covers the window where runs go, ``window_um`` = (behind the start, past the
    target, from the line) in µm, clipped to the lattice (outside it the lookup takes the
    edge bins); runs of identical slabs are merged on every axis, and if that does not fit
    ``max_cells`` the most alike adjacent slabs are merged (:func:`_coarsen`): then the table
    is not exactly the lattice's policy, and its measurement says by how much."""
    fractions = problem.speeds[solution.action].transpose(2, 3, 0, 1)  # (x, y, phi, psi)
    n_p, n_s = fractions.shape[2:]
    behind, beyond, side = window_um
    keep_x = (problem.x_edges[1:] > -behind) & (problem.x_edges[:-1] < problem.distance_um
                                                 + beyond)
    keep_y = problem.y_edges[:-1] < side
    fractions = fractions[keep_x][:, keep_y]
    x_edges = np.concatenate([problem.x_edges[:-1][keep_x],
                              problem.x_edges[1:][keep_x][-1:]])
    y_half = np.concatenate([problem.y_edges[:-1][keep_y], problem.y_edges[1:][keep_y][-1:]])
    mirrored = fractions[:, ::-1, ::-1, :]  # y < 0: the cell -(k+1)h..-kh, heading mirrored
    full = np.concatenate([mirrored, fractions], axis=1)[:, :, :, ::-1]  # p increasing
    y_edges = np.concatenate([-y_half[::-1], y_half[1:]])
    a_edges = np.linspace(-180.0, 180.0, n_p + 1)
    p_edges = np.cos(np.linspace(0.5 * math.pi, 0.0, n_s + 1))
    p_edges[0], p_edges[-1] = 0.0, 1.0
    edges = [x_edges, y_edges, a_edges, p_edges]
    for axis in range(4):
        full, edges[axis] = _merge_runs(full, edges[axis], axis)
    full, edges = _coarsen(full, edges, max_cells)
    return PolicyTable(name=name, features=("progress_um", "lateral_um", "heading_deg",
                                            "p_fraction"),
                       edges=tuple(tuple(float(e) for e in axis) for axis in edges),
                       speed_fraction=np.ascontiguousarray(full, np.float64),
                       description=description, trained=trained)
