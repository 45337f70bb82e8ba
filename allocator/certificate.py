"""The optimality certificate of a result (issue 26): a bound on H(tau) - H* from the KKT conditions.

For a convex separable criterion H = sum_j h_j and any multiplier lam, weak duality gives (docs/spec.md section 4's
problem: C^T tau = F, l <= tau <= u)

    H* >= lam^T F + sum_j min_{l_j <= x <= u_j} (h_j(x) - (C lam)_j x),

so with d_j the subgradient of h_j(x) - (C lam)_j x at tau_j nearest to 0 and mu_j a lower bound on h_j''
(the criterion's strong convexity: 2 kappa_b for the energy, 2 w_j for min_norm, 32 w / (u - l)^4 for the
barrier), each joint's term is at most min(d_j^2 / (2 mu_j), |d_j| x (distance from tau_j to the bound d_j
points away from)), and with r = F - C^T tau

    H(tau) - H* <= sum_j that - lam^T r + |lam|^T rho,

the residual's term signed (an answer that uses the wrench tolerance to go below H* is not charged for it:
daqp's feasible_zone answer 5.7e-4 below the optimum at 0.999 of the reach was refused by a |lam^T r|)
and rho = m eps (2 |C|^T |tau| + |r|) bounding the rounding of r's evaluation in floating point (at
cond(C) ~ 1e12 the multiplier reaches 1e9 and one ulp of the wrench is worth 1e-7 of H).

Any lam gives a valid bound; the least-squares fit of grad H on the joints off their limits gives a tight one
at an optimum. No active set is guessed and no threshold decides which joint sits on a limit. A joint within
the kink band of the exact energy (|tau_j| <= 1e-7, Criterion.subgradient_interval) takes the
subdifferential at the kink plus its Lipschitz slack times |tau_j|. The non-convex `paper` criterion gets no
global bound: its certificate is stationarity, max_j |d_j| <= CERTIFICATE_RTOL (1 + ||grad H||_inf).

The tolerance, stated once (docs/solvers.md): a result is certified optimal when the bound is at most
CERTIFICATE_RTOL |H(tau)| + CERTIFICATE_ATOL.
"""

from __future__ import annotations

from math import isfinite

import numpy as np

from .criteria import Criterion
from .feasibility import normal_equations_3x3

CERTIFICATE_RTOL = 1e-6
CERTIFICATE_ATOL = 1e-9
EPS = float(np.finfo(float).eps)
KINK_BAND = 1e-7  # Criterion.subgradient_interval's default kink_tol


def certificate_tolerance(objective: float) -> float:
    """The most H(tau) may exceed the optimum for a result to be certified optimal."""
    return CERTIFICATE_RTOL * abs(objective) + CERTIFICATE_ATOL


def curvature_floor(crit: Criterion) -> np.ndarray:
    """mu_j <= h_j'' everywhere on (l_j, u_j): the criterion's strong convexity per joint (zeros where none)."""
    info = crit.info
    mu = np.zeros(crit.lower.shape)
    if info.quadratic:
        mu = mu + 2.0 * np.asarray(crit.weights)
    if info.energy:
        mu = mu + 2.0 * crit.kappa_b
    if info.barrier:
        width = crit.upper - crit.lower
        with np.errstate(divide="ignore", over="ignore"):
            mu = mu + crit.barrier_weight * 32.0 / width ** 4
    return mu


def multiplier(C: np.ndarray, target: np.ndarray, rows: np.ndarray, exact: bool = False) -> np.ndarray:
    """lam fitting C[rows] lam = target[rows]: the 3 x 3 normal equations (fast), or numpy's lstsq (exact:
    minimum norm, singular values cut at eps) when asked or when the normal equations are singular."""
    A, b = C[rows], target[rows]
    if not exact and A.shape[0] >= A.shape[1]:
        try:
            return np.linalg.solve(A.T @ A, A.T @ b)
        except np.linalg.LinAlgError:
            pass
    return np.linalg.lstsq(A, b, rcond=None)[0]


def gap_bound(crit: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
              residual: np.ndarray, exact_fit: bool = False) -> float:
    """The bound on H(tau) - H* of the module docstring (+inf where it cannot be formed: non-finite data);
    residual: F - C^T tau. For `paper`, the stationarity measure max_j |d_j| instead."""
    return _bound(crit, C, lower, upper, tau, residual, exact_fit)[0]


