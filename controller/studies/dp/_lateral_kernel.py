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


@_pjit
def rotate(v, mask, phi_w, psi_w, out):  # type: ignore[no-untyped-def]
    """out[c, j, m] = mask x E over one rotation step of class c of v at (phi', psi'), a plane
    (i, k) at a time: the phi step periodic, the psi step mirrored at 0 and at pi/2 (past
    pi/2: phi + pi); ``mask`` is 0 at the target's nodes, 1 elsewhere."""
    n_p, n_s, n_x, n_y = v.shape
    half_p = (phi_w.shape[1] - 1) // 2
    half_s = (psi_w.shape[1] - 1) // 2
    shift = n_p // 2
    for c in range(phi_w.shape[0]):
        a = np.empty(v.shape)
        for jp in numba.prange(n_p):
            j = np.int64(jp)  # prange counts in uint64; index in int64
            for m in range(n_s):
                plane = a[j, m]
                plane[:, :] = 0.0
                for t in range(phi_w.shape[1]):
                    src = v[(j + t - half_p) % n_p, m]
                    wt = phi_w[c, t]
                    for i in range(n_x):
                        for k in range(n_y):
                            plane[i, k] += wt * src[i, k]
        for jp in numba.prange(n_p):
            j = np.int64(jp)
            for m in range(n_s):
                plane = out[c, j, m]
                plane[:, :] = 0.0
                for t in range(psi_w.shape[1]):
                    mm, flipped = fold_tilt(m + t - half_s, n_s)
                    src = a[(j + shift) % n_p if flipped else j, mm]
                    wt = psi_w[c, t]
                    for i in range(n_x):
                        for k in range(n_y):
                            plane[i, k] += wt * src[i, k]
                for i in range(n_x):
                    for k in range(n_y):
                        plane[i, k] *= mask[i, k]


@_pjit
def bellman(w, costs, classes, fixed, x_lo, x_w, y_lo, y_w, out, act):  # type: ignore[no-untyped-def]
    """out = T V (Jacobi) and the minimising actions; ``w`` holds :func:`rotate` of V (masked).

    Arrays are [heading j, tilt m, x i, y k]. costs[j, m, k, a] is the cost of a step from
    heading j, tilt m, lateral node k under action a; x_lo/x_w[j, m, a] and y_lo/y_w[j, m, a]
    the translation's stencils. Where ``fixed`` >= 0 only that action is taken (the
    evaluation of a policy).
    """
    n_p, n_s, n_x, n_y = out.shape
    t_x, t_y = x_w.shape[-1], y_w.shape[-1]
    n_a = costs.shape[-1]
    for jm_p in numba.prange(n_p * n_s):
        jm = np.int64(jm_p)
        j, m = jm // n_s, jm % n_s
        mirror = n_p - 1 - j
        tmp = np.empty((n_x, n_y))
        row = np.empty(n_y)
        best = out[j, m]
        best[:, :] = np.inf
        for a in range(n_a):
            c = classes[a]
            oy = y_lo[j, m, a]
            src = w[c, j, m]
            src_mirror = w[c, mirror, m]
            for i in range(n_x):
                for k in range(n_y):
                    tmp[i, k] = 0.0
                for t in range(t_y):
                    wt = y_w[j, m, a, t]
                    for k in range(n_y):
                        kk = k + oy + t
                        if kk < 0:
                            tmp[i, k] += wt * src_mirror[i, -1 - kk]
                        elif kk < n_y:
                            tmp[i, k] += wt * src[i, kk]
                        else:
                            tmp[i, k] += wt * src[i, 2 * n_y - 1 - kk]
            ox = x_lo[j, m, a]
            for i in range(n_x):
                row[:] = 0.0
                for t in range(t_x):
                    wt = x_w[j, m, a, t]
                    ii = _reflect(i + ox + t, n_x)
                    for k in range(n_y):
                        row[k] += wt * tmp[ii, k]
                for k in range(n_y):
                    if fixed[j, m, i, k] >= 0 and fixed[j, m, i, k] != a:
                        continue
                    q = costs[j, m, k, a] + row[k]
                    if q < best[i, k]:
                        best[i, k] = q
                        act[j, m, i, k] = a
