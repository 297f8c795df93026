"""The ensemble's compiled inner loop (numba): every run, step by step, to arrival or time-out.

It calls the *same* component-form functions as the rest of navctl, compiled with numba: the
strategy laws (:mod:`navctl.strategies.laws`), the physics step
(:func:`navctl.sim_camera.physics.advance`), the speed-to-intensity model
(:func:`navctl.hardware.calibration.intensity_for_speed`) and the merit terms
(:func:`navctl.controller.merit.step_terms`), and for many particles the hard core
(:func:`navctl.sim_camera.physics.separate`). Nothing here restates a formula.

Parallelism and determinism: runs are grouped in blocks, each block owns one random stream
(xoshiro256** seeded with four 64-bit words from a ``numpy.random.SeedSequence``, normal
deviates by Marsaglia's polar method) and consumes it run after run, and ``prange`` spreads the
blocks over the cores. A run's random numbers therefore depend only on its block's seed and its
place in the block, never on the number of threads. The generator lives in the kernel, not in a
``numpy.random.Generator`` passed in, because handing numba a list of Generators costs about
0.65 s of compilation in every process (``numba.typed.List`` is not cached), ten times the
work of a 600-run condition.

The decisions may be taken on the p a camera would report instead of the exact one (an
observation model, :mod:`navctl.controller.studies.observation`: three arrays, empty for the
exact p): then two more normal deviates are drawn per decision, after the step's four, and
with the exact p the stream is what it always was.

Two kernels: :func:`run_blocks`, one particle per run (the paper's study), and
:func:`run_blocks_many`, N interacting particles per run, each on its own leg. They draw the
same normals in the same order for a particle's step, so the second with N = 1 and a start at
the origin gives the first's numbers (a test); ``simulate`` uses the first for N = 1.
"""

from __future__ import annotations

import math
import types
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

import navctl.strategies.laws
import navctl.strategies.policy
from navctl.controller.merit import step_terms
from navctl.hardware.calibration import intensity_for_speed
from navctl.sim_camera.physics import advance, compiled_separate
from navctl.strategies import STRATEGIES
from navctl.strategies.policy import POLICY_CODE, CompiledPolicy

_jit = numba.njit(cache=True, error_model="numpy")


def _jit_module(module: types.ModuleType) -> dict[str, Any]:
    """Compile every function defined in ``module``, so that calls among them resolve.

    numba cannot call a plain Python function, and the laws call their helpers (``angle``,
    ``nonzero``) and each other. Each function is cloned with a shared globals namespace in
    which every name is replaced by its compiled version; the module itself is untouched.
    """
    namespace = dict(vars(module))
    for name, obj in vars(module).items():
        if isinstance(obj, types.FunctionType) and obj.__module__ == module.__name__:
            clone = types.FunctionType(obj.__code__, namespace, name, obj.__defaults__)
            namespace[name] = _jit(clone)
    return namespace


_laws = _jit_module(navctl.strategies.laws)
_onoff = _laws[STRATEGIES["onoff"].law.__name__]
_linscl = _laws[STRATEGIES["linscl"].law.__name__]
_mindev = _laws[STRATEGIES["mindev"].law.__name__]
_always_on = _laws[STRATEGIES["always-on"].law.__name__]
_off = _laws[STRATEGIES["off"].law.__name__]
_policy = _jit_module(navctl.strategies.policy)[navctl.strategies.policy.policy_speed.__name__]
_advance = _jit(advance)
_intensity = _jit(intensity_for_speed)
_step_terms = _jit(step_terms)
_separate = compiled_separate()  # the very dispatcher the simulated rig's step calls

if [s.code for s in STRATEGIES.values()] != [0, 1, 2, 3, 4] or POLICY_CODE != 5:
    raise ImportError("navctl.controller.studies._kernel dispatches on strategy codes 0..4 and the "
                      "policy code 5: extend _speed()")

#: The policy arguments of a named strategy (never looked at: the kernel dispatches on the code).
NO_POLICY = CompiledPolicy(np.zeros(0, np.int64), np.zeros(0), np.zeros(1, np.int64),
                           np.zeros(0, np.int64), np.zeros(1))


_U53 = 1.0 / 9007199254740992.0  # 2**-53: a uniform double from the top 53 bits


