"""The dual method's kernels: every separable criterion under C^T tau = F and per-joint boxes, through its
three-unknown dual (docs/solvers.md, "The dual method", has the derivation and the convergence argument).

Each joint's term is h_j(tau) = q_j tau^2 + c_j s_delta(tau) + lin_j tau + zw / ((u_j - tau)(tau - l_j)), the
separable form of the convex criteria (allocator/separable.py, whose per-joint functions these kernels call). For a
multiplier lambda in R^3 with y = C lambda, tau_j(y_j) = argmin over [l_j, u_j] of h_j(tau) - y_j tau: closed form
for the box criteria, a safeguarded one-dimensional Newton root of h_j'(tau) = y_j for the barriers. The dual
function g(lambda) = sum_j [h_j(tau_j) - y_j tau_j] + lambda^T F is concave with gradient F - C^T tau(lambda); it
is maximised by a regularised semismooth Newton method with an Armijo line search.

Friction circles (traction.model = "circle"): a wheel's two joints (a, b) also share its circle
||(s_a tau_a, s_b tau_b)|| <= beta (s = 1 / lever, beta = mu N); their response is the minimiser over box and
circle together (wheel_response: a one-dimensional secular equation in the circle's multiplier nu, each joint's
response taken with q_j + nu s_j^2 / 2), with a 2 x 2 block of d tau / d y (a rank-one downdate of the diagonal).
The box criteria are the wheels arrays of length 0.

Written in the subset of Python that numba compiles (solvers.compiled.kernel): scalars, loops and arrays.
"""

from __future__ import annotations

import math

import numpy as np

from allocator.feasibility import capacity_of
from allocator.separable import joint_slope, joint_value, zone
from solvers.compiled import inline_kernel, kernel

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
CIRCLE_RTOL = 1e-15  # a wheel's secular equation: | ||f|| - beta | <= CIRCLE_RTOL beta, or the bracket that narrow
CIRCLE_ITERATIONS = 200  # its cap (each step at least a bisection of the bracket)
CIRCLE_GROWTH_STEPS = 200  # x4 each: the bracket's upper end where 0 is outside a joint's box
# box traction's circle arguments (wheels, inv_lever, bound, member): no circles (compiled as constants)
NO_WHEELS = np.zeros((0, 2), dtype=np.int64)
NO_LEVERS = np.zeros((0, 2))
NO_BOUNDS = np.zeros(0)
NO_MEMBERS = np.zeros(0, dtype=np.int64)


@kernel
def joint_response(y: float, q: float, c: float, lin: float, lo: float, up: float, zw: float, delta: float,
                   guess: float) -> tuple[float, float]:
    """(tau_j, d tau_j / d y_j): the minimiser of h_j(tau) - y tau over the box and its derivative (0 where
    tau_j sits on a limit or at the kink of the exact energy). guess: a barrier joint's Newton start."""
    if zw <= 0.0:
        return box_response(y - lin, q, c, lo, up, delta)
    return barrier_response(y, q, c, lin, lo, up, zw, delta, guess)


@kernel
def box_response(s: float, q: float, c: float, lo: float, up: float, delta: float) -> tuple[float, float]:
    """joint_response of a box criterion at the price s = y - lin: the closed form, then clipped (a few lines:
    compiled into the loops that call it)."""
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


@kernel
def barrier_response(y: float, q: float, c: float, lin: float, lo: float, up: float, zw: float, delta: float,
                     guess: float) -> tuple[float, float]:
    """joint_response of a barrier criterion: the root of h'(t) = y in the open box, by a safeguarded Newton
    method from guess."""
    a, b = lo, up  # the root, bracketed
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


