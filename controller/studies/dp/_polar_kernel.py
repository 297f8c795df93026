"""The compiled core of the polar Bellman solver (numba): the one-step kernel and its sweeps.

State lattice (see :mod:`navctl.controller.studies.dp.polar`): distance r_i = R + (i + 1/2) h_r
(R the target radius), unsigned angle alpha_j = (j + 1/2) h_a in [0, pi], folded tilt
psi_m = (m + 1/2) h_p in [0, pi/2]; values are arrays ``V[i, j, m]``. Nodes i < 0 stand for the
target (absorbed, value 0), nodes past the last r mirror back (a reflecting wall at r_max).

One step of the model from (r, alpha, psi) at speed v, in the frame of the particle with the
target on +x: the displacement is d = sqrt(2) v dt cos(psi) (cos alpha, sin alpha) + n, n ~
N(0, 2 D_T dt I); the new distance is r' = |(r, 0) - d| and the target's direction turns by
theta' = atan2(-d_y, r - d_x); the axis turns by dphi ~ N(0, 2 D_R* dt), so the new signed
alpha is alpha - theta' + dphi; psi' = psi + dpsi, dpsi ~ N(0, 2 D_R* dt), folded into
[0, pi/2] (past pi/2 the in-plane p flips: alpha -> pi - alpha). The kernel is the product of
a lattice-sampled Gaussian in r with the exact mean and variance of r' and one in alpha with
the exact mean and variance of alpha - theta' + dphi (both by 5 x 5 Gauss-Hermite quadrature
over n), times a lattice-sampled Gaussian in psi. A Gaussian sampled on a lattice whose
spacing is at most about 1.5 standard deviations keeps its mean and variance to a few parts in
a thousand of a step or better (Poisson summation), so the chain has the model's first two
moments without the numerical diffusion of interpolation; mass that lands on the nodes below
the first (r' < R by the midpoint rule) is absorbed.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, error_model="numpy", fastmath=False)
_pjit = numba.njit(cache=True, error_model="numpy", parallel=True)

# 5-point Gauss-Hermite (probabilists': weight exp(-z^2/2)/sqrt(2 pi)) nodes and weights
_GH_Z = np.array([-2.8569700138728056, -1.3556261799742659, 0.0, 1.3556261799742659,
                  2.8569700138728056])
_GH_W = np.array([0.011257411327720691, 0.22207592200561266, 0.5333333333333333,
                  0.22207592200561266, 0.011257411327720691])


@_jit
def step_moments(r, alpha, psi, v, dt, d_t, d_r_star):  # type: ignore[no-untyped-def]
    """(mean r', var r', mean a', var a') of one step from (r, alpha, psi) at speed v, where
    a' = alpha - theta' + dphi is the new signed angle (before folding)."""
    active = math.sqrt(2.0) * v * dt * math.cos(psi)
    ax, ay = active * math.cos(alpha), active * math.sin(alpha)
    sigma = math.sqrt(2.0 * d_t * dt)
    m1 = 0.0
    t1 = 0.0
    t2 = 0.0
    for p in range(5):
        for q in range(5):
            w = _GH_W[p] * _GH_W[q]
            x = r - ax - sigma * _GH_Z[p]
            y = -(ay + sigma * _GH_Z[q])
            m1 += w * math.hypot(x, y)
            th = math.atan2(y, x)
            t1 += w * th
            t2 += w * th * th
    m2 = (r - ax) ** 2 + ay * ay + 2.0 * sigma * sigma  # E r'^2, exactly
    var_r = max(m2 - m1 * m1, 1e-30)
    var_a = max(t2 - t1 * t1, 0.0) + 2.0 * d_r_star * dt
    return m1, var_r, alpha - t1, var_a


@_jit
def sampled_gaussian(center, var, h, offset, taps, out):  # type: ignore[no-untyped-def]
    """Weights of N(center, var) sampled on the lattice offset + (n + 1/2) h, over ``taps``
    nodes from the returned first index n0, normalised to sum 1."""
    u = (center - offset) / h - 0.5
    n0 = math.floor(u + 0.5) - (taps - 1) // 2
    total = 0.0
    for t in range(taps):
        z = (n0 + t - u) * h
        w = math.exp(-0.5 * z * z / var)
        out[t] = w
        total += w
    for t in range(taps):
        out[t] /= total
    return n0


@_pjit
def build(  # type: ignore[no-untyped-def]
    r_nodes, a_nodes, p_nodes, speeds, d_r_stars, dt, d_t, radius, h_r, h_a, r_lo, r_w, a_lo, a_w,
):
    """Fill the r and alpha kernels of every (i, j, m, action)."""
    n_r, n_a, n_p = r_nodes.shape[0], a_nodes.shape[0], p_nodes.shape[0]
    t_r, t_a = r_w.shape[-1], a_w.shape[-1]
    for i in numba.prange(n_r):
        wr = np.empty(t_r)
        wa = np.empty(t_a)
        for j in range(n_a):
            for m in range(n_p):
                for k in range(speeds.shape[0]):
                    mr, vr, ma, va = step_moments(r_nodes[i], a_nodes[j], p_nodes[m],
                                                  speeds[k], dt, d_t, d_r_stars[k])
                    r_lo[i, j, m, k] = sampled_gaussian(mr, vr, h_r, radius, t_r, wr)
                    a_lo[i, j, m, k] = sampled_gaussian(ma, va, h_a, 0.0, t_a, wa)
                    for t in range(t_r):
                        r_w[i, j, m, k, t] = wr[t]
                    for t in range(t_a):
                        a_w[i, j, m, k, t] = wa[t]


@_jit
def _fold_a(j, n):  # type: ignore[no-untyped-def]
    """The node of the unsigned angle: mirror at 0 and at pi."""
    while j < 0 or j >= n:
        j = -1 - j if j < 0 else 2 * n - 1 - j
    return j


@_jit
def fold_tilt(m, n):  # type: ignore[no-untyped-def]
    """The tilt node m (any integer) folded into [0, n): mirrored at 0 and at pi/2, as often as
    a wide step needs; and whether p ends flipped (an odd number of folds at pi/2)."""
    flipped = False
    while m < 0 or m >= n:
        if m < 0:
            m = -1 - m
        else:
            m = 2 * n - 1 - m
            flipped = not flipped
    return m, flipped


@_jit
def tilt_contract(v_slab, p_w, out):  # type: ignore[no-untyped-def]
    """out[c, j, m] = E over the tilt step of class c of v_slab at (j, folded psi'): psi' below
    0 mirrors, past pi/2 mirrors and flips alpha to pi - alpha."""
    n_a, n_p = v_slab.shape
    half = (p_w.shape[1] - 1) // 2
    for c in range(p_w.shape[0]):
        for j in range(n_a):
            for m in range(n_p):
                acc = 0.0
                for t in range(p_w.shape[1]):
                    mm, flipped = fold_tilt(m + t - half, n_p)
                    jj = n_a - 1 - j if flipped else j
                    acc += p_w[c, t] * v_slab[jj, mm]
                out[c, j, m] = acc


@_jit
def expected(w_arr, cls, i, j, m, k, r_lo, r_w, a_lo, a_w):  # type: ignore[no-untyped-def]
    """E[V(s')] from node (i, j, m) under action k (``w_arr`` holds the tilt-contracted V)."""
    n_r, n_a = w_arr.shape[1], w_arr.shape[2]
    acc = 0.0
    i0, j0 = r_lo[i, j, m, k], a_lo[i, j, m, k]
    for tr in range(r_w.shape[-1]):
        ii = i0 + tr
        if ii < 0:
            continue  # inside the target: absorbed, value 0
        if ii >= n_r:
            ii = 2 * n_r - 1 - ii
        inner = 0.0
        for ta in range(a_w.shape[-1]):
            inner += a_w[i, j, m, k, ta] * w_arr[cls, ii, _fold_a(j0 + ta, n_a), m]
        acc += r_w[i, j, m, k, tr] * inner
    return acc


@_jit
def _slab(v, w_arr, i, costs, classes, fixed, r_lo, r_w, a_lo, a_w, new, act):  # type: ignore[no-untyped-def]
    n_a, n_p = v.shape[1], v.shape[2]
    for jm in range(n_a * n_p):
        j, m = jm // n_p, jm % n_p
        best, best_k = np.inf, 0
        for k in range(costs.shape[0]):
            if fixed[i, j, m] >= 0 and k != fixed[i, j, m]:
                continue
            q = costs[k] + expected(w_arr, classes[k], i, j, m, k, r_lo, r_w, a_lo, a_w)
            if q < best:
                best, best_k = q, k
        new[j, m] = best
        act[i, j, m] = best_k


@_jit
def sweep(v, w_arr, costs, classes, fixed, p_w, r_lo, r_w, a_lo, a_w, act):  # type: ignore[no-untyped-def]
    """One Gauss-Seidel sweep of value iteration (or of policy evaluation where ``fixed`` >= 0)
    from the target outwards; returns the largest change of a value."""
    n_r, n_a, n_p = v.shape
    new = np.empty((n_a, n_p))
    slab = np.empty((w_arr.shape[0], n_a, n_p))
    delta = 0.0
    for i in range(n_r):
        _slab(v, w_arr, i, costs, classes, fixed, r_lo, r_w, a_lo, a_w, new, act)
        for j in range(n_a):
            for m in range(n_p):
                delta = max(delta, abs(new[j, m] - v[i, j, m]))
                v[i, j, m] = new[j, m]
        tilt_contract(v[i], p_w, slab)
        w_arr[:, i] = slab
    return delta


@_jit
def contract_all(v, p_w, w_arr):  # type: ignore[no-untyped-def]
    """w_arr[:, i] = the tilt contraction of every slab of v."""
    slab = np.empty((w_arr.shape[0], v.shape[1], v.shape[2]))
    for i in range(v.shape[0]):
        tilt_contract(v[i], p_w, slab)
        w_arr[:, i] = slab


@_pjit
def bellman(v, w_arr, costs, classes, fixed, r_lo, r_w, a_lo, a_w, out, act):  # type: ignore[no-untyped-def]
    """out = T v, the Bellman operator applied to every node at once (Jacobi), and the
    minimising actions (``w_arr`` must hold the tilt contraction of ``v``)."""
    n_r, n_a, n_p = v.shape
    for ijm in numba.prange(n_r * n_a * n_p):
        i = ijm // (n_a * n_p)
        j = (ijm // n_p) % n_a
        m = ijm % n_p
        best, best_k = np.inf, 0
        for k in range(costs.shape[0]):
            if fixed[i, j, m] >= 0 and k != fixed[i, j, m]:
                continue
            q = costs[k] + expected(w_arr, classes[k], i, j, m, k, r_lo, r_w, a_lo, a_w)
            if q < best:
                best, best_k = q, k
        out[i, j, m] = best
        act[i, j, m] = best_k
