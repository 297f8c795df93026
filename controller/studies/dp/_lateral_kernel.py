"""The compiled core of the lateral Bellman solver (numba): the one-step kernel and its sweep.

State lattice (see :mod:`navctl.controller.studies.dp.lateral`), in the path frame of the run
(start at the origin, target at (l, 0)): progress x_i = x_lo + (i + 1/2) h, lateral offset
y_k = (k + 1/2) h >= 0 (the model is symmetric under y -> -y with phi -> -phi, so the lattice
holds y >= 0 and a step that crosses y = 0 lands on the mirror node with the mirrored heading),
heading phi_j = -pi + (j + 1/2) h_phi (periodic; the mirror of node j is n_phi - 1 - j), folded
tilt psi_m = (m + 1/2) h_psi in [0, pi/2] (past pi/2 the in-plane p flips: phi -> phi + pi,
node j -> j + n_phi / 2). Values are arrays ``V[j, m, i, k]``: a plane of positions per
orientation, contiguous, which is what the stencils run over. Walls at the ends of x and at
y_max reflect.

In this frame the model's step is separable: x' = x + a cos(psi) cos(phi) + n_x and
y' = y + a cos(psi) sin(phi) + n_y (a = sqrt(2) v dt, n ~ N(0, 2 D_T dt)), phi' = phi + n_phi,
psi' = psi + n_psi (N(0, 2 D_R* dt) each), all four independent. So E V(s') is a product of four
lattice-sampled Gaussians, each with the model's exact mean and variance, and for a fixed
(phi, psi, v) the translation is the same at every (x, y): a stencil. A sweep first contracts V
over the rotation's noise (``rotate``: periodic in phi, folded in psi), masks the target
(``mask`` = 1 at a node outside the target's disc, 0 at one inside: the mass that lands there
is absorbed), and then applies, for each (phi_j, psi_m, action), the
stencil in y and then in x.
"""

from __future__ import annotations

import numba
import numpy as np

from navctl.controller.studies.dp._polar_kernel import fold_tilt

_jit = numba.njit(cache=True, error_model="numpy", fastmath=False)
_pjit = numba.njit(cache=True, error_model="numpy", parallel=True)


@_jit
def _reflect(i, n):  # type: ignore[no-untyped-def]
    while i < 0 or i >= n:
        i = -1 - i if i < 0 else 2 * n - 1 - i
    return i


#: Rows of x that :func:`rotate` takes at a time: a block of every orientation's rows (48 x 12
#: x 4 x 80 doubles on the front's 30 µm lattice, 1.5 MB) stays in cache for both passes.
#: Measured on both front lattices: 2 and 8 rows as fast, 1 row 10-15 % slower, and a whole
#: plane at a time (before) twice as slow.
ROTATE_ROWS = 4


@_pjit
def rotate(v, mask, phi_w, psi_w, out):  # type: ignore[no-untyped-def]
    """out[c, j, m] = mask x E over one rotation step of class c of v at (phi', psi'), a block
    of ROTATE_ROWS rows of x at a time: the phi step periodic, the psi step mirrored at 0 and
    at pi/2 (past pi/2: phi + pi); ``mask`` is 0 at the target's nodes, 1 elsewhere."""
    n_p, n_s, n_x, n_y = v.shape
    half_p = (phi_w.shape[1] - 1) // 2
    half_s = (psi_w.shape[1] - 1) // 2
    shift = n_p // 2
    n_blocks = (n_x + ROTATE_ROWS - 1) // ROTATE_ROWS
    for bp in numba.prange(n_blocks):
        i0 = np.int64(bp) * ROTATE_ROWS  # prange counts in uint64; index in int64
        rows = min(ROTATE_ROWS, n_x - i0)
        a = np.empty((n_p, n_s, rows, n_y))
        for c in range(phi_w.shape[0]):
            for j in range(n_p):
                for m in range(n_s):
                    plane = a[j, m]
                    plane[:, :] = 0.0
                    for t in range(phi_w.shape[1]):
                        src = v[(j + t - half_p) % n_p, m]
                        wt = phi_w[c, t]
                        for r in range(rows):
                            for k in range(n_y):
                                plane[r, k] += wt * src[i0 + r, k]
            for j in range(n_p):
                for m in range(n_s):
                    plane = out[c, j, m]
                    for r in range(rows):
                        for k in range(n_y):
                            plane[i0 + r, k] = 0.0
                    for t in range(psi_w.shape[1]):
                        mm, flipped = fold_tilt(m + t - half_s, n_s)
                        src = a[(j + shift) % n_p if flipped else j, mm]
                        wt = psi_w[c, t]
                        for r in range(rows):
                            for k in range(n_y):
                                plane[i0 + r, k] += wt * src[r, k]
                    for r in range(rows):
                        for k in range(n_y):
                            plane[i0 + r, k] *= mask[i0 + r, k]