@inline_kernel
def wheel_at(nu: float, ya: float, yb: float, a: int, b: int, q: np.ndarray, c: np.ndarray, lin: np.ndarray,
             lo: np.ndarray, up: np.ndarray, zw: float, delta: float, sa: float, sb: float,
             tau: np.ndarray) -> tuple[float, float, float, float]:
    """(tau_a, D_a, tau_b, D_b) at the circle's multiplier nu: each joint's response to its price with the
    circle's term (nu / 2) s_j^2 tau^2 added to its quadratic (Eq. W2 of docs/solvers.md)."""
    ta, da = joint_response(ya, q[a] + 0.5 * nu * sa * sa, c[a], lin[a], lo[a], up[a], zw, delta, tau[a])
    tb, db = joint_response(yb, q[b] + 0.5 * nu * sb * sb, c[b], lin[b], lo[b], up[b], zw, delta, tau[b])
    return ta, da, tb, db


@kernel
def circle_multiplier_bound(ya: float, yb: float, a: int, b: int, lin: np.ndarray, lo: np.ndarray,
                            up: np.ndarray, zw: float, sa: float, sb: float, beta: float) -> float:
    """A nu at which both responses lie in the circle when 0 is inside the box: |tau_j(nu)| <= |y_j - h_j'(0)| /
    (nu s_j^2) (h_j' rises), so nu = ||((y_j - h_j'(0)) / s_j)_j|| / beta (Eq. W4; the kink's c only helps)."""
    total = 0.0
    for j, y, s in ((a, ya, sa), (b, yb, sb)):
        base = lin[j]
        if zw > 0.0 and lo[j] < 0.0 < up[j]:
            base += zw * zone(0.0, lo[j], up[j])[1]
        total += ((y - base) / s) ** 2
    bound = math.sqrt(total) / beta
    return bound if bound > 0.0 else 1.0


@kernel
def toward_inside(ta: float, tb: float, pa: float, pb: float, sa: float, sb: float, beta: float) -> float:
    """The t in [0, 1] with ||s o (p + t (tau - p))|| = beta (p = the box's point nearest 0, inside the circle):
    the segment's crossing of the circle, 1 when tau is inside."""
    ua, ub = sa * pa, sb * pb
    va, vb = sa * (ta - pa), sb * (tb - pb)
    A = va * va + vb * vb
    B = ua * va + ub * vb
    Cc = ua * ua + ub * ub - beta * beta  # < 0
    if A <= 0.0 or (ua + va) ** 2 + (ub + vb) ** 2 <= beta * beta:
        return 1.0
    return max(0.0, min(1.0, (-B + math.sqrt(max(B * B - A * Cc, 0.0))) / A))


