"""Bellman-optimal policies for mean(T + W_e E) on the state (distance, alpha, tilt).

For the objectives T and E the state s = (r, alpha, psi) is sufficient: r = |r_T - r| the
distance to the target, alpha in [0, pi] the unsigned angle between p and r_T - r, psi in
[0, pi/2] the tilt folded by the symmetries of the model (|p| = |cos psi|, and psi's law is
symmetric), so that the p_fraction is cos psi. The value V(s) = E[sum of the step costs until
arrival] solves the Bellman equation

    V(s) = min_v [ dt + W_e I(v) dt + E_v V(s') ],   V = 0 inside the target,

over the speeds v in ``speeds`` (fractions of v_max; I(v) the calibrated intensity, 0 at
v = 0). The one-step law is the model's (:mod:`navctl.sim_camera.physics`), discretised on a
lattice as :mod:`navctl.controller.studies.dp._polar_kernel` describes; the solver is
Gauss-Seidel value iteration from the target outwards.

Convergence: Gauss-Seidel sweeps mixed by Anderson acceleration, until the error bound of
:func:`navctl.controller.studies.dp.anderson.anderson` is below ``tol_s``. The time limit of the
ensemble is not in the state: with V in the thousands of seconds and a limit of 6 h, runs that
reach it are a fraction of a per mille, which the ensemble measurement shows.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navctl.controller.studies.dp import _polar_kernel as kernel
from navctl.controller.studies.dp.anderson import anderson
from navctl.controller.studies.ensemble import EnsembleSettings
from navctl.hardware.calibration import intensity_for_speed
from navctl.strategies.policy import PolicyTable

FloatArray = NDArray[np.float64]
#: Lattice spacing at most this many standard deviations of the step it samples (beyond it a
#: sampled Gaussian no longer keeps its mean and variance).
MAX_SPACING_SIGMAS = 1.6


def check_spacings(checks: Sequence[tuple[str, float, float, str]]) -> None:
    """ValueError (one line) for a lattice spacing h more than :data:`MAX_SPACING_SIGMAS`
    times the standard deviation sigma of the step it samples; ``checks`` are (what, h,
    sigma, unit), h and sigma in µm, or in rad when the unit is "°" (shown in degrees)."""
    for what, h, sigma, unit in checks:
        if not h <= MAX_SPACING_SIGMAS * sigma:
            shown = (h, sigma) if unit == "µm" else (math.degrees(h), math.degrees(sigma))
            raise ValueError(
                f"dp: the {what} lattice spacing {shown[0]:.3g} {unit} is more than "
                f"{MAX_SPACING_SIGMAS} times the step's standard deviation "
                f"({shown[1]:.3g} {unit}); use a finer grid (or D_T, D_R, epsilon "
                "large enough)")


def rotation_weights(sigmas: Sequence[float], h: float) -> FloatArray:
    """One row of lattice-sampled N(0, sigma^2) weights per rotation class, all on the offsets
    of the widest (so that the classes stack)."""
    half = math.ceil(4.5 * max(sigmas) / h)
    offsets = (np.arange(2 * half + 1) - half) * h
    w = np.exp(-0.5 * (offsets[None, :] / np.asarray(sigmas)[:, None]) ** 2)
    return np.asarray(w / w.sum(axis=1, keepdims=True), np.float64)


def step_costs(speeds_um_s: FloatArray, settings: EnsembleSettings,
               weight_e: float) -> FloatArray:
    """dt (1 + W_e I(v)) per speed (s): the time of a step and its weighted energy, I the
    calibrated intensity (0 at v = 0)."""
    cal = settings.calibration
    intensity = intensity_for_speed(speeds_um_s, cal.threshold_w_mm2,
                                    cal.slope_um_s_per_w_mm2, cal.max_intensity_w_mm2)
    return np.asarray(settings.dt_s * (1.0 + weight_e * intensity), np.float64)


@dataclass(frozen=True)
class PolarGrid:
    """Lattice spacings: distance (µm), angle and tilt (degrees); r_max = l + margin."""

    h_r_um: float = 0.2
    h_alpha_deg: float = 6.0
    h_psi_deg: float = 6.0
    margin_um: float = 20.0

    def label(self) -> str:
        return f"{self.h_r_um:g} µm x {self.h_alpha_deg:g}° x {self.h_psi_deg:g}°"

    def refined(self, factor: float) -> PolarGrid:
        """The grid with every spacing divided by ``factor`` (margin kept)."""
        return PolarGrid(self.h_r_um / factor, self.h_alpha_deg / factor,
                         self.h_psi_deg / factor, self.margin_um)


@dataclass
class PolarSolution:
    """The values, the optimal action per node and how the iteration went."""

    grid: PolarGrid
    distance_um: float
    r_edges_um: FloatArray
    values_s: FloatArray  # (n_r, n_alpha, n_psi)
    action: NDArray[np.int64]  # index into speeds
    speeds: FloatArray  # fractions of v_max
    start_value_s: float
    sweeps: int
    residual_s: float
    error_bound_s: float
    converged: bool
    build_s: float
    solve_s: float


class PolarProblem:
    """The lattice chain of one distance and grid (the kernels are built once)."""

    def __init__(self, distance_um: float, grid: PolarGrid, settings: EnsembleSettings,
                 speeds: tuple[float, ...] = (0.0, 1.0), weight_e: float = 0.0) -> None:
        began = time.perf_counter()
        self.grid, self.settings, self.distance_um = grid, settings, distance_um
        self.speeds = np.asarray(speeds, np.float64)
        d = settings.diffusion
        dt = settings.dt_s
        self.radius = 0.5 * settings.target_diameter_um
        sigma_r = math.sqrt(2 * d.translational_um2_s * dt)
        eps = d.epsilon
        sig_rot = [math.sqrt(2 * d.rotational_1_s * dt * (eps if v == 0 else 1.0))
                   for v in self.speeds]
        check_spacings([("distance", grid.h_r_um, sigma_r, "µm"),
                        ("angle", math.radians(grid.h_alpha_deg), min(sig_rot), "°"),
                        ("tilt", math.radians(grid.h_psi_deg), min(sig_rot), "°")])
        n_r = max(2, round((distance_um + grid.margin_um - self.radius) / grid.h_r_um))
        n_a = max(2, round(180.0 / grid.h_alpha_deg))
        n_p = max(2, round(90.0 / grid.h_psi_deg))
        self.h_r = grid.h_r_um
        self.h_a = math.pi / n_a
        self.h_p = 0.5 * math.pi / n_p
        self.r_nodes = self.radius + (np.arange(n_r) + 0.5) * self.h_r
        self.a_nodes = (np.arange(n_a) + 0.5) * self.h_a
        self.p_nodes = (np.arange(n_p) + 0.5) * self.h_p
        v = self.speeds * settings.v_max_um_s
        # rotation classes: with rotation control the passive speed rotates with epsilon D_R
        self.classes = np.array([int(eps != 1.0 and s > 0) for s in self.speeds], np.int64)
        d_r_star = np.array([d.rotational_1_s * (eps if s == 0 else 1.0) for s in self.speeds])
        sig_max = math.sqrt(max(sig_rot) ** 2 + (sigma_r / self.radius) ** 2)
        t_r = 2 * math.ceil(4.5 * sigma_r * 1.05 / self.h_r) + 2
        t_a = 2 * math.ceil(4.5 * sig_max / self.h_a) + 2
        shape = (n_r, n_a, n_p, len(self.speeds))
        self.r_lo = np.zeros(shape, np.int64)
        self.a_lo = np.zeros(shape, np.int64)
        self.r_w = np.zeros((*shape, t_r))
        self.a_w = np.zeros((*shape, t_a))
        kernel.build(self.r_nodes, self.a_nodes, self.p_nodes, v, d_r_star, dt,
                     d.translational_um2_s, self.radius, self.h_r, self.h_a, self.r_lo,
                     self.r_w, self.a_lo, self.a_w)
        active = math.sqrt(2 * d.rotational_1_s * dt)
        sig_cls = [math.sqrt(eps) * active, active] if eps != 1.0 else [active]  # by class
        self.p_w = rotation_weights(sig_cls, self.h_p)
        self.costs = step_costs(v, settings, weight_e)
        self.build_s = time.perf_counter() - began

    @property
    def shape(self) -> tuple[int, int, int]:
        return (len(self.r_nodes), len(self.a_nodes), len(self.p_nodes))

    def initial(self) -> FloatArray:
        """A start for the iteration: the distance at a typical 0.04 µm/s."""
        base = (self.r_nodes - self.radius) / (0.2 * self.settings.v_max_um_s)
        return np.broadcast_to(base[:, None, None], self.shape).copy()

    def iterate(self, values: FloatArray, costs: FloatArray, fixed: NDArray[np.int64] | None,
                tol_s: float, max_sweeps: int
                ) -> tuple[FloatArray, int, float, float, bool, NDArray[np.int64]]:
        """Value iteration (or the evaluation of the policy ``fixed``, an action per node)
        until the error bound is below ``tol_s``; see :func:`anderson`."""
        fixed_arr = np.full(self.shape, -1, np.int64) if fixed is None else fixed
        n_cls = int(self.classes.max()) + 1
        w_arr = np.zeros((n_cls, *self.shape))
        act = np.zeros(self.shape, np.int64)
        out = np.empty(self.shape)

        def gauss_seidel(x: FloatArray) -> FloatArray:
            v = x.copy()
            kernel.contract_all(v, self.p_w, w_arr)
            kernel.sweep(v, w_arr, costs, self.classes, fixed_arr, self.p_w, self.r_lo, self.r_w,
                    self.a_lo, self.a_w, act)
            return v

        def residual(x: FloatArray) -> float:
            kernel.contract_all(x, self.p_w, w_arr)
            kernel.bellman(x, w_arr, costs, self.classes, fixed_arr, self.r_lo, self.r_w,
                      self.a_lo, self.a_w, out, act)
            return float(np.max(np.abs(out - x)))

        solved = anderson(gauss_seidel, residual, np.ascontiguousarray(values, np.float64),
                          tol_s, float(np.min(costs)), max_sweeps)
        return (*solved, act)

    def start_value(self, values: FloatArray, action: int, distance_um: float | None = None
                    ) -> float:
        """Q(s0, action): one exact step from the start (r = l, alpha = 0, psi = 0), l the
        problem's distance unless ``distance_um`` is given."""
        start_r = self.distance_um if distance_um is None else distance_um
        n_cls = int(self.classes.max()) + 1
        w_arr = np.zeros((n_cls, *self.shape))
        kernel.contract_all(np.ascontiguousarray(values), self.p_w, w_arr)
        d = self.settings.diffusion
        v = float(self.speeds[action] * self.settings.v_max_um_s)
        d_r_star = d.rotational_1_s * (d.epsilon if v == 0 else 1.0)
        mr, vr, ma, va = kernel.step_moments(start_r, 0.0, 0.0, v, self.settings.dt_s,
                                        d.translational_um2_s, d_r_star)
        wr = np.empty(self.r_w.shape[-1])
        wa = np.empty(self.a_w.shape[-1])
        i0 = kernel.sampled_gaussian(mr, vr, self.h_r, self.radius, len(wr), wr)
        j0 = kernel.sampled_gaussian(ma, va, self.h_a, 0.0, len(wa), wa)
        # the tilt starts at 0: its step is a half-Gaussian folded at 0 (mirror)
        sig = math.sqrt(2 * d_r_star * self.settings.dt_s)
        m_nodes = self.p_nodes
        pw = np.exp(-0.5 * (m_nodes / sig) ** 2)
        pw /= pw.sum()
        n_r, n_a = self.shape[0], self.shape[1]
        total = 0.0
        for tr, wtr in enumerate(wr):
            ii = i0 + tr
            if ii < 0:
                continue
            if ii >= n_r:
                ii = 2 * n_r - 1 - ii
            for ta, wta in enumerate(wa):
                jj = int(kernel._fold_a(j0 + ta, n_a))
                total += wtr * wta * float(pw @ values[ii, jj])
        return float(self.costs[action] + total)

    def start_action(self, action: NDArray[np.int64], distance_um: float | None = None) -> int:
        """The action the table takes at the start (its bin: r = l, alpha = 0, p = 1)."""
        start_r = self.distance_um if distance_um is None else distance_um
        i = min(int((start_r - self.radius) / self.h_r), self.shape[0] - 1)
        return int(action[i, 0, 0])

    def solve(self, tol_s: float = 0.05, max_sweeps: int = 20000,
              initial: FloatArray | None = None) -> PolarSolution:
        began = time.perf_counter()
        v0 = self.initial() if initial is None else initial
        v, sweeps, delta, bound, ok, act = self.iterate(v0, self.costs, None, tol_s,
                                                        max_sweeps)
        start = self.start_value(v, self.start_action(act))
        r_edges = np.asarray(self.radius + np.arange(self.shape[0] + 1) * self.h_r, np.float64)
        return PolarSolution(self.grid, self.distance_um, r_edges, v, act, self.speeds, start,
                             sweeps, delta, bound, ok, self.build_s,
                             time.perf_counter() - began)

    def evaluate(self, action: NDArray[np.int64], costs: FloatArray, tol_s: float = 0.05,
                 max_sweeps: int = 20000, initial: FloatArray | None = None
                 ) -> tuple[float, FloatArray, bool]:
        """The value at the start of the policy ``action`` for the step costs ``costs`` (one per
        speed): e.g. dt for E[T], I dt for E[E]."""
        v0 = self.initial() if initial is None else initial
        v, _, _, _, ok, _ = self.iterate(v0, np.asarray(costs, np.float64), action, tol_s,
                                         max_sweeps)
        a0 = self.start_action(action)
        saved, self.costs = self.costs, np.asarray(costs, np.float64)
        try:
            start = self.start_value(v, a0)
        finally:
            self.costs = saved
        return start, v, ok

    def cone_action(self, alpha0_deg: float) -> NDArray[np.int64]:
        """OnOff alpha0 on this lattice (full speed where alpha_j < alpha0, any tilt)."""
        on = int(np.argmax(self.speeds))
        inside = self.a_nodes < math.radians(alpha0_deg)
        act = np.where(inside[None, :, None], on, 0)
        return np.broadcast_to(act, self.shape).astype(np.int64).copy()


