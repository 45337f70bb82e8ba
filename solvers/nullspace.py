"""What the null-space backends (`gpm`, `newton`) share: the null-space basis, the starting points, the
line search that stays inside the box, and the descent loop itself (Eqs. 31-40 of the paper).

Every torque is written tau = tau_p + Z y with tau_p = (C^T)^+ F (Eq. 31's particular solution) and Z an
orthonormal basis of the null space of C^T, both from ONE SVD of C per call (no pinv): the projector of
Eq. 31 is I - (C^T)^+ C^T = Z Z^T, never formed.

The loop (descend()) is the same for both backends; they differ only in the search direction:
- gpm: the unit projected steepest-descent direction -(Z Z^T grad H)/||.|| (Eq. 39);
- newton: -Z (Z^T diag(H'') Z)^-1 Z^T grad H (the criteria are separable, so the Hessian is diagonal).

Bounds. Barrier criteria (feasible_zone, energy_zone, paper) are +inf on the boundary: every iterate stays
STRICTLY inside (the step is capped at FRACTION_TO_BOUNDARY of the distance to the first limit along the
direction). The non-barrier criteria (energy, min_norm) can have their optimum ON a limit: for them the loop
is an active-set method. A joint that the line search drives onto a limit is fixed there (snapped exactly)
and leaves the free set; the next directions live in the null space of C_free^T. When the projected
gradient on the current face vanishes, the multipliers of the fixed joints are checked and the joint whose
multiplier has the wrong sign by more than the tolerance is released. Iterates never leave [l, u].

Stopping rule (options.tolerance relative to the gradient: feasibility.optimality_tolerance, tol =
options.tolerance * (1 + ||grad H(tau)||_inf)): stop when ||Z_f Z_f^T grad H(tau)||_inf <= tol (the projected
gradient on the free face) and no fixed joint has a multiplier of the wrong sign by more than tol. For an
interior point the left-hand side is exactly the optimality measure that allocate() reports
(feasibility.kkt_residual).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from allocator.criteria import Criterion
from allocator.errors import AllocationInputError
from allocator.feasibility import optimality_tolerance, strictly_feasible_point
from allocator.problem import STARTS, AllocationProblem, Solution
from allocator.schemes import scheme2
from solvers.deadlines import loop_deadline

FRACTION_TO_BOUNDARY = 0.99  # barrier criteria: step at most this fraction of the way to the first limit
LINE_SEARCH_ETA = 1e-3  # "exact" line search: stop when |phi'(k)| <= ETA |phi'(0)|
LINE_SEARCH_MAX_EVALS = 30
BOUND_TOL = 1e-12  # a joint within BOUND_TOL (1 + u - l) of a limit is on it
# stalled at floating-point resolution: STALL_ITERATIONS steps in a row each moving tau by at most STALL_STEP
# (1 + |tau|), a few ulps. An iterate pinned 2e-15 from a limit (a saturated barrier case: the reached wrench is
# met only in a sliver of the open box, barrier gradient ~1e28) moved 4e-16 per step, each still lowering H by
# 1e-5 of itself (the barrier is that steep), for 20,000 steps: 33-72 s. The paper's plain gpm legitimately
# crawls by steps of 1e-9 and still converges.
STALL_STEP, STALL_ITERATIONS = 1e-14, 3


class NullSpace:
    """tau_p = (C^T)^+ F and an orthonormal basis Z of null(C^T), from one SVD of C (m x 3)."""

    __slots__ = ("C", "wrench", "basis", "particular", "rank", "consistent")

    def __init__(self, C: np.ndarray, wrench: np.ndarray) -> None:
        U, s, Vt = np.linalg.svd(C)  # full U: its last m - rank columns span null(C^T)
        tol = s[0] * max(C.shape) * np.finfo(float).eps if s.size else 0.0
        r = int(np.sum(s > tol))
        self.C, self.wrench, self.rank = C, wrench, r
        self.basis = U[:, r:]
        self.particular = U[:, :r] @ ((Vt[:r] @ wrench) / s[:r])
        resid = np.max(np.abs(C.T @ self.particular - wrench)) if wrench.size else 0.0
        self.consistent = bool(resid <= 1e-9 * (1.0 + np.max(np.abs(wrench))))

    def project(self, tau: np.ndarray) -> np.ndarray:
        """The point of {C^T tau = F} nearest tau: tau_p + Z Z^T tau (Eq. 40 applied to the whole torque)."""
        Z = self.basis
        return self.particular + Z @ (Z.T @ tau)

    def face_basis(self, free: np.ndarray) -> np.ndarray:
        """Orthonormal basis (m x k, zero on fixed joints) of {d : C^T d = 0, d_j = 0 for fixed j}."""
        if free.all():
            return self.basis
        m = self.C.shape[0]
        Cf = self.C[free]
        if Cf.shape[0] == 0:
            return np.zeros((m, 0))
        U, s, _ = np.linalg.svd(Cf)
        tol = (s[0] if s.size else 0.0) * max(Cf.shape) * np.finfo(float).eps
        r = int(np.sum(s > tol))
        Z = np.zeros((m, Cf.shape[0] - r))
        Z[free] = U[:, r:]
        return Z


# --- starting points -------------------------------------------------------------------------------------
def resolve_start(problem: AllocationProblem) -> str:
    """The starting-point rule in effect: options.start, with "auto" = warm start if given, else Scheme 2."""
    start = problem.options.start
    if start not in STARTS:
        raise AllocationInputError("options.start", f"unknown start {start!r}; starts: {list(STARTS)}")
    if start == "auto":
        return "warm_start" if problem.warm_start is not None else "pseudo_inverse"
    if start == "warm_start" and problem.warm_start is None:
        raise AllocationInputError("warm_start", "options.start='warm_start' needs a warm_start torque vector")
    return start


def start_point(problem: AllocationProblem, ns: NullSpace, start: str) -> np.ndarray:
    """The start on the affine set C^T tau = F (not yet checked against the limits).

    all_ones: the vector of ones projected (Table 3's arbitrary choice); pseudo_inverse: Scheme 2 (Eq. 29,
    B = problem.scaling) projected; warm_start: the previous torque projected onto the new affine set.
    """
    if start == "all_ones":
        return ns.project(np.ones(problem.m))
    if start == "pseudo_inverse":
        if problem.scaling is None:
            return ns.particular.copy()  # Scheme 2 with B = I is Scheme 1 = (C^T)^+ F
        return ns.project(scheme2(problem.C, problem.wrench, np.asarray(problem.scaling, dtype=float)))
    return ns.project(np.asarray(problem.warm_start, dtype=float))


def max_step(tau: np.ndarray, d: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[float, int]:
    """Largest k >= 0 with lower <= tau + k d <= upper, and the index of the joint that blocks it."""
    num = np.where(d > 0, upper - tau, lower - tau)
    k = np.divide(num, d, out=np.full(d.shape, np.inf), where=d != 0)
    j = int(k.argmin())
    return max(float(k[j]), 0.0), j


def inside(tau, lower, upper, strict: bool) -> bool:
    if strict:
        return bool(np.all(tau > lower) and np.all(tau < upper))
    return bool(np.all(tau >= lower) and np.all(tau <= upper))


def feasible_start(problem: AllocationProblem, ns: NullSpace, tau: np.ndarray,
                   strict: bool) -> tuple[np.ndarray | None, str]:
    """A start inside the limits (strictly, for barrier criteria) on the affine set, or None if none exists.

    When tau is outside, the cheap anchor is the minimum-norm solution tau_p; if that is outside too, the
    max-margin point of the LP (feasibility.strictly_feasible_point). The start is then the point of the
    segment anchor -> tau nearest tau that stays strictly inside (so as much of the start as possible is
    kept). Returns (tau, how) with how in {"given", "moved", "lp"}.
    """
    lo, up = problem.lower, problem.upper
    if inside(tau, lo, up, strict):
        return tau, "given"
    anchor, how = ns.particular, "moved"
    if not inside(anchor, lo, up, strict=True):
        t_lp, margin = strictly_feasible_point(problem.C, problem.wrench, lo, up)
        if t_lp is None or margin <= 1e-9 * (1.0 + float(np.min(up - lo))):
            return None, "infeasible"
        anchor, how = ns.project(t_lp), "lp"
        if not inside(anchor, lo, up, strict=True):
            return None, "infeasible"
    k, _ = max_step(anchor, tau - anchor, lo, up)
    return anchor + min(1.0, FRACTION_TO_BOUNDARY * k) * (tau - anchor), how


# --- line search -------------------------------------------------------------------------------------------
def bracketed_newton(phi_at: Callable[[float], tuple[float, float, float, Any]], kcap: float, k0: float,
                     phi0: float, slope0: float) -> tuple[float, Any, bool, float]:
    """Minimise phi(k) over 0 < k <= kcap by safeguarded 1-D Newton on phi' inside a bracket, started at k0
    (an "exact" line search: it stops when |phi'(k)| <= LINE_SEARCH_ETA |phi'(0)|). phi_at(k) gives (phi,
    phi', phi'', payload); phi = inf (beyond a barrier) shrinks the bracket.

    Returns (k, payload at k, hit, a): hit says k is the cap; payload is None when no point with phi <= phi0
    (up to rounding) was found, and a is then the largest k where phi' < 0 was seen (0 if none)."""
    a, b, b_known = 0.0, kcap, False  # phi'(a) < 0; phi'(b) > 0 once b_known
    k = kcap if not (np.isfinite(k0) and 0.0 < k0 < kcap) else k0
    best = None
    target = LINE_SEARCH_ETA * abs(slope0)
    slack = 8 * np.finfo(float).eps * (1.0 + abs(phi0))  # decreases below rounding of phi are not visible
    for _ in range(LINE_SEARCH_MAX_EVALS):
        phi, dphi, d2phi, payload = phi_at(k)
        if not np.isfinite(phi) or not np.isfinite(dphi):  # only possible at the cap of a barrier
            b, b_known = k, True
            k = 0.5 * (a + b)
            continue
        if phi <= phi0 + slack and (best is None or phi < best[0]):
            best = (phi, k, payload)
        if abs(dphi) <= target and phi <= phi0 + slack:
            return k, payload, k >= kcap, a
        if dphi < 0:
            a = k
            if k >= kcap:  # minimum at (or beyond) the cap
                return k, payload, True, a
        else:
            b, b_known = k, True
        kn = k - dphi / d2phi if d2phi > 0 else np.nan
        if not (np.isfinite(kn) and a < kn < b):
            kn = 0.5 * (a + b) if b_known else kcap
        if b - a <= 1e-15 * max(1.0, kcap):
            break
        k = kn
    if best is None:
        return 0.0, None, False, a
    return best[1], best[2], best[1] >= kcap, a


def line_search(criterion: Criterion, tau: np.ndarray, d: np.ndarray, kmax: float, barrier: bool, k0: float,
                phi0: float, slope0: float) -> tuple[float, tuple, bool]:
    """Minimise phi(k) = H(tau + k d) over 0 < k <= kcap (kcap = FRACTION_TO_BOUNDARY kmax for barrier
    criteria, kmax otherwise): bracketed_newton, started at k0; for the nonconvex `paper` criterion, where it
    may find no decrease, halving from the smallest step tried.

    Returns (k, terms at tau + k d, hit) where hit says k is the cap (the iterate reached the limit for a
    non-barrier criterion). Never evaluates outside the box. k = 0 means no decrease was found.
    """
    kcap = FRACTION_TO_BOUNDARY * kmax if barrier else kmax
    dd = d * d

    def phi_at(k: float) -> tuple[float, float, float, tuple]:
        terms = criterion.terms(tau + k * d)
        return float(terms[0].sum()), float(terms[1] @ d), float(terms[2] @ dd), terms

    k, terms, hit, a = bracketed_newton(phi_at, kcap, k0, phi0, slope0)
    if terms is not None:
        return k, terms, hit
    # nonconvex criterion (paper): no decrease at the points tried; backtrack from the smallest
    k = a if a > 0 else kcap
    for _ in range(60):
        k *= 0.5
        terms = criterion.terms(tau + k * d)
        if float(np.sum(terms[0])) < phi0:
            return k, terms, False
    return 0.0, criterion.terms(tau), False


def onto_bounds(tau: np.ndarray, lower: np.ndarray, upper: np.ndarray, barrier: bool) -> tuple[np.ndarray, np.ndarray]:
    """A start's joints within BOUND_TOL of a limit put on it, and which joints are fixed there (none for a
    barrier criterion, whose iterates stay strictly inside)."""
    if barrier:
        return tau, np.zeros(tau.shape, dtype=bool)
    width = 1.0 + (upper - lower)
    at_lo, at_up = tau <= lower + BOUND_TOL * width, tau >= upper - BOUND_TOL * width
    return np.where(at_lo, lower, np.where(at_up, upper, tau)), at_lo | at_up


def snap_blocked(tau: np.ndarray, lower: np.ndarray, upper: np.ndarray, width: np.ndarray, blocking: int,
                 d: np.ndarray, fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """After a step that reached a limit: tau clipped, the blocking joint (moving along d) and every free joint
    within BOUND_TOL * width of a limit put on it; returns (tau, the fixed joints with them added)."""
    tau = np.clip(tau, lower, upper)
    near_lo, near_up = tau <= lower + BOUND_TOL * width, tau >= upper - BOUND_TOL * width
    near_lo[blocking] |= d[blocking] < 0
    near_up[blocking] |= d[blocking] > 0
    new_fixed = (near_lo | near_up) & ~fixed
    tau = np.where(near_lo & new_fixed, lower, np.where(near_up & new_fixed, upper, tau))
    return tau, fixed | new_fixed


def reduced_newton_solve(A: np.ndarray, gr: np.ndarray) -> np.ndarray:
    """y = A^-1 gr for a reduced Hessian A = Z^T H Z; where A is not positive definite (the nonconvex
    `paper` criterion, or rounding) its eigenvalues are reflected and floored (|lambda|, at least 1e-8 max
    |lambda|), so that -Z y stays a descent direction."""
    try:
        np.linalg.cholesky(A)  # positive definite (else the reflected eigenvalues below)
        return np.linalg.solve(A, gr)  # one LU solve: numpy has no triangular solve, two would cost twice
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(0.5 * (A + A.T))
        w = np.maximum(np.abs(w), 1e-8 * max(float(np.max(np.abs(w))), 1e-300))
        return V @ ((V.T @ gr) / w)


def stalled(step: np.ndarray, tau: np.ndarray) -> bool:
    """A step that no longer moves tau beyond floating-point resolution (STALL_STEP)."""
    return float(np.abs(step).max()) <= STALL_STEP * (1.0 + float(np.abs(tau).max()))


# --- the descent loop ------------------------------------------------------------------------------------
def joint_to_release(ns: NullSpace, g: np.ndarray, tau: np.ndarray, fixed: np.ndarray, lower: np.ndarray,
                     upper: np.ndarray, tol: float) -> int | None:
    """Index of the fixed joint to release (multiplier of the wrong sign by more than tol), or None."""
    free = ~fixed
    if free.sum() == 0:
        return None
    lam, *_ = np.linalg.lstsq(ns.C[free], -g[free], rcond=None)
    res = g + ns.C @ lam  # at an upper limit res_j = -nu_u <= 0, at a lower one res_j = nu_l >= 0
    at_up = fixed & (tau >= upper)
    viol = np.where(at_up, res, np.where(fixed, -res, -np.inf))
    j = int(np.argmax(viol))
    return j if viol[j] > tol else None


def descend(problem: AllocationProblem, direction, name: str) -> Solution:
    """Minimise the criterion on {C^T tau = F, l <= tau <= u} from the selected start (module docstring).

    direction(Z, g, h, r) -> (d, k0): a descent direction in the face spanned by Z (g the gradient, h the
    Hessian diagonal, r = Z Z^T g the projected gradient) and the first step to try along it.
    """
    opts = problem.options
    crit = problem.criterion
    lo, up = problem.lower, problem.upper
    C, F = problem.C, problem.wrench
    start = resolve_start(problem)
    ns = NullSpace(C, F)
    if not ns.consistent:
        return Solution(None, "infeasible", 0, "the wrench is outside the range of C^T", {"start": start})
    barrier = bool(crit.barrier)
    tau, how = feasible_start(problem, ns, start_point(problem, ns, start), strict=barrier)
    if tau is None:
        msg = "no torque strictly inside the limits meets the wrench" if barrier else \
            "no torque within the limits meets the wrench"
        return Solution(None, "infeasible", 0, msg, {"start": start})
    width = 1.0 + (up - lo)  # the scale of BOUND_TOL, per joint
    tau, fixed = onto_bounds(tau, lo, up, barrier)
    Z = ns.face_basis(~fixed)
    deadline = loop_deadline(problem)  # options.time_limit, or the default budget (solvers.deadlines)
    terms = crit.terms(tau)
    it, releases, stalls, status, message = 0, 0, 0, "optimal", ""
    while True:
        p, g, h = terms
        tol = optimality_tolerance(opts.tolerance, g)
        r = Z @ (Z.T @ g)
        pg = float(np.abs(r).max()) if r.size else 0.0
        if pg <= tol:
            j = joint_to_release(ns, g, tau, fixed, lo, up, tol) if fixed.any() else None
            if j is None:
                break
            fixed[j] = False
            releases += 1
            Z = ns.face_basis(~fixed)
            continue
        if it >= opts.max_iterations:
            status, message = "max_iterations", f"projected gradient {pg:.3g} > tolerance {tol:.3g}"
            break
        if time.perf_counter() > deadline:
            status, message = "max_iterations", f"time limit reached (projected gradient {pg:.3g})"
            break
        d, k0 = direction(Z, g, h, r)
        slope = float(g @ d)
        if not slope < 0:  # not a descent direction (e.g. an indefinite Newton model): steepest descent
            d = -r / np.linalg.norm(r)
            slope, k0 = float(g @ d), np.nan
        kmax, jblock = max_step(tau, d, lo, up)
        k, new_terms, hit = line_search(crit, tau, d, kmax, barrier, k0, float(p.sum()), slope)
        it += 1
        if k <= 0.0:
            status, message = "max_iterations", f"line search stalled (projected gradient {pg:.3g})"
            break
        tau = tau + k * d
        no_progress = (barrier or not hit) and stalled(k * d, tau)
        stalls = stalls + 1 if no_progress else 0
        if stalls >= STALL_ITERATIONS:
            terms = new_terms
            status, message = "max_iterations", f"stalled at floating-point resolution (projected gradient {pg:.3g})"
            break
        if hit and not barrier:
            # onto the limit: snap the blocking joint (and any other that got there) and fix it
            tau, fixed = snap_blocked(tau, lo, up, width, jblock, d, fixed)
            Z = ns.face_basis(~fixed)
            terms = crit.terms(tau)
        else:
            terms = new_terms
    info = {"start": start, "start_found": how, "projected_gradient": pg, "active": int(fixed.sum()),
            "releases": releases}
    return Solution(tau, status, it, message, info)