@kernel
def wheel_response(ya: float, yb: float, a: int, b: int, q: np.ndarray, c: np.ndarray, lin: np.ndarray,
                   lo: np.ndarray, up: np.ndarray, zw: float, delta: float, sa: float, sb: float, beta: float,
                   tau: np.ndarray) -> tuple[float, float, float, float, float]:
    """A wheel's response (tau_a, tau_b) to its prices (Eq. W1): the minimiser of h_a + h_b - y_a tau_a - y_b tau_b
    over its joints' boxes and its circle ||(s_a tau_a, s_b tau_b)|| <= beta, and the 2 x 2 block (D_aa, D_ab,
    D_bb) of d tau / d y (Eq. W5). tau[a], tau[b]: the barrier joints' Newton starts.

    nu = 0 when the two box responses lie in the circle; otherwise the root of the secular equation
    psi(nu) = 1 / ||f(nu)|| - 1 / beta = 0 (Eq. W3; f = s o tau(nu), psi rises), by Newton's method safeguarded
    by bisection on a bracket [nu_lo, nu_hi]; the answer is moved onto the circle along the segment to the box's
    point nearest 0, so it never leaves the circle."""
    ta, da, tb, db = wheel_at(0.0, ya, yb, a, b, q, c, lin, lo, up, zw, delta, sa, sb, tau)
    norm = math.hypot(sa * ta, sb * tb)
    if norm <= beta:
        return ta, tb, da, 0.0, db
    nu_lo, nu_hi = 0.0, circle_multiplier_bound(ya, yb, a, b, lin, lo, up, zw, sa, sb, beta)
    for _ in range(CIRCLE_GROWTH_STEPS):  # the bound holds when 0 is in the box; else grow it
        ha, _, hb, _ = wheel_at(nu_hi, ya, yb, a, b, q, c, lin, lo, up, zw, delta, sa, sb, tau)
        if math.hypot(sa * ha, sb * hb) <= beta:
            break
        nu_lo, nu_hi = nu_hi, 4.0 * nu_hi
    nu = nu_lo
    if nu > 0.0:
        ta, da, tb, db = wheel_at(nu, ya, yb, a, b, q, c, lin, lo, up, zw, delta, sa, sb, tau)
        norm = math.hypot(sa * ta, sb * tb)
    for _ in range(CIRCLE_ITERATIONS):
        if norm > beta:
            nu_lo = nu
        else:
            nu_hi = nu
        if abs(norm - beta) <= CIRCLE_RTOL * beta or nu_hi - nu_lo <= CIRCLE_RTOL * nu_hi:
            break
        ga, gb = sa * sa * ta, sb * sb * tb
        slope = (ga * ga * da + gb * gb * db) / (norm * norm * norm)  # psi'(nu) >= 0
        step = nu - (1.0 / norm - 1.0 / beta) / slope if slope > 0.0 else -1.0
        if not nu_lo < step < nu_hi:
            step = 0.5 * (nu_lo + nu_hi)
        if step == nu:
            break
        nu = step
        ta, da, tb, db = wheel_at(nu, ya, yb, a, b, q, c, lin, lo, up, zw, delta, sa, sb, tau)
        norm = math.hypot(sa * ta, sb * tb)
    if norm > beta:  # onto the circle (by at most CIRCLE_RTOL of it): never outside
        pa, pb = min(max(0.0, lo[a]), up[a]), min(max(0.0, lo[b]), up[b])
        t = toward_inside(ta, tb, pa, pb, sa, sb, beta)
        ea, eb = ta - pa, tb - pb
        ta, tb = pa + t * ea, pb + t * eb
        for _ in range(8):  # rounding can leave it an ulp outside: step back by a few ulps of t
            if math.hypot(sa * ta, sb * tb) <= beta:
                break
            t *= 1.0 - 8.0 * 2.220446049250313e-16
            ta, tb = pa + t * ea, pb + t * eb
    ga, gb = sa * sa * ta, sb * sb * tb
    den = ga * ga * da + gb * gb * db
    if den <= 0.0:
        return ta, tb, da, 0.0, db
    return ta, tb, da - (da * ga) ** 2 / den, -(da * ga) * (db * gb) / den, db - (db * gb) ** 2 / den


@kernel
def wheel_support(ya: float, yb: float, loa: float, upa: float, lob: float, upb: float, sa: float, sb: float,
                  beta: float) -> float:
    """max of y_a tau_a + y_b tau_b over the wheel's box and circle (Eq. W6): the circle's own maximiser when it
    lies in the box, else the best end of the box's four edges cut by the circle (-inf when they miss it)."""
    wa, wb = ya / sa, yb / sb
    w = math.hypot(wa, wb)
    if w > 0.0:
        ta, tb = beta * wa / (w * sa), beta * wb / (w * sb)
        if loa <= ta <= upa and lob <= tb <= upb:
            return beta * w
    best = -math.inf
    for fixed, s_f, y_f, lo_o, up_o, s_o, y_o in ((loa, sa, ya, lob, upb, sb, yb), (upa, sa, ya, lob, upb, sb, yb),
                                                  (lob, sb, yb, loa, upa, sa, ya), (upb, sb, yb, loa, upa, sa, ya)):
        room = beta * beta - (s_f * fixed) ** 2
        if room < 0.0:
            continue
        half = math.sqrt(room) / s_o
        first, last = max(lo_o, -half), min(up_o, half)
        if first <= last:
            best = max(best, y_f * fixed + max(y_o * first, y_o * last))
    return best


