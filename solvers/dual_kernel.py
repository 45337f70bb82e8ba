"""The dual method's kernels: every separable criterion under C^T tau = F and per-joint boxes, through its
three-unknown dual (docs/solvers.md, "The dual method", has the derivation and the convergence argument).

Each joint's term is h_j(tau) = q_j tau^2 + c_j s_delta(tau) + lin_j tau + zw / ((u_j - tau)(tau - l_j)), the
separable form of the convex criteria (allocator/separable.py, whose per-joint functions these kernels call). For a
multiplier lambda in R^3 with y = C lambda, tau_j(y_j) = argmin over [l_j, u_j] of h_j(tau) - y_j tau: closed form
for the box criteria, a safeguarded one-dimensional Newton root of h_j'(tau) = y_j for the barriers. The dual
function g(lambda) = sum_j [h_j(tau_j) - y_j tau_j] + lambda^T F is concave with gradient F - C^T tau(lambda); it
is maximised by a regularised semismooth Newton method with an Armijo line search.

Written in the subset of Python that numba compiles (solvers.compiled.kernel): scalars, loops and arrays.
"""

from __future__ import annotations

import math

import numpy as np

from allocator.separable import joint_slope, joint_value, zone
from solvers.compiled import kernel

# the outcome of dual_solve, defined once
OPTIMAL = 0  # max |F - C^T tau| within the tolerance
INFEASIBLE = 1  # a Farkas certificate v: F^T v > max over the box of (C v)^T tau
NOT_CONVERGED = 2  # the iteration cap
STALLED = 3  # the line search found no ascent (floating-point resolution): the caller checks the residual
OUTCOMES = ("optimal", "infeasible", "iteration cap reached", "stalled")

CERTIFICATE_RTOL = 1e-9  # F^T v - sigma(C v) > CERTIFICATE_RTOL (|F^T v| + sum_j |(C v)_j| max(|l_j|, |u_j|))
ARMIJO = 1e-4  # sufficient ascent of the line search
LINE_SEARCH_HALVINGS = 80
STEP_GROWTH = 10.0  # a Newton step moves lambda by at most this times max(|lambda|, (1 + |F|) / the Newton scale)
ROOT_ITERATIONS = 200  # cap of a barrier joint's safeguarded Newton (bisection alone needs ~1100 at most)


@kernel
def joint_response(y: float, q: float, c: float, lin: float, lo: float, up: float, zw: float, delta: float,
                   guess: float) -> tuple[float, float]:
    """(tau_j, d tau_j / d y_j): the minimiser of h_j(tau) - y tau over the box and its derivative (0 where
    tau_j sits on a limit or at the kink of the exact energy). guess: a barrier joint's Newton start."""
    s = y - lin
    if zw <= 0.0:  # a box criterion: closed form, then clipped
        sign = 1.0 if s > 0.0 else -1.0
        if delta > 0.0 and (2.0 * q + c / delta) * delta >= abs(s):  # inside the smoothing zone
            a = 2.0 * q + c / delta
            t, d = (s / a, 1.0 / a) if a > 0.0 else (0.0, 0.0)
        elif delta <= 0.0 and abs(s) <= c:  # the kink of |.|: tau = 0 for a whole interval of prices
            t, d = 0.0, 0.0
        elif q > 0.0:
            t, d = (s - c * sign) / (2.0 * q), 0.5 / q
        else:  # no curvature beyond the smoothing zone: the limit in the price's direction
            t, d = sign * math.inf, 0.0
        if t < lo:
            return lo, 0.0
        if t > up:
            return up, 0.0
        return t, d
    a, b = lo, up  # the root of h'(t) = y in the open box, bracketed
    if delta <= 0.0 and c > 0.0 and lo < 0.0 < up:  # the exact energy's kink at 0 lies inside
        base = lin + zw * zone(0.0, lo, up)[1]
        if base - c <= y <= base + c:
            return 0.0, 0.0
        if y < base - c:
            b = 0.0
        else:
            a = 0.0
    t = guess if a < guess < b else 0.5 * (a + b)
    for _ in range(ROOT_ITERATIONS):
        h1, h2 = joint_slope(t, q, c, lin, lo, up, zw, delta)
        r = h1 - y
        if r > 0.0:
            b = t
        elif r < 0.0:
            a = t
        else:
            break
        step = t - r / h2
        if not a < step < b:
            step = 0.5 * (a + b)
        if step == t or not a < step < b:
            break
        t = step
    return t, 1.0 / joint_slope(t, q, c, lin, lo, up, zw, delta)[1]