@_jit
def _rotl(x, k):  # type: ignore[no-untyped-def]
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@_jit
def _next_u64(s):  # type: ignore[no-untyped-def]
    """xoshiro256** (Blackman and Vigna): the next 64-bit word of the state ``s`` (4 x uint64)."""
    result = _rotl(s[1] * np.uint64(5), 7) * np.uint64(9)
    t = s[1] << np.uint64(17)
    s[2] ^= s[0]
    s[3] ^= s[1]
    s[1] ^= s[2]
    s[0] ^= s[3]
    s[2] ^= t
    s[3] = _rotl(s[3], 45)
    return result


@_jit
def _normal_pair(s):  # type: ignore[no-untyped-def]
    """Two independent standard normal deviates (Marsaglia's polar method)."""
    while True:
        u = 2.0 * (_next_u64(s) >> np.uint64(11)) * _U53 - 1.0
        v = 2.0 * (_next_u64(s) >> np.uint64(11)) * _U53 - 1.0
        q = u * u + v * v
        if 0.0 < q < 1.0:
            f = math.sqrt(-2.0 * math.log(q) / q)
            return u * f, v * f


@_jit
def _speed_at(  # type: ignore[no-untyped-def]
    code, x, y, px, py, x0, y0, xt, yt, v_max, alpha0, sigma_t, features, edges, offsets,
    strides, values,
):
    """The strategy's speed for a particle at (x, y) with orientation (px, py), on the leg from
    (x0, y0) to its target (xt, yt)."""
    if code == 5:
        return _policy(x, y, px, py, x0, y0, xt, yt, v_max, features, edges, offsets,
                       strides, values)
    if code == 0:
        return _onoff(x, y, px, py, x0, y0, xt, yt, v_max, alpha0, sigma_t)
    if code == 1:
        return _linscl(x, y, px, py, x0, y0, xt, yt, v_max, alpha0, sigma_t)
    if code == 2:
        return _mindev(x, y, px, py, x0, y0, xt, yt, v_max, alpha0, sigma_t)
    if code == 3:
        return _always_on(x, y, px, py, x0, y0, xt, yt, v_max, alpha0, sigma_t)
    return _off(x, y, px, py, x0, y0, xt, yt, v_max, alpha0, sigma_t)


@_jit
def _observed(px, py, phi, obs_c, obs_m, obs_s, state):  # type: ignore[no-untyped-def]
    """The p a camera reports for the true in-plane p = (px, py) (azimuth ``phi``): m(c) u +
    s(c) z with c = |p|, u = p / |p| (the azimuth's direction when |p| = 0), z two standard
    normals from ``state``; m and s interpolated on the grid ``obs_c``."""
    c = math.hypot(px, py)
    if c > 0.0:
        ux, uy = px / c, py / c
    else:
        ux, uy = math.cos(phi), math.sin(phi)
    m = np.interp(c, obs_c, obs_m)
    s = np.interp(c, obs_c, obs_s)
    z1, z2 = _normal_pair(state)
    return m * ux + s * z1, m * uy + s * z2


@_jit
def _speed(  # type: ignore[no-untyped-def]
    code, x, y, px, py, xt, yt, v_max, alpha0, sigma_t, features, edges, offsets, strides, values,
):
    return _speed_at(code, x, y, px, py, 0.0, 0.0, xt, yt, v_max, alpha0, sigma_t, features,
                     edges, offsets, strides, values)


