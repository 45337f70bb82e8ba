"""What every backend shares around the optimisation: feasibility, saturation, polishing, optimality.

- strictly_feasible_point: a tau with C^T tau = F and the largest margin to the limits (an LP, HiGHS);
- closest_wrench: docs/spec.md section 4's saturated result, the in-limit tau closest to the wrench (bounded least
  squares); the unallocated wrench F - C^T tau is unique even where tau is not;
- polish: pull a solver's answer exactly into the box and back onto C^T tau = F;
- kkt_residual: the optimality measure reported for every backend.
"""

from __future__ import annotations

import dataclasses
from math import isfinite, sqrt

import numpy as np
from scipy.linalg import lstsq
from scipy.optimize import linprog, lsq_linear, minimize

from .compiled import inline_kernel, kernel
from .criteria import Criterion
from .traction import Contact, gauge, into_contact, polygon_normals


def three_column_least_squares(C: list, rows: list, target: list, max_cond: float
                               ) -> tuple[float, float, float] | None:
    """The least-squares lam of C[rows] lam = target for a C of three columns (three_column_fit), or None when
    the normal equations are singular or worse conditioned than max_cond."""
    lam = np.empty(3)
    A = np.asarray(C, dtype=float).reshape(-1, 3)
    if not three_column_fit(A, np.asarray(rows, dtype=np.int64), np.asarray(target, dtype=float), len(rows),
                            float(max_cond), lam):
        return None
    return float(lam[0]), float(lam[1]), float(lam[2])


@kernel
def three_column_fit(C: np.ndarray, rows: np.ndarray, target: np.ndarray, count: int, max_cond: float,
                     lam: np.ndarray) -> bool:
    """lam (3) = the least-squares solution of C[rows[:count]] lam = target[:count] for a C of three columns, by
    Cholesky of the 3 x 3 normal equations (normal_equations_fit). False when they are singular or worse
    conditioned than max_cond (numpy's lstsq decides then)."""
    sums = NO_ROWS
    for k in range(count):
        j = rows[k]
        sums = with_row(sums, C[j, 0], C[j, 1], C[j, 2], target[k])
    ok, l0, l1, l2 = normal_equations_fit(sums, max_cond)
    if ok:
        lam[0], lam[1], lam[2] = l0, l1, l2
    return ok


NO_ROWS = (0.0,) * 9  # the normal equations of no row: N's upper triangle n00, n01, n02, n11, n12, n22, then b


@kernel
def with_row(sums: tuple, c0: float, c1: float, c2: float, y: float) -> tuple:
    """The normal equations (N = A^T A's upper triangle, then b = A^T y) with one more row (c0, c1, c2) of A and
    its target y."""
    n00, n01, n02, n11, n12, n22, b0, b1, b2 = sums
    return (n00 + c0 * c0, n01 + c0 * c1, n02 + c0 * c2, n11 + c1 * c1, n12 + c1 * c2, n22 + c2 * c2,
            b0 + c0 * y, b1 + c1 * y, b2 + c2 * y)


@kernel
def normal_equations_fit(sums: tuple, max_cond: float) -> tuple[bool, float, float, float]:
    """(ok, lam) with N lam = b, the 3 x 3 normal equations of a least-squares fit A lam = y (sums: with_row's),
    by Cholesky N = R^T R. ok is False when N is singular or ||A||_F ||A^+||_F (an upper bound on cond_2(A))
    exceeds max_cond."""
    n00, n01, n02, n11, n12, n22, b0, b1, b2 = sums
    # R upper triangular [[r00, r01, r02], [0, r11, r12], [0, 0, r22]]; R^-1 = [[i00, i01, i02], ...]
    if not n00 > 0.0:
        return False, 0.0, 0.0, 0.0
    r00 = sqrt(n00)
    r01, r02 = n01 / r00, n02 / r00
    d1 = n11 - r01 * r01
    if not d1 > 0.0:
        return False, 0.0, 0.0, 0.0
    r11 = sqrt(d1)
    r12 = (n12 - r01 * r02) / r11
    d2 = n22 - r02 * r02 - r12 * r12
    if not d2 > 0.0:
        return False, 0.0, 0.0, 0.0
    r22 = sqrt(d2)
    i00, i11, i22 = 1.0 / r00, 1.0 / r11, 1.0 / r22
    i01 = -r01 * i00 * i11
    i12 = -r12 * i11 * i22
    i02 = (r01 * r12 - r02 * r11) * i00 * i11 * i22
    # ||A||_F^2 = trace N = ||R||_F^2 and ||A^+||_F = ||R^-1||_F
    inv_f2 = i00 * i00 + i01 * i01 + i02 * i02 + i11 * i11 + i12 * i12 + i22 * i22
    if not (n00 + n11 + n22) * inv_f2 <= max_cond * max_cond:
        return False, 0.0, 0.0, 0.0
    # lam = R^-1 R^-T b
    y0 = i00 * b0
    y1 = i01 * b0 + i11 * b1
    y2 = i02 * b0 + i12 * b1 + i22 * b2
    return True, i00 * y0 + i01 * y1 + i02 * y2, i11 * y1 + i12 * y2, i22 * y2