@kernel
def respond(C: np.ndarray, lam: np.ndarray, q: np.ndarray, c: np.ndarray, lin: np.ndarray, lo: np.ndarray,
            up: np.ndarray, zw: float, delta: float, tau: np.ndarray, D: np.ndarray) -> float:
    """tau(lambda) and D = d tau / d y into tau (read first as the barrier joints' guesses) and D; returns
    sum_j [h_j(tau_j) - y_j tau_j], the dual function without lambda^T F."""
    value = 0.0
    for j in range(C.shape[0]):
        y = C[j, 0] * lam[0] + C[j, 1] * lam[1] + C[j, 2] * lam[2]
        t, d = joint_response(y, q[j], c[j], lin[j], lo[j], up[j], zw, delta, tau[j])
        tau[j] = t
        D[j] = d
        value += joint_value(t, q[j], c[j], lin[j], lo[j], up[j], zw, delta) - y * t
    return value


@kernel
def wrench_gap(C: np.ndarray, F: np.ndarray, tau: np.ndarray, out: np.ndarray) -> float:
    """out = F - C^T tau (the dual gradient); returns max |out|."""
    worst = 0.0
    for k in range(3):
        s = F[k]
        for j in range(C.shape[0]):
            s -= C[j, k] * tau[j]
        out[k] = s
        worst = max(worst, abs(s))
    return worst


@kernel
def farkas_excess(C: np.ndarray, F: np.ndarray, lo: np.ndarray, up: np.ndarray,
                  v: np.ndarray) -> tuple[float, float]:
    """(F^T v - sigma(C v), scale): sigma(y) = max over the box of y^T tau; an excess above
    CERTIFICATE_RTOL * scale proves that no tau in the box meets F (Farkas' lemma)."""
    fv = F[0] * v[0] + F[1] * v[1] + F[2] * v[2]
    support = 0.0
    scale = abs(fv)
    for j in range(C.shape[0]):
        y = C[j, 0] * v[0] + C[j, 1] * v[1] + C[j, 2] * v[2]
        support += up[j] * y if y > 0.0 else lo[j] * y
        scale += abs(y) * max(abs(lo[j]), abs(up[j]))
    return fv - support, scale


@kernel
def newton_direction(C: np.ndarray, D: np.ndarray, grad: np.ndarray, rho: float, floor: float,
                     d: np.ndarray) -> None:
    """d = (M + mu I)^-1 grad with M = C^T diag(D) C and mu = rho max(trace(M) / 3, floor) (the regularisation
    relative to M's own scale), by the Cholesky factors of the 3x3 matrix (positive definite)."""
    M = np.zeros((3, 3))
    for j in range(C.shape[0]):
        w = D[j]
        if w != 0.0:
            for a in range(3):
                for b in range(a + 1):
                    M[a, b] += w * C[j, a] * C[j, b]
    mu = rho * max((M[0, 0] + M[1, 1] + M[2, 2]) / 3.0, floor)
    for a in range(3):
        M[a, a] += mu
    L = np.zeros((3, 3))
    for a in range(3):
        for b in range(a + 1):
            s = M[a, b]
            for k in range(b):
                s -= L[a, k] * L[b, k]
            L[a, b] = math.sqrt(max(s, 1e-300)) if a == b else s / L[b, b]
    z = np.zeros(3)
    for a in range(3):
        s = grad[a]
        for k in range(a):
            s -= L[a, k] * z[k]
        z[a] = s / L[a, a]
    for a in range(2, -1, -1):
        s = z[a]
        for k in range(a + 1, 3):
            s -= L[k, a] * d[k]
        d[a] = s / L[a, a]


@kernel
def reference_curvature(C: np.ndarray, q: np.ndarray, c: np.ndarray, lin: np.ndarray, lo: np.ndarray,
                        up: np.ndarray, zw: float, delta: float, D: np.ndarray) -> float:
    """D_j = 1 / h_j'' at the box's centre as if no limit and no kink were active (the scale of the Newton
    matrix when every joint is free); returns trace(C^T diag(D) C) / 3 (the regularisation's scale)."""
    total = 0.0
    for j in range(C.shape[0]):
        mid = 0.5 * (lo[j] + up[j])
        h2 = 2.0 * q[j]
        if delta > 0.0:
            h2 += c[j] / delta
        if zw > 0.0:
            h2 += zw * zone(mid, lo[j], up[j])[2]
        D[j] = 1.0 / h2 if h2 > 0.0 else 0.0
        total += D[j] * (C[j, 0] ** 2 + C[j, 1] ** 2 + C[j, 2] ** 2)
    return total / 3.0