@_jit
def _run_block(  # type: ignore[no-untyped-def]
    seed, lo, hi, code, features, edges, offsets, strides, values, obs_c, obs_m, obs_s, xt, yt,
    alpha0, v_max, sigma_t, dt, d_t, d_r, epsilon, threshold, slope, max_intensity, max_steps,
    steps, arrived, sum_y2, energy, path, stop,
):
    radius2 = 0.25 * sigma_t * sigma_t
    observe = obs_c.shape[0] > 0
    state = seed.copy()
    for i in range(lo, hi):
        length = math.hypot(xt[i], yt[i])
        nx, ny = -yt[i] / length, xt[i] / length
        x, y, phi, psi = 0.0, 0.0, math.atan2(yt[i], xt[i]), 0.0
        k, s_y2, s_e, s_path, hit = 0, 0.0, 0.0, 0.0, False
        while k < max_steps:
            if (k & 4095) == 0 and stop[0]:  # asked to stop (a signal): leave at once
                return
            c = math.cos(psi)
            px, py = math.cos(phi) * c, math.sin(phi) * c
            zx, zy = _normal_pair(state)
            zphi, zpsi = _normal_pair(state)
            seen_x, seen_y = px, py
            if observe:
                seen_x, seen_y = _observed(px, py, phi, obs_c, obs_m, obs_s, state)
            v = _speed(code, x, y, seen_x, seen_y, xt[i], yt[i], v_max, alpha0[i], sigma_t,
                       features, edges, offsets, strides, values)
            intensity = _intensity(v, threshold, slope, max_intensity)
            x1, y1, phi, psi = _advance(x, y, phi, psi, px, py, v, zx, zy, zphi, zpsi,
                                        dt, d_t, d_r, epsilon)
            t_y2, t_e, t_path = _step_terms(x, y, x1, y1, 0.0, 0.0, nx, ny, intensity, dt)
            s_y2 += t_y2
            s_e += t_e
            s_path += t_path
            x, y = x1, y1
            k += 1
            if (x - xt[i]) ** 2 + (y - yt[i]) ** 2 <= radius2:
                hit = True
                break
        steps[i], arrived[i] = k, hit
        sum_y2[i], energy[i], path[i] = s_y2, s_e, s_path


@numba.njit(parallel=True, cache=True, error_model="numpy", nogil=True)
def run_blocks(  # type: ignore[no-untyped-def]
    seeds, bounds, code, features, edges, offsets, strides, values, obs_c, obs_m, obs_s, xt, yt,
    alpha0, v_max, sigma_t, dt, d_t, d_r, epsilon, threshold, slope, max_intensity, max_steps,
    steps, arrived, sum_y2, energy, path, stop,
):
    """Run the runs bounds[b]:bounds[b+1] with the stream seeded by seeds[b] (4 x uint64), for
    every block b, in parallel.

    Every run starts at (0, 0), in the plane, pointing at its target (xt[i], yt[i]) (µm).
    ``code`` is the strategy's; the five arrays after it are a policy table's
    (:class:`navctl.strategies.policy.CompiledPolicy`, :data:`NO_POLICY` for a named strategy),
    the next three the observation model's (empty: decisions on the exact p).
    Results go to the output arrays (steps, arrived, sum of y^2, energy, path length). It
    releases the GIL, and every run looks at ``stop[0]`` every 4096 steps and returns when it
    is set, so a caller in another thread can stop it within milliseconds (the results are
    then incomplete and must be discarded).
    """
    for b in numba.prange(bounds.shape[0] - 1):
        block = np.int64(b)  # prange counts in uint64; index in int64 (no unsafe casts)
        _run_block(seeds[block], bounds[block], bounds[block + 1], code, features, edges,
                   offsets, strides, values, obs_c, obs_m, obs_s, xt, yt, alpha0, v_max,
                   sigma_t, dt, d_t, d_r, epsilon, threshold, slope, max_intensity, max_steps,
                   steps, arrived, sum_y2, energy, path, stop)