def strictly_feasible_point(C: np.ndarray, wrench: np.ndarray, lower: np.ndarray,
                            upper: np.ndarray) -> tuple[np.ndarray | None, float]:
    """The tau with C^T tau = F maximising the margin s = min_j min(tau_j - l_j, u_j - tau_j).

    Returns (tau, margin); margin <= 0 means no strictly feasible tau exists; tau is None when even the
    closed box cannot meet the wrench.
    """
    m = C.shape[0]
    half = 0.5 * float(np.min(upper - lower))
    # variables [tau, s]; maximise s
    cost = np.zeros(m + 1)
    cost[-1] = -1.0
    eye = np.eye(m)
    ones = np.ones((m, 1))
    A_ub = np.block([[-eye, ones], [eye, ones]])
    b_ub = np.concatenate([-lower, upper])
    A_eq = np.hstack([C.T, np.zeros((3, 1))])
    bounds = [(lo, up) for lo, up in zip(lower, upper)] + [(None, half)]
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=wrench, bounds=bounds, method="highs")
    if res.status != 0:
        return None, -np.inf
    tau = res.x[:m]
    return tau, float(res.x[-1])


WRENCH_RTOL = 1e-6  # relative wrench tolerance: a wrench is met when missed by at most this times its size ...
POLISHED = 1e-12  # polish: a residual max |F - C^T tau| <= POLISHED (1 + max |F|) needs no correction
WRENCH_FLOOR = 1e-9  # ... plus this times the robot's wrench capacity here (for wrenches of nearly zero size)


def optimality_tolerance(tolerance: float, gradient: np.ndarray) -> float:
    """The stopping tolerance of the iterative methods (gpm, newton, the SQP of the barrier criteria):
    options.tolerance relative to the criterion's gradient, tolerance * (1 + ||grad H(tau)||_inf). Absolute on a
    criterion whose gradient is ~1e7 (barriers of narrow limits, huge wrenches) it cannot be met in floating
    point (eps ||grad H|| is already 1e-9) and a call ran to its iteration cap (docs/solvers.md, tolerances)."""
    return tolerance * (1.0 + (float(np.abs(gradient).max()) if gradient.size else 0.0))