@inline_kernel
def price(C: np.ndarray, lam: np.ndarray, j: int) -> float:
    """y_j = (C lambda)_j, joint j's price."""
    return C[j, 0] * lam[0] + C[j, 1] * lam[1] + C[j, 2] * lam[2]


@inline_kernel
def respond(C: np.ndarray, lam: np.ndarray, q: np.ndarray, c: np.ndarray, lin: np.ndarray, lo: np.ndarray,
            up: np.ndarray, zw: float, delta: float, wheels: np.ndarray, inv_lever: np.ndarray, bound: np.ndarray,
            member: np.ndarray, tau: np.ndarray, D: np.ndarray, off: np.ndarray) -> float:
    """tau(lambda) and d tau / d y into tau (read first as the barrier joints' guesses), D (its diagonal) and off
    (each wheel's off-diagonal entry); returns sum_j [h_j(tau_j) - y_j tau_j], the dual function without
    lambda^T F. Joints with member[j] < 0 (or every joint, when member is empty) have their box alone;
    wheels[k] = (a, b) share circle k,
    ||(inv_lever[k, 0] tau_a, inv_lever[k, 1] tau_b)|| <= bound[k]."""
    value = 0.0
    boxed = member.shape[0] == 0
    for j in range(C.shape[0]):
        if not boxed and member[j] >= 0:
            continue
        y = price(C, lam, j)
        t, d = joint_response(y, q[j], c[j], lin[j], lo[j], up[j], zw, delta, tau[j])
        tau[j] = t
        D[j] = d
        value += joint_value(t, q[j], c[j], lin[j], lo[j], up[j], zw, delta) - y * t
    for k in range(wheels.shape[0]):
        a, b = wheels[k, 0], wheels[k, 1]
        ya, yb = price(C, lam, a), price(C, lam, b)
        ta, tb, daa, dab, dbb = wheel_response(ya, yb, a, b, q, c, lin, lo, up, zw, delta, inv_lever[k, 0],
                                               inv_lever[k, 1], bound[k], tau)
        tau[a], tau[b] = ta, tb
        D[a], D[b], off[k] = daa, dbb, dab
        value += joint_value(ta, q[a], c[a], lin[a], lo[a], up[a], zw, delta) - ya * ta
        value += joint_value(tb, q[b], c[b], lin[b], lo[b], up[b], zw, delta) - yb * tb
    return value


@inline_kernel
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