def table(solution: PolarSolution, name: str, description: str,
          trained: dict[str, Any]) -> PolicyTable:
    """The optimal policy as a navctl-policy/1 table on (distance_um, alpha_deg, p_fraction):
    the lattice's cells, with runs of identical distance slabs merged (far from the target the
    policy no longer depends on the distance)."""
    fractions = solution.speeds[solution.action]  # (n_r, n_a, n_p)
    n_r, n_a, n_p = fractions.shape
    keep = [0] + [i for i in range(1, n_r) if not np.array_equal(fractions[i],
                                                                fractions[i - 1])]
    r_edges = [float(solution.r_edges_um[0])] + [float(solution.r_edges_um[i])
                                                  for i in keep[1:]]
    r_edges.append(float(solution.r_edges_um[-1]))
    merged = fractions[keep]
    a_edges = list(np.linspace(0.0, 180.0, n_a + 1))
    # p_fraction = cos(psi): psi cells [m h, (m+1) h] -> p cells, in increasing p
    p_edges = [float(math.cos(x)) for x in np.linspace(0.5 * math.pi, 0.0, n_p + 1)]
    p_edges[0] = 0.0
    p_edges[-1] = 1.0
    values = merged[:, :, ::-1]
    return PolicyTable(name=name, features=("distance_um", "alpha_deg", "p_fraction"),
                       edges=(tuple(r_edges), tuple(float(a) for a in a_edges),
                              tuple(p_edges)),
                       speed_fraction=np.ascontiguousarray(values, np.float64),
                       description=description, trained=trained)