def _bound(crit: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
           residual: np.ndarray, exact_fit: bool = False) -> tuple[float, float | None]:
    """(gap_bound, a lower bound on H(tau) when the fast path computed one, else None)."""
    lo, hi = crit.subgradient_interval(tau)
    if crit.convex and not exact_fit and C.shape[1] == 3 and C.shape[0] <= SMALL_ROWS:
        fast = _gap_small(crit, lo.tolist(), hi.tolist(), C.tolist(), lower.tolist(), upper.tolist(), tau.tolist(),
                          residual.tolist())
        if fast is not None:
            return fast
    return _gap_numpy(crit, C, lower, upper, tau, residual, exact_fit, lo, hi), None


def _gap_numpy(crit: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
               residual: np.ndarray, exact_fit: bool, lo: np.ndarray, hi: np.ndarray) -> float:
    """gap_bound through numpy (any size; lstsq's minimum-norm multiplier with exact_fit)."""
    mid = 0.5 * (lo + hi)
    if not np.isfinite(mid).all():
        return float("inf")
    band = 1e-9 * (1.0 + upper - lower)
    off = (tau > lower + band) & (tau < upper - band)
    rows = off & (lo == hi)  # joints off their limits and off a kink, where grad H = C lam is to hold
    if int(rows.sum()) < C.shape[1]:
        rows = off if off.any() else np.ones(tau.shape, dtype=bool)  # any multiplier is valid: fit what there is
    if exact_fit:  # rows weighted by 1/sqrt(h_j''): lam minimising sum_j d_j^2 / h_j'', the terms' second order
        with np.errstate(divide="ignore", invalid="ignore"):
            curv = crit.hessian_diagonal(tau) if crit.convex else np.ones(tau.shape)
            w = np.where(np.isfinite(curv) & (curv > 0), 1.0 / np.sqrt(np.where(curv > 0, curv, 1.0)), 1.0)
        lam = multiplier(C * w[:, None], mid * w, rows, True)
    else:
        lam = multiplier(C, mid, rows, exact_fit)
    g = C @ lam
    d = np.clip(0.0, lo - g, hi - g)  # the subgradient of h_j - g_j x at tau_j nearest to 0
    if not crit.convex:
        moving = np.where(d > 0, tau > lower + band, tau < upper - band)  # a limit holds d pointing outwards
        return float(np.abs(d[moving]).max()) if moving.any() else 0.0
    room = np.where(d > 0, tau - lower, upper - tau)  # how far tau_j may move against d_j within the box
    mu = curvature_floor(crit)
    with np.errstate(divide="ignore", invalid="ignore"):
        quad = np.where(mu > 0, d * d / (2.0 * np.where(mu > 0, mu, 1.0)), np.inf)
    terms = np.minimum(quad, np.abs(d) * room)
    if exact_fit:
        terms = np.minimum(terms, exact_terms(crit, lower, upper, tau, g, d))
    rho = tau.size * EPS * (2.0 * (np.abs(C).T @ np.abs(tau)) + np.abs(residual))
    total = float(terms.sum()) - float(lam @ residual) + float(np.abs(lam) @ rho)
    if lo is not hi:  # the exact energy's kink band: the subdifferential at 0, so the slack of |tau_j| off it
        kink = lo != hi
        if kink.any():
            total += float(((np.maximum(np.abs(lo), np.abs(hi)) + np.abs(g)) * np.abs(tau))[kink].sum())
    return total


BISECTIONS = 60  # halvings of each joint's box that locate the minimiser of h_j(x) - g_j x (to 1e-18 of it)


