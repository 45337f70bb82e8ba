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
cond(C) ~ 1e12 the multiplier reaches 1e9 and one ulp of the wrench is worth 1e-7 of H). A bound below 0 is
reported as 0.

Any lam gives a valid bound; the least-squares fit of grad H on the joints off their limits gives a tight one
at an optimum. Where that bound is above the tolerance, a second is tried (exact_fit): lam fitted with each row
weighted by 1/sqrt(h_j''), and each joint's term computed exactly (exact_terms), without the curvature floor.
No active set is guessed and no threshold decides which joint sits on a limit. A joint within
the kink band of the exact energy (|tau_j| <= 1e-7, Criterion.subgradient_interval) takes the
subdifferential at the kink plus its Lipschitz slack times |tau_j|. The non-convex `paper` criterion gets no
global bound: its certificate is stationarity, max_j |d_j| <= CERTIFICATE_RTOL (1 + ||grad H||_inf).

The tolerance, stated once (docs/solvers.md): a result is certified optimal when the bound is at most
CERTIFICATE_RTOL |H(tau)| + CERTIFICATE_ATOL.
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import inline_kernel, kernel, kernel_arrays
from .criteria import Criterion
from .feasibility import NO_ROWS, normal_equations_fit, with_row
from .separable import joint_curvature_floor, joint_subgradient, separable_form

CERTIFICATE_RTOL = 1e-6
CERTIFICATE_ATOL = 1e-9
LIMIT_BAND = 1e-9  # a torque within LIMIT_BAND (1 + u - l) of a limit is on it: its joint's row is not fitted
EPS = float(np.finfo(float).eps)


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
    return _bound(crit, C, lower, upper, tau, residual, exact_fit)


def _bound(crit: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
           residual: np.ndarray, exact_fit: bool = False) -> float:
    """gap_bound: the compiled fit of separable_gap first (the convex criteria on three columns), numpy's
    route where it cannot decide (and with exact_fit)."""
    if crit.convex and not exact_fit and C.shape[1] == 3:
        q, c, lin, zw, delta = separable_form(crit)
        a = kernel_arrays(C, lower, upper, tau, residual, q, c, lin)
        fast = separable_gap(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], zw, delta, SMALL_COND)
        if fast >= 0.0:
            return fast
    lo, hi = crit.subgradient_interval(tau)
    return _gap_numpy(crit, C, lower, upper, tau, residual, exact_fit, lo, hi)


def _gap_numpy(crit: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
               residual: np.ndarray, exact_fit: bool, lo: np.ndarray, hi: np.ndarray) -> float:
    """gap_bound through numpy (any size; lstsq's minimum-norm multiplier with exact_fit)."""
    mid = 0.5 * (lo + hi)
    if not np.isfinite(mid).all():
        return float("inf")
    band = LIMIT_BAND * (1.0 + upper - lower)
    off = (tau > lower + band) & (tau < upper - band)
    rows = off & (lo == hi)  # joints off their limits and off a kink, where grad H = C lam is to hold
    if int(rows.sum()) < C.shape[1]:
        rows = off if off.any() else np.ones(tau.shape, dtype=bool)  # any multiplier is valid: fit what there is
    if exact_fit:  # rows weighted by 1/sqrt(h_j''): lam minimising sum_j d_j^2 / h_j'', the terms' second order
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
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
    it is ~1e7 times more, and the floor's bound was 3.1 on an answer within 5e-8 of the optimum): the minimiser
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
    """(whether tau is certified optimal, the bound, at least 0): the compiled fit first, then the weighted fit
    with exact terms where that one is above the tolerance. objective: H(tau) if known (else computed)."""
    bound = _bound(crit, C, lower, upper, tau, residual)
    if objective is None:
        objective = float(crit.values(tau).sum())
    tol = _tolerance(crit, tau, objective)
    if bound > tol:
        bound = min(bound, gap_bound(crit, C, lower, upper, tau, residual, exact_fit=True))
    # below 0 where the answer uses the wrench tolerance to go below H*: the reported gap is then 0
    return bound <= tol, max(bound, 0.0)