@inline_kernel
def farkas_excess(C: np.ndarray, F: np.ndarray, lo: np.ndarray, up: np.ndarray, wheels: np.ndarray,
                  inv_lever: np.ndarray, bound: np.ndarray, member: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """(F^T v - sigma(C v), size): sigma(y) = max over the feasible set (the box, and each wheel's circle) of
    y^T tau; an excess above CERTIFICATE_RTOL * size proves that no feasible tau meets F (Farkas' lemma)."""
    fv = F[0] * v[0] + F[1] * v[1] + F[2] * v[2]
    support = 0.0
    size = abs(fv)
    boxed = member.shape[0] == 0
    for j in range(C.shape[0]):
        y = price(C, v, j)
        if boxed or member[j] < 0:
            support += up[j] * y if y > 0.0 else lo[j] * y
        size += abs(y) * max(abs(lo[j]), abs(up[j]))
    for k in range(wheels.shape[0]):
        a, b = wheels[k, 0], wheels[k, 1]
        support += wheel_support(price(C, v, a), price(C, v, b), lo[a], up[a], lo[b], up[b], inv_lever[k, 0],
                                 inv_lever[k, 1], bound[k])
    return fv - support, size


@inline_kernel
def newton_direction(C: np.ndarray, D: np.ndarray, wheels: np.ndarray, off: np.ndarray, grad: np.ndarray,
                     rho: float, floor: float, d: np.ndarray) -> None:
    """d = (M + mu I)^-1 grad with M = C^T (d tau / d y) C (diag(D), and each wheel's off-diagonal entry off[k]
    between its joints wheels[k]) and mu = rho max(trace(M) / 3, floor) (the regularisation relative to M's own
    scale), by the Cholesky factors of the 3x3 matrix (positive definite). M's lower triangle and its factor are
    scalars (m_ab, l_ab): no array is allocated in the Newton loop."""
    m00 = m10 = m11 = m20 = m21 = m22 = 0.0
    for j in range(C.shape[0]):
        w = D[j]
        if w != 0.0:
            c0, c1, c2 = w * C[j, 0], w * C[j, 1], w * C[j, 2]
            m00 += c0 * C[j, 0]
            m10 += c1 * C[j, 0]
            m11 += c1 * C[j, 1]
            m20 += c2 * C[j, 0]
            m21 += c2 * C[j, 1]
            m22 += c2 * C[j, 2]
    for k in range(wheels.shape[0]):
        w = off[k]
        if w != 0.0:
            a, b = wheels[k, 0], wheels[k, 1]
            m00 += w * (C[a, 0] * C[b, 0] + C[b, 0] * C[a, 0])
            m10 += w * (C[a, 1] * C[b, 0] + C[b, 1] * C[a, 0])
            m11 += w * (C[a, 1] * C[b, 1] + C[b, 1] * C[a, 1])
            m20 += w * (C[a, 2] * C[b, 0] + C[b, 2] * C[a, 0])
            m21 += w * (C[a, 2] * C[b, 1] + C[b, 2] * C[a, 1])
            m22 += w * (C[a, 2] * C[b, 2] + C[b, 2] * C[a, 2])
    mu = rho * max((m00 + m11 + m22) / 3.0, floor)
    m00, m11, m22 = m00 + mu, m11 + mu, m22 + mu
    l00 = math.sqrt(max(m00, 1e-300))  # M + mu I = L L^T
    l10 = m10 / l00
    l11 = math.sqrt(max(m11 - l10 * l10, 1e-300))
    l20 = m20 / l00
    l21 = (m21 - l20 * l10) / l11
    l22 = math.sqrt(max(m22 - l20 * l20 - l21 * l21, 1e-300))
    z0 = grad[0] / l00  # L z = grad
    z1 = (grad[1] - l10 * z0) / l11
    z2 = (grad[2] - l20 * z0 - l21 * z1) / l22
    d[2] = z2 / l22  # L^T d = z
    d[1] = (z1 - l21 * d[2]) / l11
    d[0] = (z0 - l10 * d[1] - l20 * d[2]) / l00


@inline_kernel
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
               up: np.ndarray, zw: float, delta: float, wheels: np.ndarray, inv_lever: np.ndarray, bound: np.ndarray,
               member: np.ndarray, lam: np.ndarray, warm: bool, tau: np.ndarray, max_iterations: int, rtol: float,
               certificate: np.ndarray) -> tuple[int, int, float]:
    """Maximise the dual g(lambda) from lam (warm) or from one Newton step of the all-free model (cold), until
    max |F - C^T tau| <= rtol (1 + max |F|). wheels, inv_lever, bound, member: the friction circles (respond; for
    box traction NO_WHEELS, NO_LEVERS, NO_BOUNDS, NO_MEMBERS).

    lam (3) and tau (m; read as the barrier joints' guesses) are overwritten with the last iterate; certificate
    (3) receives the Farkas direction (max |v_k| = 1) when the outcome is INFEASIBLE. Returns (outcome, iterations,
    max |F - C^T tau|)."""
    return dual_solve_in(C, F, q, c, lin, lo, up, zw, delta, wheels, inv_lever, bound, member, lam, warm, tau,
                         max_iterations, rtol, certificate, workspace(C.shape[0]))