@_jit
def _run_block_many(  # type: ignore[no-untyped-def]
    seed, lo, hi, n, code, features, edges, offsets, strides, values, obs_c, obs_m, obs_s, x0,
    y0, xt, yt, alpha0, v_max, sigma_t, diameter, dt, d_t, d_r, epsilon, threshold, slope,
    max_intensity, max_steps, steps, arrived, sum_y2, energy, path, stop,
):
    """Runs lo:hi of N = ``n`` particles each; particle j of run i is leg i n + j."""
    radius2 = 0.25 * sigma_t * sigma_t
    observe = obs_c.shape[0] > 0
    state = seed.copy()
    x, y, phi, psi = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    xb, yb, nx, ny, light = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    done = np.zeros(n, np.bool_)
    for i in range(lo, hi):
        first = i * n
        for j in range(n):
            leg = first + j
            ex, ey = xt[leg] - x0[leg], yt[leg] - y0[leg]
            length = math.hypot(ex, ey)
            nx[j], ny[j] = -ey / length, ex / length
            x[j], y[j], phi[j], psi[j] = x0[leg], y0[leg], math.atan2(ey, ex), 0.0
            done[j] = False
            steps[leg], arrived[leg] = 0, False
            sum_y2[leg], energy[leg], path[leg] = 0.0, 0.0, 0.0
        k, left = 0, n
        while k < max_steps and left > 0:
            if stop[0]:  # asked to stop (a signal): leave at once (a step of N particles
                return   # costs N single steps, so every step, not every 4096)
            for j in range(n):  # the strategy, then the free step, particle by particle
                leg = first + j
                c = math.cos(psi[j])
                px, py = math.cos(phi[j]) * c, math.sin(phi[j]) * c
                zx, zy = _normal_pair(state)
                zphi, zpsi = _normal_pair(state)
                v = 0.0  # a particle at its target is left dark: it only diffuses
                if not done[j]:
                    seen_x, seen_y = px, py
                    if observe:
                        seen_x, seen_y = _observed(px, py, phi[j], obs_c, obs_m, obs_s, state)
                    v = _speed_at(code, x[j], y[j], seen_x, seen_y, x0[leg], y0[leg], xt[leg],
                                  yt[leg], v_max, alpha0[leg], sigma_t, features, edges,
                                  offsets, strides, values)
                light[j] = _intensity(v, threshold, slope, max_intensity)
                xb[j], yb[j] = x[j], y[j]
                x[j], y[j], phi[j], psi[j] = _advance(x[j], y[j], phi[j], psi[j], px, py, v,
                                                      zx, zy, zphi, zpsi, dt, d_t, d_r, epsilon)
            _separate(x, y, xb, yb, diameter)  # the hard core, after everyone's free step
            k += 1
            for j in range(n):  # the legs' sums and arrivals, on the positions after it
                if done[j]:
                    continue
                leg = first + j
                t_y2, t_e, t_path = _step_terms(xb[j], yb[j], x[j], y[j], x0[leg], y0[leg],
                                                nx[j], ny[j], light[j], dt)
                sum_y2[leg] += t_y2
                energy[leg] += t_e
                path[leg] += t_path
                steps[leg] = k
                if (x[j] - xt[leg]) ** 2 + (y[j] - yt[leg]) ** 2 <= radius2:
                    done[j], arrived[leg] = True, True
                    left -= 1


@numba.njit(parallel=True, cache=True, error_model="numpy", nogil=True)
def run_blocks_many(  # type: ignore[no-untyped-def]
    seeds, bounds, n, code, features, edges, offsets, strides, values, obs_c, obs_m, obs_s, x0,
    y0, xt, yt, alpha0, v_max, sigma_t, diameter, dt, d_t, d_r, epsilon, threshold, slope,
    max_intensity, max_steps, steps, arrived, sum_y2, energy, path, stop,
):
    """:func:`run_blocks` for runs of ``n`` interacting particles: the runs
    bounds[b]:bounds[b+1] of block b with the stream seeded by seeds[b], in parallel.

    Per *leg* (particle j of run i is leg i n + j; every array below has one value a leg):
    the start (x0, y0) and the target (xt, yt) in µm, alpha0 in rad, and the outputs. Every
    particle starts in the plane pointing at its target. Each step, in the particles' order:
    the strategy's speed (0 for a particle that has arrived: it stays, dark, and diffuses, an
    obstacle for the others), the intensity, the free step (the same four normals a particle as
    in :func:`run_blocks`); then the hard core of ``diameter`` µm for all of them together;
    then each leg's merit terms and arrival. A run ends when every leg has arrived or at
    ``max_steps``; a leg's steps count to its arrival. ``stop`` as for :func:`run_blocks`.
    """
    for b in numba.prange(bounds.shape[0] - 1):
        block = np.int64(b)
        _run_block_many(seeds[block], bounds[block], bounds[block + 1], n, code, features,
                        edges, offsets, strides, values, obs_c, obs_m, obs_s, x0, y0, xt, yt,
                        alpha0, v_max, sigma_t, diameter, dt, d_t, d_r, epsilon, threshold,
                        slope, max_intensity, max_steps, steps, arrived, sum_y2, energy, path,
                        stop)


def empty_outputs(n: int) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.float64],
                                   NDArray[np.float64], NDArray[np.float64]]:
    """Output arrays for ``n`` runs: steps, arrived, sum of y^2, energy, path."""
    return (np.zeros(n, np.int64), np.zeros(n, np.bool_), np.zeros(n), np.zeros(n), np.zeros(n))