def exact_terms(crit: Criterion, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray, g: np.ndarray,
                d: np.ndarray) -> np.ndarray:
    """Each joint's term phi_j(tau_j) - min_{l_j <= x <= u_j} phi_j(x), phi_j = h_j - g_j x, bounded from above
    without a curvature floor (the barrier's 32 w / (u - l)^4 is the curvature at the box's centre; near a limit
    it is ~1e8 times more, and the floor's bound 3.1 on an answer within 5e-8 of the optimum): the minimiser
    bracketed in [a, b] by bisection on the subdifferential, min phi_j >= phi_j(a) - |d_a| (b - a) (convexity),
    plus the rounding of the difference. +inf where it cannot be formed (the default term stands there)."""
    a, b = lower.astype(float).copy(), upper.astype(float).copy()
    todo = d != 0.0
    for _ in range(BISECTIONS):
        x = 0.5 * (a + b)
        lo, hi = crit.subgradient_interval(x, kink_tol=0.0)
        right, left = lo - g > 0.0, hi - g < 0.0
        b = np.where(todo & right, x, b)
        a = np.where(todo & left, x, a)
        hit = todo & ~right & ~left  # 0 in the subdifferential at x: x is the minimiser
        a, b = np.where(hit, x, a), np.where(hit, x, b)
    with np.errstate(invalid="ignore", over="ignore"):
        lo, hi = crit.subgradient_interval(a, kink_tol=0.0)
        d_a = np.clip(0.0, lo - g, hi - g)
        h_tau, h_a = crit.values(tau), crit.values(a)
        phi_tau, phi_a = h_tau - g * tau, h_a - g * a
        slack = 4.0 * EPS * (np.abs(h_tau) + np.abs(h_a) + np.abs(g) * (np.abs(tau) + np.abs(a)))
        out = phi_tau - (phi_a - np.abs(d_a) * (b - a)) + slack
    return np.where(todo & np.isfinite(out), np.maximum(out, 0.0), np.where(todo, np.inf, 0.0))


def certified(crit: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
              residual: np.ndarray, objective: float | None = None) -> tuple[bool, float]:
    """(whether tau is certified optimal, the bound, at least 0): the fast fit first, numpy's lstsq when it fails.
    objective: H(tau) if known; else the tolerance is taken on a lower bound of it (stricter), which the fast
    path computes on the way (the energy's sum of kappa_b tau^2 + kappa_a |tau|, min_norm's exactly)."""
    bound, h_low = _bound(crit, C, lower, upper, tau, residual)
    if objective is None:
        objective = h_low if h_low is not None else float(crit.values(tau).sum())
    tol = _tolerance(crit, tau, objective)
    if bound > tol:
        bound = min(bound, gap_bound(crit, C, lower, upper, tau, residual, exact_fit=True))
    # below 0 where the answer uses the wrench tolerance to go below H*: the reported gap is then 0
    return bound <= tol, max(bound, 0.0)


def _tolerance(crit: Criterion, tau: np.ndarray, objective: float) -> float:
    if crit.convex:
        return certificate_tolerance(objective)
    return CERTIFICATE_RTOL * (1.0 + float(np.abs(crit.gradient(tau)).max()))


SMALL_ROWS = 64  # _gap_small's loops in Python floats beat numpy's calls up to about this many joints
SMALL_COND = 1e4  # ... for normal equations with ||A||_F ||A^+||_F up to this (else numpy's route decides)


def _gap_small(crit: Criterion, lo: list, hi: list, C: list, lower: list, upper: list, tau: list,
               residual: list) -> tuple[float, float | None] | None:
    """gap_bound for three columns in Python floats (the control step's path: a numpy call costs more than
    this whole loop on a few joints): gap_kernel on the criterion's coefficients. None when the normal equations
    are singular or worse conditioned than SMALL_COND, or a value is not finite (numpy's route then).
    Returns (the bound, a lower bound on H(tau) for the non-barrier criteria, else None)."""
    info = crit.info
    kb = crit.kappa_b.tolist() if info.energy else []
    ka = crit.kappa_a.tolist() if info.energy else []
    w = np.asarray(crit.weights).tolist() if info.quadratic else []
    zw = 32.0 * crit.barrier_weight if info.barrier else 0.0
    ok, total, h_low = gap_kernel(lo, hi, C, lower, upper, tau, residual, kb, ka, w, zw, SMALL_COND)
    if not ok:
        return None
    return total, None if info.barrier else h_low