# the rows of dual_solve_in's workspace, each max(m, 3) long: the iterate's and the trial point's curvatures, the
# trial torques, the wheels' off-diagonal curvatures (iterate, trial), the trial multiplier, the gradients (iterate,
# trial) and the Newton direction
W_D, W_TAU_T, W_D_T, W_OFF, W_OFF_T, W_LAM_T, W_GRAD, W_GRAD_T, W_DIR = range(9)
WORK_ROWS = 9


@kernel
def workspace(m: int) -> np.ndarray:
    """A workspace of dual_solve_in for m joints."""
    return np.empty((WORK_ROWS, max(m, 3)))


@inline_kernel
def dual_solve_in(C: np.ndarray, F: np.ndarray, q: np.ndarray, c: np.ndarray, lin: np.ndarray, lo: np.ndarray,
                  up: np.ndarray, zw: float, delta: float, wheels: np.ndarray, inv_lever: np.ndarray,
                  bound: np.ndarray, member: np.ndarray, lam: np.ndarray, warm: bool, tau: np.ndarray,
                  max_iterations: int, rtol: float, certificate: np.ndarray,
                  work: np.ndarray) -> tuple[int, int, float]:
    """dual_solve in a workspace of its own (workspace(m), overwritten): a loop over many problems allocates it
    once."""
    m = C.shape[0]
    D, tau_t, D_t = work[W_D, :m], work[W_TAU_T, :m], work[W_D_T, :m]
    lam_t, grad, grad_t, d = work[W_LAM_T, :3], work[W_GRAD, :3], work[W_GRAD_T, :3], work[W_DIR, :3]
    off, off_t = work[W_OFF, :wheels.shape[0]], work[W_OFF_T, :wheels.shape[0]]
    off[:] = 0.0
    off_t[:] = 0.0
    f_max = max(abs(F[0]), abs(F[1]), abs(F[2]))
    capacity = capacity_of(C, lo, up)
    scale = 1.0 + f_max + capacity
    tol = rtol * (1.0 + f_max)
    m_ref = reference_curvature(C, q, c, lin, lo, up, zw, delta, D)
    if m_ref <= 0.0:
        m_ref = 1.0
    first = 0 if warm else 1  # the cold start's step counts as an iteration
    previous = math.inf  # the residual before the last step (Farkas test below)
    if not warm:  # lambda_0: the Newton step from 0 of the model in which every joint is free
        lam[:] = 0.0
        respond(C, lam, q, c, lin, lo, up, zw, delta, wheels, inv_lever, bound, member, tau, D_t, off_t)
        previous = wrench_gap(C, F, tau, grad)
        off_t[:] = 0.0  # (the all-free model: no circle either)
        newton_direction(C, D, wheels, off_t, grad, 1e-12, m_ref, lam)
    value = respond(C, lam, q, c, lin, lo, up, zw, delta, wheels, inv_lever, bound, member, tau, D, off)
    value += lam[0] * F[0] + lam[1] * F[1] + lam[2] * F[2]
    residual = wrench_gap(C, F, tau, grad)
    for it in range(max_iterations):
        if residual <= tol:
            return OPTIMAL, it + first, residual
        newton_direction(C, D, wheels, off, grad, 1e-12 + min(1e-10, residual / scale), 1e-10 * m_ref, d)
        if not residual <= 0.5 * previous:  # a wrench beyond reach keeps the residual from halving
            for v in (d, lam):
                excess, size = farkas_excess(C, F, lo, up, wheels, inv_lever, bound, member, v)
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
            value_t = respond(C, lam_t, q, c, lin, lo, up, zw, delta, wheels, inv_lever, bound, member, tau_t, D_t,
                              off_t)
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
        off[:] = off_t
        grad[:] = grad_t
        value, residual, previous = value_t, residual_t, residual
    if residual <= tol:
        return OPTIMAL, max_iterations + first, residual
    return NOT_CONVERGED, max_iterations + first, residual