@_pjit
def bellman(w, costs, classes, fixed, x_lo, x_w, y_lo, y_w, out, act):  # type: ignore[no-untyped-def]
    """out = T V (Jacobi) and the minimising actions; ``w`` holds :func:`rotate` of V (masked).

    Arrays are [heading j, tilt m, x i, y k]. costs[j, m, a, k] is the cost of a step from
    heading j, tilt m, lateral node k under action a; x_lo/x_w[j, m, a] and y_lo/y_w[j, m, a]
    the translation's stencils. Where ``fixed`` >= 0 only that action is taken (the
    evaluation of a policy); ``fixed`` of shape (1, 1, 1, 1) leaves every action free.

    The inner loops run over contiguous y without branches, so that they vectorise: each row
    of the source is first copied into a padded row that holds, past y = 0, the mirror node's
    row (heading mirrored) and past the wall, the row reflected.
    """
    n_p, n_s, n_x, n_y = out.shape
    t_x, t_y = x_w.shape[-1], y_w.shape[-1]
    n_a = costs.shape[2]
    free = fixed.size == 1
    pad_lo = max(0, -np.min(y_lo))
    pad_hi = max(0, np.max(y_lo) + t_y - 1)
    for jm_p in numba.prange(n_p * n_s):
        jm = np.int64(jm_p)
        j, m = jm // n_s, jm % n_s
        mirror = n_p - 1 - j
        tmp = np.empty((n_x, n_y))
        pad = np.empty(pad_lo + n_y + pad_hi)
        row = np.empty(n_y)
        best = out[j, m]
        best_act = act[j, m]
        for a in range(n_a):
            c = classes[a]
            base = pad_lo + y_lo[j, m, a]
            src = w[c, j, m]
            src_mirror = w[c, mirror, m]
            for i in range(n_x):
                for q in range(pad_lo):  # pad[pad_lo - 1 - q] is node -1 - q: mirror node q
                    pad[pad_lo - 1 - q] = src_mirror[i, q]
                for k in range(n_y):
                    pad[pad_lo + k] = src[i, k]
                for q in range(pad_hi):  # node n_y + q: reflected at the wall, n_y - 1 - q
                    pad[pad_lo + n_y + q] = src[i, n_y - 1 - q]
                acc = tmp[i]
                acc[:] = 0.0
                for t in range(t_y):
                    wt = y_w[j, m, a, t]
                    off = base + t
                    for k in range(n_y):
                        acc[k] += wt * pad[off + k]
            ox = x_lo[j, m, a]
            cost = costs[j, m, a]
            for i in range(n_x):
                row[:] = 0.0
                for t in range(t_x):
                    wt = x_w[j, m, a, t]
                    src_row = tmp[_reflect(i + ox + t, n_x)]
                    for k in range(n_y):
                        row[k] += wt * src_row[k]
                b_row = best[i]
                a_row = best_act[i]
                if free:
                    if a == 0:
                        for k in range(n_y):
                            b_row[k] = cost[k] + row[k]
                            a_row[k] = 0
                    else:
                        for k in range(n_y):
                            q = cost[k] + row[k]
                            lower = q < b_row[k]
                            b_row[k] = q if lower else b_row[k]
                            a_row[k] = a if lower else a_row[k]
                else:
                    for k in range(n_y):
                        f = fixed[j, m, i, k]
                        if f >= 0 and f != a:
                            if a == 0:
                                b_row[k] = np.inf
                            continue
                        q = cost[k] + row[k]
                        if a == 0 or q < b_row[k]:
                            b_row[k] = q
                            a_row[k] = a