@kernel
def dual_solve(C: np.ndarray, F: np.ndarray, q: np.ndarray, c: np.ndarray, lin: np.ndarray, lo: np.ndarray,
               up: np.ndarray, zw: float, delta: float, lam: np.ndarray, warm: bool, tau: np.ndarray,
               max_iterations: int, rtol: float, certificate: np.ndarray) -> tuple[int, int, float]:
    """Maximise the dual g(lambda) from lam (warm) or from one Newton step of the all-free model (cold), until
    max |F - C^T tau| <= rtol (1 + max |F|).

    lam (3) and tau (m; read as the barrier joints' guesses) are overwritten with the last iterate; certificate
    (3) receives the Farkas direction (max |v_k| = 1) when the outcome is INFEASIBLE. Returns (outcome, iterations,
    max |F - C^T tau|)."""
    m = C.shape[0]
    D = np.empty(m)
    tau_t = np.empty(m)
    D_t = np.empty(m)
    lam_t = np.empty(3)
    grad = np.empty(3)
    grad_t = np.empty(3)
    d = np.empty(3)
    f_max = max(abs(F[0]), abs(F[1]), abs(F[2]))
    capacity = 0.0
    for k in range(3):
        s = 0.0
        for j in range(m):
            s += abs(C[j, k]) * max(abs(lo[j]), abs(up[j]))
        capacity = max(capacity, s)
    scale = 1.0 + f_max + capacity
    tol = rtol * (1.0 + f_max)
    m_ref = reference_curvature(C, q, c, lin, lo, up, zw, delta, D)
    if m_ref <= 0.0:
        m_ref = 1.0
    first = 0 if warm else 1  # the cold start's step counts as an iteration
    if not warm:  # lambda_0: the Newton step from 0 of the model in which every joint is free
        lam[:] = 0.0
        respond(C, lam, q, c, lin, lo, up, zw, delta, tau, D_t)
        wrench_gap(C, F, tau, grad)
        newton_direction(C, D, grad, 1e-12, m_ref, lam)
    value = respond(C, lam, q, c, lin, lo, up, zw, delta, tau, D) + lam[0] * F[0] + lam[1] * F[1] + lam[2] * F[2]
    residual = wrench_gap(C, F, tau, grad)
    for it in range(max_iterations):
        if residual <= tol:
            return OPTIMAL, it + first, residual
        newton_direction(C, D, grad, 1e-12 + min(1e-10, residual / scale), 1e-10 * m_ref, d)
        for v in (d, lam):
            excess, size = farkas_excess(C, F, lo, up, v)
            if size > 0.0 and excess > CERTIFICATE_RTOL * size:
                certificate[:] = v / max(abs(v[0]), abs(v[1]), abs(v[2]))
                return INFEASIBLE, it + first, residual
        slope = grad[0] * d[0] + grad[1] * d[1] + grad[2] * d[2]
        # a step at most STEP_GROWTH times the multiplier's size (or its natural scale F / M): where the Newton
        # matrix is (nearly) singular, every joint at a limit or at a kink, d is long along the flat directions
        length = max(abs(d[0]), abs(d[1]), abs(d[2]))
        reach = STEP_GROWTH * max(abs(lam[0]), abs(lam[1]), abs(lam[2]), (1.0 + f_max) / m_ref)
        step = 1.0 if length <= reach else reach / length
        accepted = False
        for _ in range(LINE_SEARCH_HALVINGS):
            for k in range(3):
                lam_t[k] = lam[k] + step * d[k]
            tau_t[:] = tau
            value_t = respond(C, lam_t, q, c, lin, lo, up, zw, delta, tau_t, D_t)
            value_t += lam_t[0] * F[0] + lam_t[1] * F[1] + lam_t[2] * F[2]
            residual_t = wrench_gap(C, F, tau_t, grad_t)
            if value_t >= value + ARMIJO * step * slope:
                accepted = True
            elif residual_t <= 0.5 * residual and value_t >= value - 1e-14 * (1.0 + abs(value)):
                accepted = True  # at floating-point resolution of g, the gradient still falls
            if accepted:
                break
            step *= 0.5
        if not accepted or (lam_t[0] == lam[0] and lam_t[1] == lam[1] and lam_t[2] == lam[2]):
            return STALLED, it + first, residual
        lam[:] = lam_t
        tau[:] = tau_t
        D[:] = D_t
        grad[:] = grad_t
        value, residual = value_t, residual_t
    if residual <= tol:
        return OPTIMAL, max_iterations + first, residual
    return NOT_CONVERGED, max_iterations + first, residual
