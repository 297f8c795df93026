"""An independent, slow, scalar implementation of the paper's model, written from the paper.

It shares no code with navctl: plain ``math`` and ``random``, arccos as printed in the paper,
the paper's frame (r0 = (0, 0), r_T = (l, 0)). Tests compare navctl against it; the ensemble
benchmark uses it as the scalar baseline.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

SIGMA_T = 4.2


def _angle(ux: float, uy: float, vx: float, vy: float) -> float:
    nu, nv = math.hypot(ux, uy), math.hypot(vx, vy)
    return math.acos(max(-1.0, min(1.0, (ux * vx + uy * vy) / (nu * nv))))


def v_onoff(
    x: float, y: float, px: float, py: float, length: float, alpha0: float, v_max: float
) -> float:
    if px == 0.0 and py == 0.0:
        return 0.0
    return v_max if _angle(px, py, length - x, -y) <= alpha0 else 0.0


def v_mindev(
    x: float, y: float, px: float, py: float, length: float, alpha0: float, v_max: float
) -> float:
    """The paper's eq. v_MinDev, for y != 0."""
    s = math.copysign(1.0, y)
    ax, ay = 0.0, -s
    bx, by = length - x, -y + s * SIGMA_T / 2
    beta1 = _angle(ax, ay, bx, by)
    beta2 = _angle(ax, ay, px, py)
    beta3 = _angle(bx, by, px, py)
    if beta2 < beta1 and beta3 < beta1:
        return v_max
    if length - SIGMA_T / 2 < x < length + SIGMA_T / 2:
        return v_onoff(x, y, px, py, length, alpha0, v_max)
    return 0.0


@dataclass
class Run:
    arrived: bool
    T: float
    D: float
    E: float
    S: float


def run_once(
    strategy: str, alpha0_deg: float, length: float, rng: random.Random, *, dt: float = 0.5,
    d_t: float = 0.027, d_r: float = 1 / 120, v_max: float = 0.2, epsilon: float = 1.0,
    max_duration: float = 6 * 3600, i_th: float = 0.28, k: float = 0.5,
) -> Run:
    """One run from (0, 0), p pointing at (length, 0), to arrival or the time limit."""
    alpha0 = math.radians(alpha0_deg)
    x = y = phi = psi = 0.0
    sum_y2 = energy = path = 0.0
    n = 0
    for n in range(1, int(max_duration / dt + 1e-9) + 1):
        px, py = math.cos(phi) * math.cos(psi), math.sin(phi) * math.cos(psi)
        if strategy == "onoff":
            v = v_onoff(x, y, px, py, length, alpha0, v_max)
        elif strategy == "always-on":
            v = v_max
        elif strategy == "off":
            v = 0.0
        else:
            raise ValueError(strategy)
        intensity = 0.0 if v == 0 else i_th + v / k
        energy += intensity * dt
        dr = math.sqrt(2 * (epsilon if v == 0 else 1.0) * d_r * dt)
        dx = rng.gauss(0, 1) * math.sqrt(2 * d_t * dt) + math.sqrt(2) * v * dt * px
        dy = rng.gauss(0, 1) * math.sqrt(2 * d_t * dt) + math.sqrt(2) * v * dt * py
        phi += rng.gauss(0, 1) * dr
        psi += rng.gauss(0, 1) * dr
        x, y = x + dx, y + dy
        sum_y2 += y * y
        path += math.hypot(dx, dy)
        if math.hypot(x - length, y) <= SIGMA_T / 2:
            return Run(True, n * dt, math.sqrt(sum_y2 / n), energy, path)
    return Run(False, n * dt, math.sqrt(sum_y2 / n), energy, path)