def wrench_capacity(C: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """The largest wrench component the joints could produce one at a time: max_k sum_j |C_jk| max(|l_j|, |u_j|)
    (a scale for absolute tolerances that does not depend on the wrench asked for)."""
    bound = np.maximum(np.abs(lower), np.abs(upper))
    return float((np.abs(C) * bound[:, None]).sum(axis=0).max()) if C.size else 0.0


@inline_kernel
def capacity_of(C: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """wrench_capacity for a C of three columns, in the compiled kernels' loops."""
    capacity = 0.0
    for k in range(3):
        s = 0.0
        for j in range(C.shape[0]):
            s += abs(C[j, k]) * max(abs(lower[j]), abs(upper[j]))
        capacity = max(capacity, s)
    return capacity


def wrench_tolerance(C: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """The one wrench tolerance (docs/solvers.md): relative to |F|, with a floor relative to the capacity."""
    return WRENCH_RTOL * float(np.abs(wrench).max()) + WRENCH_FLOOR * (1.0 + wrench_capacity(C, lower, upper))


def lost_directions(C: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Orthonormal wrench directions (rows, shape (k, 3)) that no torque produces: the null space of C
    (rank-deficient statics: coincident casters, failed motors). Empty (0, 3) when C^T has full rank 3."""
    if C.shape[0] == 0:
        return np.eye(3)
    _, s, Vt = np.linalg.svd(C, full_matrices=True)
    r = int(np.sum(s > tol * max(s[0], 1e-300))) if s.size else 0
    return Vt[r:]


def closest_wrench(C: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                   weights: tuple | np.ndarray | None = None,
                   contact: Contact | None = None) -> tuple[np.ndarray, np.ndarray]:
    """docs/spec.md section 4's saturated result: the in-limit tau minimising ||W (C^T tau - F)|| (W = diag(weights),
    default I), and the unallocated wrench F - C^T tau (unique even where tau is not).

    A bounded least-squares problem (a convex QP) solved by BVLS, then certified by its KKT conditions
    (gradient sign at the active bounds, zero on the free joints, to a relative tolerance); if BVLS's answer
    is not certified (it can stop early) or is not finite, a second solve by the trust-region reflective
    method from it, and the better certified one is kept. Raises FloatingPointError if neither is finite.

    With friction circles (contact; or their polygons) the least squares is a small SOCP (a QP with linear
    rows for polygons), solved by SLSQP from the box answer moved radially into the circles; the returned
    torques are certified feasible (clipped to the box, moved into every circle), and the SLSQP answer is kept
    only where it beats that feasible start (tests compare it with Clarabel's SOCP)."""
    if contact is not None:
        return _closest_wrench_contact(C, wrench, lower, upper, weights, contact)
    CT = C.T if weights is None else np.asarray(weights, dtype=float)[:, None] * C.T
    F = wrench if weights is None else np.asarray(weights, dtype=float) * wrench
    best = None
    for method in ("bvls", "trf"):
        try:
            res = lsq_linear(CT, F, bounds=(lower, upper), method=method, tol=1e-13,
                             **({"lsq_solver": "exact", "max_iter": 5000} if method == "trf" else {}))
        except (ValueError, np.linalg.LinAlgError):
            continue
        if not np.all(np.isfinite(res.x)):
            continue
        tau = np.minimum(np.maximum(res.x, lower), upper)
        r = CT @ tau - F
        cost, cert = float(r @ r), _bvls_certified(CT, r, tau, lower, upper)
        if best is None or (cert and not best[2]) or (cert == best[2] and cost < best[1]):
            best = (tau, cost, cert)
        if cert:
            break
    if best is None:
        raise FloatingPointError("the closest-wrench least squares found no finite torque")
    tau = best[0]
    return tau, wrench - C.T @ tau


def _contact_constraint(contact: Contact, nx: int) -> dict:
    """SLSQP's inequality g(x) >= 0 (x = [tau, ...]): 1 - ||f_k / bound_k||^2 per circle, or the polygon's
    facets cos(pi/k) bound - n_j . f (divided by bound) per wheel and facet."""
    J, inv, R = contact.joints, contact.inv_lever, contact.bound
    K = len(R)
    if contact.polygon:
        normals, apothem = polygon_normals(contact.polygon)
        rows = np.zeros((K * len(normals), nx))
        for k in range(K):
            for c in range(2):
                rows[k * len(normals):(k + 1) * len(normals), J[k, c]] = normals[:, c] * inv[k, c] / R[k]
        return {"type": "ineq", "fun": lambda x: apothem - rows @ x, "jac": lambda x: -rows}

    def fun(x):
        f = x[J] * inv / R[:, None]
        return 1.0 - (f * f).sum(axis=1)

    def jac(x):
        out = np.zeros((K, nx))
        g = -2.0 * x[J] * (inv / R[:, None]) ** 2
        for c in range(2):
            out[np.arange(K), J[:, c]] = g[:, c]
        return out
    return {"type": "ineq", "fun": fun, "jac": jac}


def _feasible(tau: np.ndarray, lower: np.ndarray, upper: np.ndarray, contact: Contact) -> np.ndarray:
    """tau clipped to the box and moved radially into every circle (or polygon): feasible by construction
    (the box holds 0, and a radial shrink toward 0 stays in the box)."""
    return into_contact(np.minimum(np.maximum(tau, lower), upper), contact)


def _closest_wrench_contact(C, wrench, lower, upper, weights, contact):
    w = np.ones(3) if weights is None else np.asarray(weights, dtype=float)
    CT, F = w[:, None] * C.T, w * wrench
    box_tau, _ = closest_wrench(C, wrench, lower, upper, weights)
    start = _feasible(box_tau, lower, upper, contact)

    def cost(tau):
        r = CT @ tau - F
        return 0.5 * float(r @ r)
    best = start
    if gauge(box_tau, contact).max() > 1.0:  # else the box's answer is already inside every circle
        # SLSQP in scaled variables y = tau / s (s: the box's half-width) on the cost / |F|^2, restarted once
        # from its own answer (SLSQP's stopping test is on the cost's change: the restart tightens it)
        s = np.maximum(np.maximum(-lower, upper), 1e-12)
        CTs = CT * s
        norm = 1.0 / max(float(F @ F), 1e-300)
        scaled = dataclasses.replace(contact, inv_lever=contact.inv_lever * s[contact.joints])
        y = start / s
        for _ in range(2):
            res = minimize(lambda y_: 0.5 * norm * float((CTs @ y_ - F) @ (CTs @ y_ - F)), y,
                           jac=lambda y_: norm * (CTs.T @ (CTs @ y_ - F)), method="SLSQP",
                           bounds=list(zip(lower / s, upper / s)), constraints=[_contact_constraint(scaled, len(y))],
                           options={"ftol": 1e-16, "maxiter": 1000})
            if not np.all(np.isfinite(res.x)):
                break
            cand = _feasible(res.x * s, lower, upper, contact)
            if cost(cand) < cost(best):
                best = cand
            y = best / s
    return best, wrench - C.T @ best


def _bvls_certified(CT, r, tau, lower, upper) -> bool:
    """KKT of min ||CT tau - F||^2 / 2 on the box: g = CT^T r is >= 0 at lower bounds, <= 0 at upper ones,
    0 on the free joints (to 1e-9 relative to the gradient's scale)."""
    g = CT.T @ r
    scale = 1e-9 * (1.0 + float(np.abs(CT).max()) * (1.0 + float(np.abs(r).max())))
    width = 1e-12 * (1.0 + upper - lower)
    at_lo, at_up = tau <= lower + width, tau >= upper - width
    free = ~(at_lo | at_up)
    return bool(np.all(np.abs(g[free]) <= scale) and np.all(g[at_lo & ~at_up] >= -scale)
                and np.all(g[at_up & ~at_lo] <= scale))


def reachable_scale(C: np.ndarray, wrench: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray, contact: Contact | None = None) -> tuple[float, np.ndarray]:
    """The largest alpha in [0, 1] such that some in-limit tau meets alpha F (PX4's direction-preserving
    saturation), by an LP (HiGHS): maximise alpha s.t. C^T tau = alpha F, l <= tau <= u. Returns (alpha, tau);
    alpha = 1 when F itself is reachable. With friction circles (contact): the same with the circles (or
    polygons), by SLSQP from the box's LP answer shrunk into the circles (certified feasible: alpha is
    taken as the scale the returned tau actually meets)."""
    if contact is not None:
        return _reachable_scale_contact(C, wrench, lower, upper, contact)
    m = C.shape[0]
    cost = np.zeros(m + 1)
    cost[-1] = -1.0
    A_eq = np.hstack([C.T, -np.asarray(wrench, dtype=float)[:, None]])
    bounds = [(lo, up) for lo, up in zip(lower, upper)] + [(0.0, 1.0)]
    res = linprog(cost, A_eq=A_eq, b_eq=np.zeros(3), bounds=bounds, method="highs")
    if res.status != 0 or res.x is None:  # only when l <= 0 <= u fails: then alpha = 0 is not feasible either
        tau, _ = closest_wrench(C, np.zeros(3), lower, upper)
        return 0.0, tau
    return float(np.clip(res.x[-1], 0.0, 1.0)), np.minimum(np.maximum(res.x[:m], lower), upper)


def _reachable_scale_contact(C, wrench, lower, upper, contact):
    m = C.shape[0]
    F = np.asarray(wrench, dtype=float)
    alpha_box, tau_box = reachable_scale(C, F, lower, upper)
    g = gauge(tau_box, contact).max()
    if g <= 1.0:
        return alpha_box, tau_box
    # shrinking the box's answer uniformly by 1/g keeps C^T tau parallel to F: a feasible start
    x0 = np.append(tau_box / g, alpha_box / g)
    circles = _contact_constraint(contact, m + 1)
    res = minimize(lambda x: -x[-1], x0, jac=lambda x: np.append(np.zeros(m), -1.0), method="SLSQP",
                   bounds=list(zip(lower, upper)) + [(0.0, 1.0)],
                   constraints=[circles, {"type": "eq", "fun": lambda x: C.T @ x[:m] - x[-1] * F,
                                          "jac": lambda x: np.hstack([C.T, -F[:, None]])}],
                   options={"ftol": 1e-15, "maxiter": 500})
    best_alpha, best = alpha_box / g, tau_box / g
    if np.all(np.isfinite(res.x)) and res.x[-1] > best_alpha:
        cand = _feasible(res.x[:m], lower, upper, contact)
        # the scale cand meets, and how far off the direction it is
        FF = float(F @ F)
        a = float(F @ (C.T @ cand)) / FF if FF > 0 else 0.0
        off = float(np.abs(C.T @ cand - a * F).max())
        if a > best_alpha and off <= 1e-9 * (1.0 + float(np.abs(F).max())):
            best_alpha, best = min(a, 1.0), cand
    return best_alpha, best


def polish(C: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
           rounds: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Clip tau into [l, u] and remove the wrench error with minimum-norm corrections on the free joints.
    A correction that does not reduce the residual is not kept, so polishing never makes it worse.

    Returns (tau, r) with r = F - C^T tau at the returned tau."""
    tau, r, _ = polish_with_residual(C, wrench, lower, upper, tau, rounds=rounds)
    return tau, r


def polish_with_residual(C: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                         tau: np.ndarray, wrench_magnitude: float | None = None,
                         rounds: int = 3, residual: tuple | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """polish, also returning max |r| (the result's wrench residual); wrench_magnitude: max |F| if known;
    residual: (r, max |r|) at tau when the caller has them and tau is already within [lower, upper]."""
    if residual is None:
        tau = np.minimum(np.maximum(np.asarray(tau, dtype=float), lower), upper)  # np.clip, at half its cost
        r = wrench - C.T @ tau
        rmax = np.abs(r).max()
    else:
        r, rmax = residual
    if wrench_magnitude is None:
        wrench_magnitude = float(np.abs(wrench).max()) if wrench.size else 0.0
    tol = POLISHED * (1.0 + wrench_magnitude)
    for _ in range(rounds):
        if rmax <= tol:
            break
        free = (tau > lower) & (tau < upper)
        if free.sum() < 3:
            break
        step, *_ = lstsq(C[free].T, r)
        trial = tau.copy()
        trial[free] += step
        trial = np.minimum(np.maximum(trial, lower), upper)
        r_trial = wrench - C.T @ trial
        rmax_trial = np.abs(r_trial).max()
        if not rmax_trial < rmax:
            break
        tau, r, rmax = trial, r_trial, rmax_trial
    return tau, r, float(rmax)


def kkt_residual(criterion: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
                 active_tol: float = 1e-9, gradient: np.ndarray | None = None) -> float:
    """Optimality measure: max_j dist(-(C lam)_j, I_j) for the least-squares multiplier lam.

    I_j is the subdifferential interval of h_j at tau_j, extended to +inf at an active upper bound and to
    -inf at an active lower bound (the normal cone of the box). For an interior point of a smooth criterion
    this is the infinity norm of the projected gradient; zero means tau satisfies the KKT conditions.
    `gradient` may pass the criterion's gradient at tau when the caller has it already.

    lam is the minimum-norm least-squares solution of C[rows] lam = -mid(I)[rows] (the rows of the free joints
    whose interval is a point when there are at least 3 of them, else of all free joints). With three columns
    (box traction) and at most KKT_SMALL_ROWS joints, a well-conditioned fit is solved from the 3 x 3 normal
    equations in Python floats (_kkt_small: a few microseconds, against ~15 for numpy's lstsq call alone);
    everything else, rank-deficient or ill-conditioned fits included, goes through numpy's lstsq
    (_kkt_residual_lstsq), which defines the measure.
    """
    lo, hi = criterion.subgradient_interval(tau, gradient=gradient)
    m, p = C.shape
    if p == 3 and m <= KKT_SMALL_ROWS:
        value = _kkt_small(lo.tolist(), None if hi is lo else hi.tolist(), C.tolist(), lower.tolist(),
                           upper.tolist(), tau.tolist(), active_tol)
        if value is not None:
            return value
    return _kkt_lstsq(lo, hi, C, lower, upper, tau, active_tol)


KKT_SMALL_ROWS = 64  # _kkt_small's loops in Python floats beat numpy's calls up to about this many joints (measured)
KKT_SMALL_COND = 100.0  # ... for fits with ||A||_F ||A^+||_F (>= cond_2(A)) up to this: the normal equations'
# error, eps cond^2 relative to the gradient, is then below 3e-12 (measured on the fuzz corpus: 4e-12), far below
# the default stopping tolerance (1e-8 relative to it); a worse-conditioned or rank-deficient fit (fewer than 3
# free joints, coincident wheels, ...) goes to lstsq: its minimum-norm multiplier (singular values cut at eps)


def _kkt_residual_lstsq(criterion: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                        tau: np.ndarray, active_tol: float = 1e-9, gradient: np.ndarray | None = None) -> float:
    """kkt_residual with every fit through numpy's lstsq (the reference the fast path is tested against)."""
    lo, hi = criterion.subgradient_interval(tau, gradient=gradient)
    return _kkt_lstsq(lo, hi, C, lower, upper, tau, active_tol)


def _kkt_lstsq(lo: np.ndarray, hi: np.ndarray, C: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               tau: np.ndarray, active_tol: float) -> float:
    """kkt_residual from the subgradient interval [lo, hi], the multiplier fitted by numpy's lstsq."""
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        return float("inf")
    scale = active_tol * (1.0 + np.abs(upper - lower))
    at_up = tau >= upper - scale
    at_lo = tau <= lower + scale
    free = ~(at_up | at_lo)
    determined = free & (lo == hi)
    rows = determined if determined.sum() >= 3 else free
    if not rows.any():
        return 0.0
    target = 0.5 * (lo + hi)
    lam = np.linalg.lstsq(C[rows], -target[rows], rcond=None)[0]  # numpy's: a third of scipy's call overhead
    g = -(C @ lam)
    # dist(g_j, I_j) = max(lo_j - g_j, g_j - hi_j, 0), the interval open below at a lower bound and above at
    # an upper bound (those sides contribute nothing); NaN propagates
    below, above = lo - g, g - hi
    below[at_lo] = 0.0
    above[at_up] = 0.0
    return float(np.maximum(np.maximum(below.max(), above.max()), 0.0))


def _kkt_small(lo: list, hi: list | None, C: list, lower: list, upper: list, tau: list,
               active_tol: float) -> float | None:
    """_kkt_lstsq for three columns in Python floats, the fit by Cholesky of the 3 x 3 normal equations; None
    when that fit is rank-deficient or worse conditioned than KKT_SMALL_COND, or anything is not finite (the
    caller then takes the lstsq route). `hi` None: the interval is a point (hi is lo)."""
    if hi is None:
        hi = lo
    total = sum(lo) if hi is lo else sum(lo) + sum(hi)
    if not isfinite(total):  # a non-finite end (or an overflow: lstsq's route decides)
        return None
    m = len(tau)
    at_lo = [False] * m
    at_up = [False] * m
    free = []
    determined = []
    for j in range(m):
        t, lj, uj = tau[j], lower[j], upper[j]
        s = active_tol * (1.0 + abs(uj - lj))
        if t >= uj - s:
            at_up[j] = True
            if t <= lj + s:
                at_lo[j] = True
        elif t <= lj + s:
            at_lo[j] = True
        else:
            free.append(j)
            if lo[j] == hi[j]:
                determined.append(j)
    rows = determined if len(determined) >= 3 else free
    if not rows:
        return 0.0
    if len(rows) < 3:
        return None  # fewer rows than columns: rank-deficient, lstsq's minimum-norm multiplier
    # normal equations N lam = b of C[rows] lam = -mid[rows]
    lam = three_column_least_squares(C, rows, [-0.5 * (lo[j] + hi[j]) for j in rows], KKT_SMALL_COND)
    if lam is None:
        return None
    l0, l1, l2 = lam
    if not isfinite(l0 + l1 + l2):
        return None
    # dist(g_j, I_j) for g = -C lam, open below at a lower bound and above at an upper bound (as _kkt_lstsq)
    worst = 0.0
    for j in range(m):
        c0, c1, c2 = C[j]
        g = -(c0 * l0 + c1 * l1 + c2 * l2)
        if not at_lo[j] and lo[j] - g > worst:
            worst = lo[j] - g
        if not at_up[j] and g - hi[j] > worst:
            worst = g - hi[j]
    return worst if isfinite(worst) else None
