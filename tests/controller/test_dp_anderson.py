"""Anderson-accelerated value iteration (controller/studies/dp/anderson.py) on linear maps
whose fixed point is known exactly: V = c + P V for a substochastic P (a policy's evaluation)."""

from __future__ import annotations

import numpy as np
import pytest

from navctl.controller.studies.dp.anderson import ANDERSON_DEPTH, anderson

N = 400


def chain(seed: int, leak: float) -> tuple[np.ndarray, np.ndarray]:
    """A random sparse-ish chain: each state moves to 6 others, leaking ``leak`` (absorption)
    and a little more at random: the slowest mode decays like (1 - leak)^k."""
    rng = np.random.default_rng(seed)
    p = np.zeros((N, N))
    for i in range(N):
        to = rng.choice(N, 6, replace=False)
        p[i, to] = rng.random(6)
    p *= (1 - leak - 0.2 * leak * rng.random((N, 1))) / p.sum(axis=1, keepdims=True)
    return p, rng.random(N) + 0.5


@pytest.mark.parametrize("gauss_seidel", [False, True])
def test_the_fixed_point_within_its_bound_in_far_fewer_sweeps_than_plain_iteration(
        gauss_seidel: bool) -> None:
    p, c = chain(3, 2e-3)
    exact = np.linalg.solve(np.eye(N) - p, c)

    def jacobi(x: np.ndarray) -> np.ndarray:
        return (c + p @ x.ravel()).reshape(x.shape)

    def sweep(x: np.ndarray) -> np.ndarray:  # in place, state after state
        v = x.ravel().copy()
        for i in range(N):
            v[i] = c[i] + p[i] @ v
        return v.reshape(x.shape)

    def residual(x: np.ndarray) -> float:
        return float(np.max(np.abs(jacobi(x) - x)))

    x0 = np.zeros((20, 20))
    tol = 1e-6
    v, sweeps, _, bound, ok = anderson(sweep if gauss_seidel else jacobi,
                                       residual if gauss_seidel else None, x0, tol, c.min(),
                                       5000)
    assert ok and bound < tol and sweeps > ANDERSON_DEPTH  # the ring of iterates wrapped
    assert np.max(np.abs(v.ravel() - exact)) <= bound
    # plain iteration needs log(tol / |V|) / log(1 - leak): thousands of sweeps
    plain = np.log(tol / np.max(exact)) / np.log(1 - 2e-3)
    assert sweeps < plain / 5


def test_a_history_that_goes_astray_is_dropped_and_the_iteration_still_converges() -> None:
    p, c = chain(5, 5e-3)
    exact = np.linalg.solve(np.eye(N) - p, c)
    calls = [0]

    def jumpy(x: np.ndarray) -> np.ndarray:  # T, but one sweep is thrown far off
        calls[0] += 1
        out = c + p @ x.ravel()
        if calls[0] == 30:
            out = out + 1e3
        return out.reshape(x.shape)

    v, sweeps, _, _, ok = anderson(jumpy, None, np.zeros(N), 1e-6, c.min(), 5000)
    assert ok and sweeps > 30
    assert np.max(np.abs(v - exact)) < 1e-6
