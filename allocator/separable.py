"""The convex criteria as sums of one-joint terms (docs/spec.md section 4; docs/solvers.md, "The dual method").

Every convex criterion (energy, min_norm, feasible_zone, energy_zone) is H(tau) = sum_j h_j(tau_j) with

    h_j(t) = q_j t^2 + c_j s_delta(t) + lin_j t + zw / ((u_j - t)(t - l_j)),

s_delta the smoothed |.| of docs/spec.md section 4 (|.| at delta = 0) and the last term only when zw > 0:
min_norm is q = w; the energy of Eq. 22 is q = kappa_b, c = kappa_a + |qd| / 2, lin = qd / 2 (the smoothed
[y]+ of sign(qd) tau is (sign(qd) tau + s_delta(tau)) / 2); feasible_zone is zw = 1 (Eq. 37) and energy_zone adds
zw = w to the energy. The per-joint functions here are written in the subset of Python numba compiles
(allocator.compiled.kernel): the compiled control step (solvers/dual_step.py) and the shared checks of every
backend (the certificate, the objective) call the same ones.
"""

from __future__ import annotations

import numpy as np

from .compiled import kernel
from .criteria import Criterion

KINK_BAND = 1e-7  # a torque within this of 0 sits at the exact energy's kink (Criterion.subgradient_interval)


def separable_form(crit: Criterion) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """(q, c, lin, zw, delta) of a convex criterion bound to a step's data (delta 0 without an energy term)."""
    info = crit.info
    m = crit.lower.shape[0]
    q = np.asarray(crit.weights, dtype=float) if info.quadratic else np.zeros(m)
    c, lin = np.zeros(m), np.zeros(m)
    if info.energy:
        kb, c, lin = energy_terms(crit)
        q = q + kb
    zw = crit.barrier_weight if info.barrier else 0.0
    return q, c, lin, float(zw), float(crit.delta) if info.energy else 0.0


def energy_terms(crit: Criterion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kappa_b, c, lin) of the energy of Eq. 22 in the separable form: P_j = kappa_b t^2 + c s_delta(t) + lin t
    with c = kappa_a + |qd| / 2 and lin = qd / 2."""
    return crit.kappa_b, crit.kappa_a + 0.5 * crit.abs_joint_velocity, 0.5 * crit.joint_velocity


@kernel
def envelope(t: float, delta: float) -> tuple[float, float, float]:
    """s_delta(t), the smoothed |t| (t^2 / (2 delta) + delta / 2 within delta, |t| outside; |t| at delta = 0),
    and its first and second derivatives."""
    a = abs(t)
    sign = 1.0 if t > 0.0 else (-1.0 if t < 0.0 else 0.0)
    if delta <= 0.0:
        return a, sign, 0.0
    if a <= delta:
        return t * t / (2.0 * delta) + 0.5 * delta, t / delta, 1.0 / delta
    return a, sign, 0.0


@kernel
def zone(t: float, lo: float, up: float) -> tuple[float, float, float]:
    """1/g (Eq. 37's term) with g = (u - t)(t - l), and its first and second derivatives (inside the box)."""
    g = (up - t) * (t - lo)
    g1 = up + lo - 2.0 * t
    return 1.0 / g, -g1 / (g * g), (2.0 * g1 * g1 + 2.0 * g) / (g * g * g)


@kernel
def joint_value(t: float, q: float, c: float, lin: float, lo: float, up: float, zw: float, delta: float) -> float:
    """h_j(t) (+inf outside the open box for a barrier term)."""
    h = q * t * t + lin * t
    if c != 0.0:
        h += c * envelope(t, delta)[0]
    if zw > 0.0:
        if not lo < t < up:
            return np.inf
        h += zw * zone(t, lo, up)[0]
    return h


@kernel
def joint_slope(t: float, q: float, c: float, lin: float, lo: float, up: float, zw: float,
                delta: float) -> tuple[float, float]:
    """h_j'(t) and h_j''(t) (strictly inside the box for a barrier term; 0 for |.|'s slope at its kink)."""
    _, a1, a2 = envelope(t, delta)
    h1, h2 = 2.0 * q * t + c * a1 + lin, 2.0 * q + c * a2
    if zw > 0.0:
        _, z1, z2 = zone(t, lo, up)
        h1 += zw * z1
        h2 += zw * z2
    return h1, h2


@kernel
def joint_subgradient(t: float, q: float, c: float, lin: float, lo: float, up: float, zw: float,
                      delta: float) -> tuple[float, float]:
    """The ends of the subdifferential of h_j at t: the slope twice where h_j is differentiable; at the exact
    energy's kink (delta = 0, |t| <= KINK_BAND) the slopes of c |.| + lin t at 0, [lin - c, lin + c] (= [-kappa_a
    + min(qd, 0), kappa_a + max(qd, 0)]), plus the barrier's slope."""
    if delta <= 0.0 and c != 0.0 and abs(t) <= KINK_BAND:
        base = lin
        if zw > 0.0:
            base += zw * zone(t, lo, up)[1]
        return base - c, base + c
    h1 = joint_slope(t, q, c, lin, lo, up, zw, delta)[0]
    return h1, h1


@kernel
def joint_curvature_floor(q: float, lo: float, up: float, zw: float) -> float:
    """mu_j <= h_j'' everywhere on (l_j, u_j): 2 q_j, plus 32 zw / (u_j - l_j)^4 for the barrier (its least
    curvature, at the box's centre)."""
    mu = 2.0 * q
    if zw > 0.0:
        width = up - lo
        mu += zw * 32.0 / (width * width * width * width)
    return mu


@kernel
def objective(tau: np.ndarray, q: np.ndarray, c: np.ndarray, lin: np.ndarray, lo: np.ndarray, up: np.ndarray,
              zw: float, delta: float) -> float:
    """H(tau) = sum_j h_j(tau_j)."""
    total = 0.0
    for j in range(tau.shape[0]):
        total += joint_value(tau[j], q[j], c[j], lin[j], lo[j], up[j], zw, delta)
    return total
