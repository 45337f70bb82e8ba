"""Sequential QP for the barrier criteria on QP-only solvers (feasible_zone, energy_zone).

Each iteration keeps the energy part exact (its lifted QP of solvers.qp) and replaces the barrier
w sum_j 1/g_j by its second-order model at tau_k (the criterion's gradient and hessian_diagonal), solves that
QP with C^T tau = F and the box, and moves along d = tau_qp - tau_k with a backtracking line search on the
true criterion that never leaves the open box (a barrier-safe step: H = +inf outside it). This is a proximal
Newton method: for a smooth energy (or none) it is Newton's method in the null space of C^T and converges
quadratically; for delta = 0 the nonsmooth energy stays exact inside each QP.

Each subproblem is solved in the step dx = x - x_k (so the barrier's curvature times tau_k, ~1e8 near the
limits, never enters q), and if the solver finds nothing, once more with the torques scaled to unit
curvature (scaled_subproblem). docs/solvers.md has the measurements behind both.

Stops at the same KKT tolerance the interface reports (feasibility.kkt_residual <= options.tolerance, scaled
by the gradient's size) or when the step stalls.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from allocator.feasibility import kkt_residual, optimality_tolerance, strictly_feasible_point
from allocator.problem import AllocationProblem, Solution

from .deadlines import loop_deadline, remaining
from .qp import Layout, layout_for, zone_weight

MAX_SQP_ITERATIONS = 60


def strict_start(problem: AllocationProblem) -> tuple[np.ndarray | None, float]:
    """A tau with C^T tau = F strictly inside the limits, or (None, margin) when none exists.

    Tries the warm start (moved onto C^T tau = F) and the minimum-norm solution first (no LP), then the
    max-margin LP.
    """
    C, F, lo, up = problem.C, problem.wrench, problem.lower, problem.upper
    width = up - lo
    cands = []
    if problem.warm_start is not None:
        cands.append(np.asarray(problem.warm_start, dtype=float))
    cands.append(0.5 * (lo + up))
    for t in cands:
        t0 = t + np.linalg.lstsq(C.T, F - C.T @ t, rcond=None)[0]  # the nearest point of C^T tau = F (any rank)
        if np.abs(C.T @ t0 - F).max() > 1e-9 * (1.0 + float(np.abs(F).max())):
            break  # F is outside the range of C^T (rank-deficient statics): no start meets it; the LP says so
        if np.all(t0 - lo > 1e-3 * width) and np.all(up - t0 > 1e-3 * width):
            return t0, float(np.min(np.minimum(t0 - lo, up - t0)))
    tau, margin = strictly_feasible_point(C, F, lo, up)
    if tau is None or margin <= 1e-9 * (1.0 + float(np.max(width))):
        return None, margin
    return tau, margin


def _line_search(crit, tau, d, value, lo, up):
    """Backtracking from alpha = 1, never leaving the open box; monotone decrease of the criterion."""
    alpha = 1.0
    for _ in range(60):
        trial = tau + alpha * d
        if np.all(trial > lo) and np.all(trial < up):
            v = crit.value(trial)
            if v <= value + 1e-12 * max(1.0, abs(value)):
                return True, alpha, trial, v
        alpha *= 0.5
    return False, 0.0, tau, value


def newton_step(C: np.ndarray, g: np.ndarray, h: np.ndarray) -> np.ndarray:
    """argmin_d g'd + 1/2 d' diag(h) d subject to C^T d = 0 (h > 0); zero where the model is not finite
    (a joint so close to a limit that its barrier curvature overflows)."""
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        hi = 1.0 / h
    if not (np.all(np.isfinite(hi)) and np.all(np.isfinite(g))):
        return np.zeros_like(g)
    lam = np.linalg.lstsq(C.T @ (hi[:, None] * C), C.T @ (hi * g), rcond=None)[0]  # any rank of C
    return -hi * (g - C @ lam)


def scaled_subproblem(lay: Layout, Px: np.ndarray, q: np.ndarray, Ax: np.ndarray, l: np.ndarray, u: np.ndarray,
                      x0: np.ndarray | None) -> tuple:
    """The subproblem in y with tau = s y, s_j = 1 / sqrt(max(P_jj, 1)), so the barrier's curvature (up to
    ~1e9 next to the limits) becomes O(1). tau's box rows are divided by s_j (they stay one-variable bounds
    with coefficient 1); C^T's columns and the |.| lifting rows carry s. Returns the data and x's scale."""
    m = lay.m
    sx = np.ones(lay.nx)
    sx[:m] = 1.0 / np.sqrt(np.maximum(Px[:m], 1.0))
    r = np.ones(len(l))
    box = lay.kinds == "box"
    r[box] = 1.0 / sx[lay.box_var[box]]
    return (Px * sx * sx, q * sx, Ax * sx[lay.A_cols] * r[lay.A_rows], l * r, u * r, x0 / sx), sx


def _solve_subproblem(qp_solve, lay, Px, q, Ax, l, u, x0, order, deadline=None):
    """qp_solve on the subproblem as it is and, if the solver finds nothing, in the scaled variable
    (scaled_subproblem), in the given order (a list of booleans, scaled or not). Neither form suits every
    solver near the limits: the active-set solvers (daqp, quadprog, highs) fail on the unscaled one where
    ADMM (osqp, scs) fails on the scaled one. The form that worked goes first in later iterations."""
    msgs, total = [], 0
    for k, scaled in enumerate(order):
        if scaled:
            data, sx = scaled_subproblem(lay, Px, q, Ax, l, u, x0)
        else:
            data, sx = (Px, q, Ax, l, u, x0), None
        left = remaining(deadline)
        if left == 0.0:
            msgs.append("time limit reached")
            break
        y, msg, inner = qp_solve(lay, *data, time_limit=left)
        total += inner or 0
        if y is not None:
            if k:
                order.reverse()
            return (y if sx is None else sx * y), msg + (" (scaled)" if scaled else ""), total
        msgs.append(("scaled: " if scaled else "") + msg)
    return None, "; ".join(msgs), total


def solve_sqp(problem: AllocationProblem, qp_solve, backend: str, scaled_first: bool = False) -> Solution:
    """SQP driver. qp_solve(layout, Px, q, Ax, l, u, x0, time_limit=seconds or None) -> (x or None, status
    message, iterations). scaled_first: try the scaled subproblem before the natural one (for solvers that
    prefer it). At options.time_limit the loop stops with its current iterate (strictly inside the limits,
    on C^T tau = F) as "max_iterations", "time limit reached": the result says converged = False."""
    crit = problem.criterion
    deadline = loop_deadline(problem)  # options.time_limit, or the default budget (solvers.deadlines)
    lay: Layout = layout_for(problem, conic=False)
    tau, margin = strict_start(problem)
    if tau is None:
        return Solution(None, "infeasible", message=f"no torque strictly inside the limits meets the wrench "
                        f"(max margin {margin:.3g})")
    zone = replace(crit, name="feasible_zone")
    w = zone_weight(crit)
    tol = problem.options.tolerance
    value = crit.value(tau)
    x_prev = None
    total_inner = 0
    fallbacks = 0
    decreases = []
    lo, up = problem.lower, problem.upper
    m = problem.m
    # the energy part of the QP does not change between iterations: fill it once
    P0, q0, Ax, l0, u0 = lay.fill(problem)
    A = lay.A_matrix(Ax)
    order = [True, False] if scaled_first else [False, True]
    for it in range(1, MAX_SQP_ITERATIONS + 1):
        h1 = w * zone.gradient(tau)
        h2 = w * zone.hessian_diagonal(tau)
        # the subproblem in the step dx = x - x_k, x_k = (tau_k, 0): written around tau_k the barrier model
        # h1 (tau - tau_k) + h2/2 (tau - tau_k)^2 would put h2 tau_k (~1e8 near the limits) into q, and the
        # QP solvers' relative tolerances would then lose the gradient (~1e3) that decides the step
        xk = np.zeros(lay.nx)
        xk[:m] = tau
        Px = P0.copy()
        Px[:m] += h2
        q = q0 + P0 * xk
        q[:m] += h1
        shift = A @ xk
        x0 = (x_prev if x_prev is not None else xk) - xk
        dx, msg, inner = _solve_subproblem(qp_solve, lay, Px, q, Ax, l0 - shift, u0 - shift, x0, order, deadline)
        x = None if dx is None else xk + dx
        total_inner += inner or 0
        if x is None and remaining(deadline) == 0.0:
            return Solution(tau, "max_iterations", it - 1, message=f"{backend}: time limit reached after {it - 1} "
                            "SQP iterations", info={"qp_iterations": total_inner})
        if x is None:
            if not crit.smooth:
                return Solution(None, "failed", it, message=f"{backend}: SQP subproblem failed: {msg}")
            # the QP solver gave up (seen near the limits, where the barrier's curvature is huge): take the
            # equality-constrained Newton step of the smooth criterion instead; the line search keeps it inside
            d = newton_step(problem.C, crit.gradient(tau), crit.hessian_diagonal(tau))
            fallbacks += 1
        else:
            x_prev = x
            d = dx[:m].copy()
        # remove the subproblem's wrench error so every trial point meets C^T tau = F exactly
        d -= problem.C @ np.linalg.lstsq(problem.C, d, rcond=None)[0]  # project onto C^T d = 0 (any rank)
        accepted, alpha, trial, v = _line_search(crit, tau, d, value, lo, up)
        tiny = float(np.max(np.abs(alpha * d))) <= 1e-9 * (1.0 + float(np.max(np.abs(tau))))
        if crit.smooth and (not accepted or alpha < 1e-2 or tiny or it > 8):
            # an inaccurate subproblem solution (QP solvers near the limits, where the barrier's curvature
            # is huge, return a point that barely moves, does not descend, or descends too slowly: more than
            # 8 iterations): try the equality-constrained Newton step of the smooth criterion as well
            dn = newton_step(problem.C, crit.gradient(tau), crit.hessian_diagonal(tau))
            ok_n, alpha_n, trial_n, v_n = _line_search(crit, tau, dn, value, lo, up)
            if ok_n and (not accepted or v_n < v):
                accepted, alpha, trial, v, d = ok_n, alpha_n, trial_n, v_n, dn
                fallbacks += 1
        step = float(np.max(np.abs(alpha * d))) if accepted else 0.0
        decrease = value - v if accepted else 0.0
        decreases.append(decrease)
        if accepted:
            tau, value = trial, v
        kkt = kkt_residual(crit, problem.C, lo, up, tau)
        stop = optimality_tolerance(tol, crit.gradient(tau)) if crit.smooth else tol
        tsize = 1.0 + float(np.max(np.abs(tau)))
        # converged, or stalled at floating-point resolution (near the limits the barrier's gradient is so
        # large that the KKT residual cannot drop below ~eps |grad|): a step below 1e-9 that no longer
        # decreases H by more than 1e-14 |H|
        stalled = step <= 1e-9 * tsize and decrease <= 1e-14 * max(1.0, abs(value))
        if kkt <= stop or step <= 1e-13 * tsize or stalled:
            return Solution(tau, "optimal", it, info={"qp_iterations": total_inner, "kkt": kkt,
                                                      "newton_fallbacks": fallbacks})
    recent = sum(decreases[-5:])
    if recent > 1e-10 * max(1.0, abs(value)):
        # still descending at the cap: an honest failure rather than a torque that only looks optimal (the
        # KKT residual is no judge here: near the limits and at the kinks of the exact energy it stays large)
        return Solution(None, "failed", MAX_SQP_ITERATIONS, message=f"{backend}: SQP did not converge in "
                        f"{MAX_SQP_ITERATIONS} iterations (H still decreasing by {recent:.2e} over 5 steps)")
    return Solution(tau, "max_iterations", MAX_SQP_ITERATIONS, message=f"{backend}: SQP iteration cap",
                    info={"qp_iterations": total_inner, "kkt": kkt})