def _tolerance(crit: Criterion, tau: np.ndarray, objective: float) -> float:
    if crit.convex:
        return certificate_tolerance(objective)
    return CERTIFICATE_RTOL * (1.0 + float(np.abs(crit.gradient(tau)).max()))


@kernel
def off_limits(t: float, lower: float, upper: float) -> bool:
    """A torque away from both its limits by more than LIMIT_BAND (1 + u - l): its joint's row enters the fit."""
    band = LIMIT_BAND * (1.0 + upper - lower)
    return lower + band < t < upper - band


SMALL_COND = 1e4  # separable_gap's normal equations with ||A||_F ||A^+||_F up to this (else numpy's route decides)


@inline_kernel
def separable_gap(C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray, residual: np.ndarray,
                  q: np.ndarray, c: np.ndarray, lin: np.ndarray, zw: float, delta: float, max_cond: float) -> float:
    """gap_bound of a convex criterion in its separable form (allocator/separable.py) on three columns, the
    multiplier fitted on the joints off their limits (and off a kink) by the 3 x 3 normal equations
    (feasibility.normal_equations_fit; no array is allocated). -1 where this fit cannot decide: fewer than three
    joints off their limits, a singular fit or one worse conditioned than max_cond, a torque on a barrier's
    limit, a value not finite. A bound below 0 (the answer below H* by using the wrench tolerance) is returned as 0."""
    m = tau.shape[0]
    n_rows = n_off = 0  # the joints off their limits, and those of them off a kink
    for j in range(m):
        t, lj, uj = tau[j], lower[j], upper[j]
        if zw > 0.0 and not lj < t < uj:
            return -1.0
        if off_limits(t, lj, uj):
            n_off += 1
            glo, ghi = joint_subgradient(t, q[j], c[j], lin[j], lj, uj, zw, delta)
            if glo == ghi:
                n_rows += 1
    if n_rows < 3 and n_off < 3:
        return -1.0
    smooth = n_rows >= 3  # the fit's rows: the joints off their limits and off a kink, or all off their limits
    sums = NO_ROWS  # its normal equations, rows in joint order
    for j in range(m):
        if not off_limits(tau[j], lower[j], upper[j]):
            continue
        glo, ghi = joint_subgradient(tau[j], q[j], c[j], lin[j], lower[j], upper[j], zw, delta)
        if not smooth or glo == ghi:
            sums = with_row(sums, C[j, 0], C[j, 1], C[j, 2], 0.5 * (glo + ghi))
    ok, l0, l1, l2 = normal_equations_fit(sums, max_cond)
    if not ok:
        return -1.0
    lam = (l0, l1, l2)
    total = -(lam[0] * residual[0] + lam[1] * residual[1] + lam[2] * residual[2])
    q0 = q1 = q2 = 0.0  # |C|^T |tau|, for the rounding of the residual
    for j in range(m):
        t = tau[j]
        q0 += abs(C[j, 0] * t)
        q1 += abs(C[j, 1] * t)
        q2 += abs(C[j, 2] * t)
        g = C[j, 0] * lam[0] + C[j, 1] * lam[1] + C[j, 2] * lam[2]
        glo, ghi = joint_subgradient(t, q[j], c[j], lin[j], lower[j], upper[j], zw, delta)
        a, b = glo - g, ghi - g
        d = a if a > 0.0 else (b if b < 0.0 else 0.0)  # the subgradient nearest to 0
        if d != 0.0:
            room = t - lower[j] if d > 0.0 else upper[j] - t
            mu = joint_curvature_floor(q[j], lower[j], upper[j], zw)
            linear = abs(d) * room
            total += min(d * d / (2.0 * mu), linear) if mu > 0.0 else linear
        if glo != ghi:  # the kink band: the subdifferential at 0, so the slack of |tau_j| off it
            total += (max(abs(glo), abs(ghi)) + abs(g)) * abs(t)
    total += m * EPS * (abs(lam[0]) * (2.0 * q0 + abs(residual[0])) + abs(lam[1]) * (2.0 * q1 + abs(residual[1]))
                        + abs(lam[2]) * (2.0 * q2 + abs(residual[2])))
    if not math.isfinite(total):
        return -1.0
    return max(total, 0.0)  # below 0: the answer uses the wrench tolerance to go below H*