def gap_kernel(lo, hi, C, lower, upper, tau, residual, kb, ka, w, zw: float,  # noqa: ANN001 - lists or arrays
               max_cond: float) -> tuple[bool, float, float]:
    """(ok, the bound of the module docstring, a lower bound on H(tau) without the barrier) for a C of three
    columns: a pure function of numbers (sequences of floats: Python lists here, numpy arrays from compiled
    code; the subset of Python numba compiles). lo, hi: the subdifferential of each h_j at tau_j; kb, ka: the
    energy's kappa_b, kappa_a (empty: no energy term); w: min_norm's weights (empty: none); zw: 32 x the barrier's
    weight (0: no barrier). One pass gathers the normal equations of the joints off their limits (those off a
    kink apart), the 3 x 3 solve, one pass sums the terms. ok = False where the normal equations are singular
    or worse conditioned than max_cond, or the bound is not finite (numpy's lstsq then decides)."""
    m = len(tau)
    # normal equations of the rows off their limits and off a kink (s), and of every row off its limits (a)
    s00 = s01 = s02 = s11 = s12 = s22 = sb0 = sb1 = sb2 = 0.0
    a00 = a01 = a02 = a11 = a12 = a22 = ab0 = ab1 = ab2 = 0.0
    n_smooth = n_off = 0
    for j in range(m):
        t, lj, uj = tau[j], lower[j], upper[j]
        band = 1e-9 * (1.0 + uj - lj)
        if lj + band < t < uj - band:
            c0, c1, c2 = C[j][0], C[j][1], C[j][2]
            y = 0.5 * (lo[j] + hi[j])
            n_off += 1
            a00 += c0 * c0
            a01 += c0 * c1
            a02 += c0 * c2
            a11 += c1 * c1
            a12 += c1 * c2
            a22 += c2 * c2
            ab0 += c0 * y
            ab1 += c1 * y
            ab2 += c2 * y
            if lo[j] == hi[j]:
                n_smooth += 1
                s00 += c0 * c0
                s01 += c0 * c1
                s02 += c0 * c2
                s11 += c1 * c1
                s12 += c1 * c2
                s22 += c2 * c2
                sb0 += c0 * y
                sb1 += c1 * y
                sb2 += c2 * y
    if n_smooth >= 3:
        ok, l0, l1, l2 = normal_equations_3x3(s00, s01, s02, s11, s12, s22, sb0, sb1, sb2, max_cond)
    elif n_off >= 3:
        ok, l0, l1, l2 = normal_equations_3x3(a00, a01, a02, a11, a12, a22, ab0, ab1, ab2, max_cond)
    else:
        ok, l0, l1, l2 = False, 0.0, 0.0, 0.0
    if not ok:
        return False, 0.0, 0.0
    r0, r1, r2 = residual[0], residual[1], residual[2]
    total = -(l0 * r0 + l1 * r1 + l2 * r2)
    energy, quadratic = len(kb) > 0, len(w) > 0
    h_low = 0.0
    q0 = q1 = q2 = 0.0  # |C|^T |tau|, for the rounding term
    for j in range(m):
        t = tau[j]
        c0, c1, c2 = C[j][0], C[j][1], C[j][2]
        at = abs(t)
        q0 += abs(c0) * at
        q1 += abs(c1) * at
        q2 += abs(c2) * at
        mu = 0.0
        if energy:
            h_low += kb[j] * t * t + ka[j] * at
            mu += 2.0 * kb[j]
        if quadratic:
            h_low += w[j] * t * t
            mu += 2.0 * w[j]
        g = c0 * l0 + c1 * l1 + c2 * l2
        a, b = lo[j] - g, hi[j] - g
        d = a if a > 0.0 else b if b < 0.0 else 0.0  # the subgradient nearest to 0
        if d != 0.0:
            room = t - lower[j] if d > 0.0 else upper[j] - t
            if zw != 0.0:
                width = upper[j] - lower[j]
                mu += zw / (width * width * width * width)
            linear = abs(d) * room
            total += min(d * d / (2.0 * mu), linear) if mu > 0.0 else linear
        if lo[j] != hi[j]:  # the kink band: the subdifferential at 0, so the slack of |tau_j| off it
            total += (max(abs(lo[j]), abs(hi[j])) + abs(g)) * at
    me = m * EPS
    total += me * (abs(l0) * (2.0 * q0 + abs(r0)) + abs(l1) * (2.0 * q1 + abs(r1)) + abs(l2) * (2.0 * q2 + abs(r2)))
    return isfinite(total), total, h_low
