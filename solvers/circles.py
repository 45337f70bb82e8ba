"""Friction circles on the null-space backends (`gpm`, `newton`): an interior path, then the active circles
solved as equalities (exact, labelled "circle" like the cones). docs/gpm.md ("Friction circles").

The problem is the box problem of solvers.nullspace with one smooth convex constraint per contact wheel k,

    c_k(tau) = 1 - (tau_a / (r R))^2 - (tau_b / (b R))^2 >= 0,    R = mu N_k,

(the friction circle ||(tau_a / r, tau_b / b)|| <= mu N, squared and divided by R^2: dimensionless). Every
torque is still tau = tau_p + Z y (Eq. 31), so the wrench is met exactly at every iterate; the box is still
handled as in descend() (active set for energy / min_norm, the criterion's own barrier for the zone criteria).

1. **Box first.** descend() on the box alone (what the backend did before circles). The circles' set lies in
   the box, so when that optimum is inside every circle it is the circle problem's optimum too: returned as
   is (most steps of a trajectory, at the cost of one gauge evaluation).
2. **A strictly interior start**: the warm start (projected onto C^T tau = F) if it is strictly inside the
   box and every circle; else the minimum-norm tau_p, or the max-margin point of an LP with each circle
   replaced by its inscribed 32-gon, moved along the segment towards the warm start or the box optimum as far
   as stays inside the circles (FRACTION_TO_BOUNDARY of the way). No such point: "infeasible", and the
   interface's saturation step takes over (its closest wrench is computed independently, SLSQP on the SOCP;
   a reachable target is handed back as a warm start, which is then an interior start).
3. **The interior (log-barrier) path**: minimise B_t = H - t sum_k log c_k for t = t0, t0/10, ... down to
   T_FINAL (1 + |H|) / K, each stage from the previous one's point (the paper's own device for the torque
   limits, Eq. 37, is a barrier added to the criterion; here its weight is driven to zero, so the optimum is
   the criterion's, not a zone's). The direction is the backend's: newton's Newton step on the face with the
   barrier's 2 x 2 curvature blocks per wheel (the Hessian is no longer diagonal), gpm's projected gradient
   (plain, or scaled in the metric of the block-diagonal curvature, refreshed when it goes stale). The line
   search is descend()'s: exact along d, never leaving the open circles, snapping onto box limits.
4. **The active circles as equalities.** A primal barrier cannot be driven to t -> 0 in floating point: c_k
   near 1e-12 loses its digits to cancellation. From the end of the path (c_k ~ 1e-8 on the active circles)
   the circles with the smallest slack are made equalities and the KKT system of
   min H s.t. C^T tau = F, c_k = 0 (k active), fixed box joints, is solved by Newton's method on the
   Lagrangian (quadratic convergence, a few steps): the answer lies on its circles to rounding, with
   multipliers lambda_k >= 0, the other circles inside and the box's multipliers of the right sign. If
   any of that fails the path's own point is kept (feasible; at most t K from the optimal value).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from scipy.optimize import linprog

from allocator.feasibility import wrench_tolerance
from allocator.problem import AllocationProblem, Solution
from allocator.traction import Contact, gauge, polygon_normals
from solvers.deadlines import loop_deadline
from solvers.nullspace import (
    FRACTION_TO_BOUNDARY,
    NullSpace,
    bracketed_newton,
    inside,
    joint_to_release,
    max_step,
    onto_bounds,
    reduced_newton_solve,
    resolve_start,
    snap_blocked,
    start_point,
)

T_START = 1e-2  # first barrier weight, relative to (1 + |H|) / K
T_FINAL = 1e-7  # last barrier weight, relative to (1 + |H|) / K (then step 4)
T_REDUCTION = 0.05
ACTIVE_SLACK = 1e-3  # a circle with c_k below this at the end of the path starts in the active set
LP_SIDES = (32, 256)  # the inscribed polygons of the phase-one LP (the finer one only if the first finds nothing)
KKT_ITERATIONS = 30
KKT_ROUNDS = 8
STAGE_ITERATIONS = 100  # a stage not centred after this many iterations (plain gpm) moves on: the path is a means
# to find the active circles; the answer's optimality is certified by step 4's KKT conditions


class Circles:
    """c_k(tau) = 1 - sum_c a_kc tau_{J_kc}^2 per contact wheel (a = (inv_lever / R)^2), with the derivatives
    the path needs. Flat over the (wheel, joint) pairs; a joint index -1 (a fixed joint) is left out. Each
    joint belongs to one wheel, so the joint indices are distinct."""

    __slots__ = ("jj", "kk", "aa", "m", "K")

    def __init__(self, contact: Contact, m: int) -> None:
        J = np.asarray(contact.joints, dtype=int)
        a = (np.asarray(contact.inv_lever, dtype=float) / np.asarray(contact.bound, dtype=float)[:, None]) ** 2
        valid = J >= 0
        self.jj, self.aa = J[valid], a[valid]
        self.kk = np.nonzero(valid)[0]
        self.m, self.K = m, len(J)

    def subset(self, wheels: np.ndarray) -> Circles:
        """The circles of the given wheel indices (renumbered 0..len-1)."""
        out = Circles.__new__(Circles)
        sel = np.isin(self.kk, wheels)
        renumber = np.full(self.K, -1)
        renumber[wheels] = np.arange(len(wheels))
        out.jj, out.aa, out.kk = self.jj[sel], self.aa[sel], renumber[self.kk[sel]]
        out.m, out.K = self.m, len(wheels)
        return out

    def slack(self, tau: np.ndarray) -> np.ndarray:
        t = tau[self.jj]
        return 1.0 - np.bincount(self.kk, self.aa * t * t, minlength=self.K)

    def gradients(self, tau: np.ndarray) -> np.ndarray:
        """(m, K): column k is grad c_k = -2 a_k tau on wheel k's joints."""
        G = np.zeros((self.m, self.K))
        G[self.jj, self.kk] = -2.0 * self.aa * tau[self.jj]
        return G

    def add_diagonal(self, out: np.ndarray, weights: np.ndarray) -> None:
        """out += sum_k weights_k * 2 diag(a_k) (the curvature of -c_k, on the matrix out)."""
        out[self.jj, self.jj] += 2.0 * weights[self.kk] * self.aa

    def max_step(self, tau: np.ndarray, d: np.ndarray) -> float:
        """The largest k >= 0 with c(tau + k d) >= 0 for every circle (tau inside)."""
        t, dd = tau[self.jj], d[self.jj]
        A = np.bincount(self.kk, self.aa * dd * dd, minlength=self.K)
        B = 2.0 * np.bincount(self.kk, self.aa * t * dd, minlength=self.K)
        s = np.maximum(1.0 - np.bincount(self.kk, self.aa * t * t, minlength=self.K), 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.where(A > 0, 2.0 * s / (B + np.sqrt(B * B + 4.0 * A * s)), np.inf)
        k = np.where(np.isnan(k), 0.0, k)
        return float(k.min()) if k.size else np.inf


class BarrierModel:
    """B_t(tau) = H(tau) - t sum_k log c_k(tau): value, gradient, full Hessian, and the 1-D derivatives along
    a direction (what the line search needs)."""

    def __init__(self, problem: AllocationProblem, circles: Circles, t: float) -> None:
        self.crit, self.circles, self.t = problem.criterion, circles, t

    def evaluate(self, tau: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """(B, grad B, H'' diagonal of the criterion, c) at tau; B = inf outside the open circles."""
        p, g, h = self.crit.terms(tau)
        s = self.circles.slack(tau)
        if np.any(s <= 0):
            return np.inf, g, h, s
        ci = self.circles
        gb = g.copy()
        gb[ci.jj] += self.t * 2.0 * ci.aa * tau[ci.jj] / s[ci.kk]
        return float(p.sum()) - self.t * float(np.log(s).sum()), gb, h, s

    def hessian(self, tau: np.ndarray, h: np.ndarray, s: np.ndarray) -> np.ndarray:
        """diag(H'') + t sum_k (2 diag(a_k) / c_k + v_k v_k^T), v_k = 2 a_k tau / c_k on wheel k."""
        ci = self.circles
        Hm = np.diag(h)
        ci.add_diagonal(Hm, self.t / s)
        v = np.zeros((ci.m, ci.K))
        v[ci.jj, ci.kk] = 2.0 * ci.aa * tau[ci.jj] / s[ci.kk]
        return Hm + self.t * (v @ v.T)

    def along(self, tau: np.ndarray, d: np.ndarray) -> tuple[float, float, float]:
        """(phi, phi', phi'') of phi(k) = B(tau + k d) at k = 0."""
        val, g, h, s = self.evaluate(tau)
        if not np.isfinite(val):
            return np.inf, np.nan, np.nan
        ci = self.circles
        t, dd = tau[ci.jj], d[ci.jj]
        u = np.bincount(ci.kk, 2.0 * ci.aa * t * dd, minlength=ci.K) / s  # v_k . d
        curv = float(h @ (d * d)) + self.t * float((np.bincount(ci.kk, 2.0 * ci.aa * dd * dd, minlength=ci.K) / s
                                                    + u * u).sum())
        return val, float(g @ d), curv


def backtrack(model: BarrierModel, tau: np.ndarray, d: np.ndarray, kcap: float, phi0: float,
              slope0: float) -> tuple[float, bool]:
    """newton's line search on the path: Armijo backtracking from the full step (capped), never leaving the
    open circles (B = inf outside). Returns (k, k is the cap); k = 0: no decrease found."""
    k = min(1.0, kcap)
    slack = 8 * np.finfo(float).eps * (1.0 + abs(phi0))
    for _ in range(60):
        val = model.evaluate(tau + k * d)[0]
        if np.isfinite(val) and val <= phi0 + 1e-4 * k * slope0 + slack:
            return k, k >= kcap
        k *= 0.5
    return 0.0, False


def line_search(model: BarrierModel, tau: np.ndarray, d: np.ndarray, kcap: float, k0: float,
                phi0: float, slope0: float) -> tuple[float, bool]:
    """descend()'s exact line search on B_t (nullspace.bracketed_newton on phi(k) = B_t(tau + k d)).
    Returns (k, k is the cap); k = 0: no decrease found."""

    def phi_at(k: float) -> tuple[float, float, float, bool]:
        return (*model.along(tau + k * d, d), True)

    k, found, hit, _ = bracketed_newton(phi_at, kcap, k0, phi0, slope0)
    return (k, hit) if found else (0.0, False)


# --- directions on the path ----------------------------------------------------------------------------
Direction = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def newton_direction(Z: np.ndarray, g: np.ndarray, Hm: np.ndarray) -> np.ndarray:
    """-Z (Z^T H Z)^-1 Z^T g with the full Hessian of B_t (eigenvalues reflected and floored if indefinite)."""
    return -(Z @ reduced_newton_solve(Z.T @ Hm @ Z, Z.T @ g))


def steepest_direction(Z: np.ndarray, g: np.ndarray, Hm: np.ndarray) -> np.ndarray:
    """The paper's Eq. 39 on B_t: minus the unit projected gradient."""
    r = Z @ (Z.T @ g)
    return -r / np.linalg.norm(r)


class ScaledDirection:
    """gpm's scaled projected gradient on the path: d = -Z (Z^T M Z)^-1 Z^T grad B_t in a fixed metric M, the
    curvature of B_t (the criterion's diagonal plus each wheel's 2 x 2 barrier block) taken at some iterate and
    kept while the criterion's diagonal stays within a factor 2 of it and every circle's slack within a factor
    2 of its value then (the barrier block scales as 1 / c_k^2); re-taken otherwise. The box case's rule
    (solvers.gpm.ScaledDirection) with the circles' blocks added; between refreshes, gradients only."""

    def __init__(self, circles: Circles) -> None:
        self.circles = circles
        self.metric: np.ndarray | None = None
        self.h_ref: np.ndarray | None = None
        self.s_ref: np.ndarray | None = None
        self.refreshes = 0
        self._key: np.ndarray | None = None
        self._L: np.ndarray | None = None

    def refresh_needed(self, h: np.ndarray, s: np.ndarray) -> bool:
        if self.metric is None or self.h_ref is None or self.s_ref is None:
            return True
        with np.errstate(divide="ignore", invalid="ignore"):
            qh = np.abs(h) / np.abs(self.h_ref)
            qs = s / self.s_ref
        q = np.concatenate([qh[np.isfinite(qh)], qs])
        return bool(q.size and (q.max() > 2.0 or q.min() < 0.5))

    def __call__(self, Z: np.ndarray, g: np.ndarray, Hm: np.ndarray, h: np.ndarray, s: np.ndarray) -> np.ndarray:
        if self.refresh_needed(h, s):
            if self.metric is not None:
                self.refreshes += 1
            w, V = np.linalg.eigh(0.5 * (Hm + Hm.T))  # |H| (eigenvalues reflected, floored): positive definite
            w = np.maximum(np.abs(w), 1e-8 * max(float(np.max(np.abs(w))), 1e-300))
            self.metric, self.h_ref, self.s_ref, self._key = (V * w) @ V.T, h.copy(), s.copy(), None
        assert self.metric is not None
        if self._key is not Z:
            self._key = Z
            try:
                self._L = np.linalg.cholesky(Z.T @ self.metric @ Z)
            except np.linalg.LinAlgError:
                self._L = None
        if self._L is None:
            return steepest_direction(Z, g, Hm)
        y = np.linalg.solve(self._L.T, np.linalg.solve(self._L, Z.T @ g))
        return -(Z @ y)


# --- phase one: a start strictly inside the box and the circles ----------------------------------------------
def interior_start(problem: AllocationProblem, ns: NullSpace, circles: Circles, contact: Contact,
                   target: np.ndarray | None, start: str) -> tuple[np.ndarray | None, str]:
    """(tau, how): a point on C^T tau = F strictly inside the circles (and the box: strictly for barrier
    criteria), as near the warm start or the box optimum `target` as FRACTION_TO_BOUNDARY allows."""
    lo, up = problem.lower, problem.upper
    strict = bool(problem.criterion.barrier)
    warm = None
    if start == "warm_start" or (start == "auto" and problem.warm_start is not None):
        warm = ns.project(np.asarray(problem.warm_start, dtype=float))
        if inside(warm, lo, up, strict) and circles.slack(warm).min() > 0:
            return warm, "given"
    elif start in ("all_ones", "pseudo_inverse"):
        s0 = start_point(problem, ns, start)
        if inside(s0, lo, up, strict) and circles.slack(s0).min() > 0:
            return s0, "given"
    aim = warm if warm is not None and inside(warm, lo, up, strict) else target
    anchor, how = ns.particular, "moved"
    if not (inside(anchor, lo, up, True) and circles.slack(anchor).min() > 0):
        for sides in LP_SIDES:
            anchor, how = polygon_lp(problem, contact, sides), "lp"
            if anchor is not None:
                break
        if anchor is None:
            # a wrench within 1 - cos(pi / 256) of the circles' reach: the warm start itself if it is strictly
            # inside and meets the wrench to the interface's tolerance (the saturation step hands back such a
            # certified point); the path then keeps its C^T tau, and the interface's polish the rest
            if problem.warm_start is not None:
                w = np.asarray(problem.warm_start, dtype=float)
                miss = float(np.abs(problem.C.T @ w - problem.wrench).max())
                if inside(w, lo, up, strict) and circles.slack(w).min() > 0 and \
                        miss <= wrench_tolerance(problem.C, problem.wrench, lo, up):
                    return w, f"given (off the wrench by {miss:.2g})"
            return None, "infeasible"
        anchor = ns.project(anchor)
        if not (inside(anchor, lo, up, True) and circles.slack(anchor).min() > 0):
            return None, "infeasible"
    if aim is None:
        return anchor, how
    d = aim - anchor
    k = min(max_step(anchor, d, lo, up)[0], circles.max_step(anchor, d))
    return anchor + min(1.0, FRACTION_TO_BOUNDARY * k) * d, how


def polygon_lp(problem: AllocationProblem, contact: Contact, sides: int) -> np.ndarray | None:
    """The max-margin point of C^T tau = F, the box and each circle's inscribed `sides`-gon (margins relative
    to each joint's range and each circle's radius), or None when the margin is not positive."""
    m, lo, up = problem.m, problem.lower, problem.upper
    normals, apothem = polygon_normals(sides)
    width = np.maximum(up - lo, 1e-300)
    rows, rhs = [], []
    eye = np.eye(m)
    rows.append(np.hstack([-eye / width[:, None], np.ones((m, 1))]))  # (tau - l) / w >= s
    rhs.append(-lo / width)
    rows.append(np.hstack([eye / width[:, None], np.ones((m, 1))]))  # (u - tau) / w >= s
    rhs.append(up / width)
    for k, (ja, jb) in enumerate(contact.joints):
        R = contact.bound[k]
        block = np.zeros((sides, m + 1))
        for jc, c in ((ja, 0), (jb, 1)):
            if jc >= 0:
                block[:, jc] = normals[:, c] * contact.inv_lever[k, c] / R
        block[:, -1] = 1.0  # n . f / R + s <= cos(pi / p)
        rows.append(block)
        rhs.append(np.full(sides, apothem))
    cost = np.zeros(m + 1)
    cost[-1] = -1.0
    res = linprog(cost, A_ub=np.vstack(rows), b_ub=np.concatenate(rhs), A_eq=np.hstack([problem.C.T, np.zeros((3, 1))]),
                  b_eq=problem.wrench, bounds=[(None, None)] * m + [(None, 0.5)], method="highs")
    if res.status != 0 or res.x is None or not res.x[-1] > 1e-9:
        return None
    return np.asarray(res.x[:m])


# --- the active circles as equalities (step 4) ----------------------------------------------------------
def solve_active(problem: AllocationProblem, ns: NullSpace, circles: Circles, tau: np.ndarray,
                 fixed: np.ndarray, t: float) -> tuple[np.ndarray | None, dict]:
    """Newton's method on the KKT system of min H s.t. C^T tau = F, c_k = 0 (k in the working set W), the fixed
    joints fixed, from the path's point; W starts as the circles with c_k <= ACTIVE_SLACK and is corrected
    (a circle violated is added, a negative multiplier dropped). Returns (tau, info) or (None, info) when it
    does not certify (the path's point then stands)."""
    crit, lo, up = problem.criterion, problem.lower, problem.upper
    tol = problem.options.tolerance
    s0 = circles.slack(tau)
    W = s0 <= ACTIVE_SLACK
    lam_all = t / np.maximum(s0, 1e-300)
    fixed = fixed.copy()
    Z = ns.face_basis(~fixed)
    info: dict = {"active_circles": 0}
    for _ in range(KKT_ROUNDS):
        idx = np.flatnonzero(W)
        x, lam = tau.copy(), lam_all[idx].copy()
        ok = False
        for _ in range(KKT_ITERATIONS):
            _, g, h = crit.terms(x)
            if not np.all(np.isfinite(g)):
                break
            G = circles.gradients(x)[:, idx]
            c = circles.slack(x)[idx]
            HL = np.diag(h)
            circles.subset(idx).add_diagonal(HL, lam)
            A, B = Z.T @ HL @ Z, Z.T @ G
            r1 = Z.T @ (g - G @ lam)
            n, q = A.shape[0], len(idx)
            K = np.block([[A, -B], [-B.T, np.zeros((q, q))]])
            try:
                sol = np.linalg.solve(K, -np.concatenate([r1, -c]))
            except np.linalg.LinAlgError:
                break
            x = x + Z @ sol[:n]
            lam = lam + sol[n:]
            if np.abs(sol[:n]).max(initial=0.0) <= 1e-15 * (1.0 + np.abs(x).max()) and \
                    np.abs(circles.slack(x)[idx]).max(initial=0.0) <= 1e-14:
                ok = True
                break
        if not ok:
            _, g, _ = crit.terms(x)
            G = circles.gradients(x)[:, idx]
            ok = bool(np.all(np.isfinite(g)) and np.abs(Z.T @ (g - G @ lam)).max(initial=0.0) <= tol
                      and np.abs(circles.slack(x)[idx]).max(initial=0.0) <= 1e-13)
        if not ok:
            return None, dict(info, kkt="no convergence")
        s = circles.slack(x)
        if q and lam.min() < -tol:
            W[idx[int(lam.argmin())]] = False
            continue
        out = ~W & (s < 0)
        if out.any():
            W[int(np.argmin(np.where(out, s, np.inf)))] = True
            continue
        free = ~fixed
        strict = bool(crit.barrier)
        if not inside(x[free], lo[free], up[free], strict):
            return None, dict(info, kkt="left the box")  # the path's point stands
        # the box multipliers of the fixed joints (sign), with the active circles' normals beside C
        _, g, _ = crit.terms(x)
        G = circles.gradients(x)[:, idx]
        if fixed.any():
            M = np.hstack([ns.C, -G])
            coef, *_ = np.linalg.lstsq(M[free], -g[free], rcond=None)
            res = g + M @ coef
            at_up = fixed & (x >= up)
            viol = np.where(at_up, res, np.where(fixed, -res, -np.inf))
            if viol.max() > tol:  # release that joint and solve again
                fixed[int(np.argmax(viol))] = False
                Z = ns.face_basis(~fixed)
                continue
        return x, {"active_circles": int(q), "multipliers": lam.tolist()}
    return None, dict(info, kkt="working set did not settle")


# --- the path ------------------------------------------------------------------------------------------
def solve(problem: AllocationProblem, name: str, box_solve: Callable[[AllocationProblem], Solution],
          kind: str) -> Solution:
    """The circle problem for a null-space backend (module docstring). box_solve: the backend's box solve
    (descend with its direction); kind: "newton", "gpm-none" or "gpm-diagonal" (the path's direction)."""
    contact = problem.contact
    box = box_solve(problem)
    if contact is None or len(contact.bound) == 0:
        return box
    if box.torques is not None and gauge(box.torques, contact).max() <= 1.0:
        box.info["circles"] = "box optimum inside every circle"
        return box
    if box.status == "infeasible":
        return box
    start = resolve_start(problem)
    ns = NullSpace(problem.C, problem.wrench)
    circles = Circles(contact, problem.m)
    tau, how = interior_start(problem, ns, circles, contact, box.torques, start)
    it0 = box.iterations or 0
    if tau is None:
        return Solution(None, "infeasible", it0, "no torque strictly inside the friction circles meets the wrench",
                        {"start": start, "circles": "phase one found no interior point"})
    opts, crit = problem.options, problem.criterion
    lo, up = problem.lower, problem.upper
    barrier_box = bool(crit.barrier)
    width = 1.0 + (up - lo)  # the scale of BOUND_TOL, per joint
    tau, fixed = onto_bounds(tau, lo, up, barrier_box)
    Z = ns.face_basis(~fixed)
    scale = (1.0 + abs(crit.value(tau))) / circles.K
    t, t_final = T_START * scale, T_FINAL * scale
    direction = ScaledDirection(circles) if kind == "gpm-diagonal" else None
    tol = opts.tolerance
    deadline = loop_deadline(problem)  # options.time_limit, or the default budget (solvers.deadlines)
    it, stages, status, message, stage_it, centred_all = 0, 1, "optimal", "", 0, True
    model = BarrierModel(problem, circles, t)
    while True:
        val, g, h, s = model.evaluate(tau)
        Hm = model.hessian(tau, h, s)
        r = Z @ (Z.T @ g)
        pg = float(np.abs(r).max()) if r.size else 0.0
        dn = newton_direction(Z, g, Hm) if r.size else np.zeros_like(g)
        decrement = -float(g @ dn)
        final = t <= t_final * (1.0 + 1e-12)
        # centred: the Newton decrement (the model's predicted decrease) below the barrier weight, so the
        # point is O(t) from the path; pushing the last stage to pg <= tolerance is not possible in general
        # (c_k ~ t / lambda_k loses digits), and not needed: step 4 solves the active circles exactly
        centred = decrement <= t or pg <= tol
        if not centred and stage_it >= STAGE_ITERATIONS:
            centred, centred_all = True, False
        if centred:
            j = joint_to_release(ns, g, tau, fixed, lo, up, tol) if fixed.any() else None
            if j is not None:
                fixed[j] = False
                Z = ns.face_basis(~fixed)
                if direction is not None:
                    direction._key = None
                continue
            if final:
                break
            t = max(t * T_REDUCTION, t_final)
            model = BarrierModel(problem, circles, t)
            stages, stage_it = stages + 1, 0
            continue
        if it >= opts.max_iterations:
            status, message = "max_iterations", f"projected gradient {pg:.3g} > tolerance {tol:g} (barrier {t:.3g})"
            break
        if time.perf_counter() > deadline:
            status, message = "max_iterations", f"time limit reached (projected gradient {pg:.3g})"
            break
        if kind == "newton":
            d, k0 = dn, 1.0
        elif direction is not None:
            d, k0 = direction(Z, g, Hm, h, s), np.nan
        else:
            d, k0 = steepest_direction(Z, g, Hm), np.nan
        slope = float(g @ d)
        if not slope < 0:
            d, k0 = -r / np.linalg.norm(r), np.nan
            slope = float(g @ d)
        if not np.isfinite(k0):
            curv = model.along(tau, d)[2]
            k0 = -slope / curv if curv > 0 else np.nan
        kbox, jblock = max_step(tau, d, lo, up)
        kcirc = FRACTION_TO_BOUNDARY * circles.max_step(tau, d)
        kb = FRACTION_TO_BOUNDARY * kbox if barrier_box else kbox
        kcap = min(kb, kcirc)
        if kind == "newton":
            k, hit = backtrack(model, tau, d, kcap, val, slope)
        else:
            k, hit = line_search(model, tau, d, kcap, k0, val, slope)
        it += 1
        if k <= 0.0:
            if final:
                status, message = "max_iterations", f"line search stalled (projected gradient {pg:.3g})"
                break
            t = max(t * T_REDUCTION, t_final)  # centred as far as rounding allows: go on along the path
            model = BarrierModel(problem, circles, t)
            stages, stage_it = stages + 1, 0
            continue
        stage_it += 1
        tau = tau + k * d
        if hit and not barrier_box and kbox <= kcirc:
            tau, fixed = snap_blocked(tau, lo, up, width, jblock, d, fixed)
            Z = ns.face_basis(~fixed)
    info: dict = {"start": start, "start_found": how, "circles": "interior path", "barrier_stages": stages,
                  "barrier_final": t, "projected_gradient": pg, "box_iterations": it0,
                  "active": int(fixed.sum())}
    if direction is not None:
        info["metric_refreshes"] = direction.refreshes
    exact, kkt_info = solve_active(problem, ns, circles, tau, fixed, t)
    info.update(kkt_info)
    if exact is not None:
        tau, status, message = exact, "optimal", ""
        info["circles"] = "interior path, then the active circles as equalities (KKT)"
    elif status == "optimal" and (pg > tol or not centred_all):  # the path's point: feasible, ~t K from optimal
        status = "max_iterations"
        message = (f"the active circles did not certify ({kkt_info.get('kkt')}); interior point at barrier "
                   f"{t:.3g}, projected gradient {pg:.3g} > tolerance {tol:g}")
    return Solution(tau, status, it0 + it, message, info)
