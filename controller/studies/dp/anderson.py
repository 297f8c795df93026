"""Anderson-accelerated value iteration, with its history in float32 and its passes in numba.

Plain value iteration needs about as many sweeps as the steps a run takes, and more (the
orientation's random walk): thousands. Anderson mixing of the last ``depth`` iterates (type
II; for a linear map it is GMRES) needs a few hundred. Its bookkeeping touches every stored
iterate once per sweep, and on the lateral lattice (6 M nodes, 12 iterates) that cost more than
the sweep itself in numpy. Here it is two parallel passes over the nodes: one writes the new
differences and all the dot products the mixing needs, one writes the mixed iterate. The
history is float32: it only chooses the mixing weights and the direction of the next iterate,
whose residual is measured again in float64, so the fixed point and the error bound are those
of the float64 sweep.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
#: Anderson mixing depth, and sweeps between two measurements of the Bellman residual.
ANDERSON_DEPTH = 6
CHECK_EVERY = 10
_BLOCKS = 64  # the passes' partial sums, one row per block of nodes

_pjit = numba.njit(cache=True, error_model="numpy", parallel=True)


@_pjit
def _record(fx, x, x_prev, g_prev, d_g, d_s, slot, filled, out):  # type: ignore[no-untyped-def]
    """With g = fx - x: d_g[slot] = g - g_prev, d_s[slot] = fx - x_prev - g_prev (the sum of
    the differences of iterates and of residuals), then x_prev = x and g_prev = g. Returns
    max |g|; ``out[0, i]`` = d_g[i] . d_g[slot] and ``out[1, i]`` = d_g[i] . g for the
    ``filled`` rows i (none when ``filled`` is 0: then only x_prev and g_prev are written)."""
    n = fx.size
    size = (n + _BLOCKS - 1) // _BLOCKS
    partial = np.zeros((_BLOCKS, 2, d_g.shape[0]))
    peak = np.zeros(_BLOCKS)
    for b in numba.prange(_BLOCKS):
        lo = b * size
        hi = min(n, lo + size)
        top = 0.0
        for t in range(lo, hi):
            g = fx[t] - x[t]
            top = max(top, abs(g))
            if filled > 0:
                dg = np.float32(g - g_prev[t])
                d_g[slot, t] = dg
                d_s[slot, t] = np.float32(fx[t] - x_prev[t] - g_prev[t])
                for i in range(filled):
                    di = np.float64(d_g[i, t])
                    partial[b, 0, i] += di * dg
                    partial[b, 1, i] += di * g
            g_prev[t] = g
            x_prev[t] = x[t]
        peak[b] = top
    for b in range(_BLOCKS):
        out[:, :filled] += partial[b, :, :filled]
    return peak.max()


@_pjit
def _mix(fx, gamma, d_s, x):  # type: ignore[no-untyped-def]
    """x = fx - sum_i gamma_i d_s[i]."""
    n = fx.size
    size = (n + _BLOCKS - 1) // _BLOCKS
    for b in numba.prange(_BLOCKS):
        lo = b * size
        hi = min(n, lo + size)
        for t in range(lo, hi):
            acc = fx[t]
            for i in range(gamma.size):
                acc -= gamma[i] * d_s[i, t]
            x[t] = acc


def error_bound(residual_s: float, value_s: float, min_step_cost_s: float) -> float:
    """r V / (c - r): the bound on the error of a value ``value_s`` whose iterate has the Bellman
    residual r (see :func:`anderson`); infinite while r >= c."""
    if residual_s >= min_step_cost_s:
        return math.inf
    return residual_s * value_s / (min_step_cost_s - residual_s)


def anderson(sweep: Callable[[FloatArray], FloatArray],
             residual: Callable[[FloatArray], float] | None, x0: FloatArray, tol_s: float,
             min_step_cost_s: float, max_sweeps: int, depth: int = ANDERSON_DEPTH
             ) -> tuple[FloatArray, int, float, float, bool]:
    """Anderson-accelerated fixed-point iteration of ``sweep`` (a sweep of the Bellman
    operator T) from ``x0``.

    Every ``CHECK_EVERY`` sweeps, and at the last, the Jacobi residual r = max |T V - V| is
    measured, by ``residual`` (for a Gauss-Seidel ``sweep``), or, when ``residual`` is None
    (``sweep`` is T itself, Jacobi), read off the sweep just made. For the greedy policy pi of
    the iterate V, V_pi - V = (I - P_pi)^-1 (T V - V), so at every state |V_pi - V| <= r N_pi,
    N_pi the expected number of steps to go. Every step costs at least ``min_step_cost_s`` = c,
    so c N_pi <= V_pi <= V + r N_pi, and N_pi <= V / (c - r): the error of the value at any
    state is at most r max V / (c - r). The iteration stops when that bound is below ``tol_s``.
    Returns (V, sweeps, r, bound, converged): V = T of the last iterate (its error is at most
    the iterate's).
    """
    shape = x0.shape
    x = np.array(x0, np.float64).ravel()
    n = x.size
    # the last ``depth`` differences of residuals (d_g) and of iterates plus residuals (d_s:
    # the update needs only their sum), in a ring, and d_g d_g^T kept up to date a row a sweep
    d_g = np.zeros((depth, n), np.float32)
    d_s = np.zeros((depth, n), np.float32)
    gram = np.zeros((depth, depth))
    x_prev = np.empty(n)
    g_prev = np.empty(n)
    dots = np.zeros((2, depth))
    filled, slot, started = 0, 0, False
    best_norm = math.inf
    r, bound = math.inf, math.inf
    for k in range(1, max_sweeps + 1):
        fx = np.ascontiguousarray(sweep(x.reshape(shape))).ravel()
        grow = min(filled + 1, depth) if started else 0
        dots[:] = 0.0
        norm = float(_record(fx, x, x_prev, g_prev, d_g, d_s, slot, grow, dots))
        if k % CHECK_EVERY == 0 or k == max_sweeps:  # the returned bound is the last's
            r = norm if residual is None else residual(fx.reshape(shape))
            bound = error_bound(r, float(np.max(fx)), min_step_cost_s)
            if bound < tol_s:
                return fx.reshape(shape), k, r, bound, True
        astray = norm > 4 * best_norm  # the mixing went astray: forget the history
        best_norm = min(best_norm, norm)
        if astray or not started:
            filled, slot, started = 0, 0, True
            x = fx.copy()
            continue
        filled = grow
        gram[slot, :filled] = dots[0, :filled]
        gram[:filled, slot] = dots[0, :filled]
        slot = (slot + 1) % depth
        sub = gram[:filled, :filled] + 1e-12 * np.trace(gram[:filled, :filled]) * np.eye(filled)
        gamma = np.linalg.solve(sub, dots[1, :filled])
        _mix(fx, gamma, d_s[:filled], x)
    return fx.reshape(shape), max_sweeps, r, bound, False
