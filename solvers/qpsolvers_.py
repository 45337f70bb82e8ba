"""The `qpsolvers:<solver>` backends: any solver installed under qpsolvers, on solvers.qp's layout.

The canonical form is handed over as qpsolvers' (P, q, G, h, A, b, lb, ub): C^T tau = F as A x = b, the |.|
lifting rows as G x <= h, every one-variable range as lb <= x <= ub. Dense solvers get dense matrices. The
barrier criteria are solved by sequential QP (solvers.sqp). Solvers that need a positive definite P
(quadprog) get a 1e-7 ridge on the lifting variables whose curvature is zero (t); t sits on its lower bound
|tau - w| at the optimum, so the ridge only adds 1e-7/2 (tau - w)^2 to the criterion: a torque change of
order 1e-8 N m (measured), far below the agreement tolerance (documented in docs/solvers.md).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import qpsolvers

from allocator.problem import AllocationProblem, Solution
from solvers.deadlines import (
    FIRST_ITERATION_COST,
    ITERATION_CAP_SETTING,
    deadline_after,
    deadline_of,
    iteration_cap,
    remaining,
    time_limit_settings,
    with_default_budget,
)
from solvers.qp import accept, check_convex, classify_failure, is_barrier, layout_for, non_finite
from solvers.sqp import solve_sqp

# tight tolerances per solver (names as qpsolvers' keyword arguments)
TOLERANCES = {
    "osqp": dict(eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=200000),
    "scs": dict(eps_abs=1e-9, eps_rel=1e-9, max_iters=100000),
    "proxqp": dict(eps_abs=1e-10, eps_rel=0.0, max_iter=2000),
    "piqp": dict(eps_abs=1e-10, eps_rel=1e-10),
    "clarabel": dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10),
    "highs": dict(output_flag=False, time_limit=2.0),  # safety net: HiGHS' QP solver can stall
    "daqp": dict(),
    "quadprog": dict(),
}
NEEDS_DEFINITE = {"quadprog"}
# qpsolvers 4.13 hands DAQP its equality rows with lower bound -1e30 and sense "active, immutable"; DAQP then
# reports some feasible problems infeasible (seen on a 2-wheel robot at 0.999 of the limits; the same data
# with lower = upper = b solve). Passing C^T tau = F as two inequalities avoids it.
EQUALITIES_AS_PAIRS = {"daqp"}
# solvers whose SQP subproblems go to the scaled form first (solvers.sqp.scaled_subproblem): HiGHS
# runs into its time limit on the natural form near the torque limits (18 s for one call, measured)
SCALED_FIRST = {"highs"}
RIDGE = 1e-7
# exceptions a solver raises for its own failures (besides qpsolvers.QPError): quadprog signals an
# inconsistent or non-convex problem with ValueError
SOLVER_ERRORS: dict[str, tuple] = {"quadprog": (ValueError,)}
# second attempts when the first finds nothing: OSQP's Ruiz scaling stalls ADMM on nearly-LP problems (the
# exact energy); ProxQP declares feasible nearly-LP problems primal infeasible (its eps_primal_inf is not
# settable through qpsolvers), while its closest-feasible mode returns the optimum (checked by accept()).
# (osqp at 1e-4 is accepted only with a successful polish: then the active-set solution is exact)
RETRY = {"osqp": (dict(scaling=0), dict(eps_abs=1e-4, eps_rel=1e-4)),
         "proxqp": (dict(primal_infeasibility_solving=True),)}


def solution_scale(problem: AllocationProblem) -> float:
    """sigma in (1e-6, 1]: the size of the minimum-norm torque when it is small, else 1."""
    tau0 = np.linalg.lstsq(problem.C.T, problem.wrench, rcond=None)[0]
    return float(min(1.0, max(np.max(np.abs(tau0)), 1e-6)))


class QpsolversBackend:
    circle = "polygon"  # friction circles: the inscribed polygon (options.polygon_sides)

    def __init__(self, name: str) -> None:
        self.name = name
        self.solver = name.split(":", 1)[1]
        self.dense = self.solver in qpsolvers.dense_solvers and self.solver not in qpsolvers.sparse_solvers
        self.kwargs = TOLERANCES.get(self.solver, {})
        self._iteration_cost: dict = {}  # ITERATION_CAP_SETTING solvers: s per iteration measured, per size

    def _qp(self, sigma):
        """QP solve as the natural problem first; if the solver finds nothing and the answer is small
        (sigma < 1), once more in the scaled variable x / sigma."""
        def qp_solve(layout, Px, q, Ax, lo, up, x0, time_limit=None):
            deadline = deadline_after(time_limit)
            x, msg, it = self._qp_solve(layout, Px, q, Ax, lo, up, x0, deadline=deadline)
            for k in range(len(RETRY.get(self.solver, ()))):
                if x is not None or remaining(deadline) == 0.0:
                    break
                x, msg, it = self._qp_solve(layout, Px, q, Ax, lo, up, x0, retry=k + 1, deadline=deadline)
            if x is None and sigma < 1.0 and remaining(deadline) != 0.0:
                x, msg, it = self._qp_solve(layout, Px, q, Ax, lo, up, None if x0 is None else x0 / sigma, sigma,
                                            deadline=deadline)
                if x is not None:
                    x = sigma * x
                    msg += " (scaled retry)"
            return x, msg, it
        return qp_solve

    def _qp_solve(self, layout, Px, q, Ax, lo, up, x0, sigma=1.0, retry=0, deadline=None):
        """Solve (in the scaled variable x / sigma when sigma != 1: all rows are homogeneous in x, so the bounds
        divide by sigma and the objective (divided by sigma) becomes sigma/2 x'Px + q'x. For tiny wrenches this keeps
        the data O(1) where some solvers' absolute infeasibility tests (proxqp's, which qpsolvers does not
        let us set) would otherwise declare a feasible problem infeasible)."""
        bad = non_finite(Px, q, Ax, lo, up)
        if bad:
            return None, bad, None
        if self.solver in NEEDS_DEFINITE:
            Px = np.maximum(Px, RIDGE)
        if sigma != 1.0:
            Px, lo, up = sigma * Px, lo / sigma, up / sigma
        P, q, G, h, A, b, lb, ub = layout.qpsolvers_form(Px, q, Ax, lo, up)
        if self.dense:
            P, A = P.toarray(), A.toarray()
            G = None if G is None else G.toarray()
        else:
            P, A = P.tocsc(), A.tocsc()
            G = None if G is None else G.tocsc()
        if self.solver in EQUALITIES_AS_PAIRS:
            G = np.vstack([A, -A]) if G is None else np.vstack([G, A, -A])
            h = np.concatenate([b, -b]) if h is None else np.concatenate([h, b, -b])
            A = b = None
        prob = qpsolvers.Problem(P, q, G, h, A, b, lb, ub)
        kwargs = dict(self.kwargs, **RETRY[self.solver][retry - 1]) if retry else self.kwargs
        limit = time_limit_settings(self.solver, remaining(deadline))
        if limit:  # options.time_limit, or the solver's own safety net (HiGHS) if that is shorter
            kwargs = dict(kwargs, **{k: min(v, kwargs.get(k, v)) for k, v in limit.items()})
        cap_key = ITERATION_CAP_SETTING.get(self.solver)
        nx = len(q)
        if cap_key is not None and deadline is not None:  # no wall-clock limit: the iterations that fit
            cost = self._iteration_cost.get(nx, FIRST_ITERATION_COST * nx)
            kwargs = dict(kwargs, **{cap_key: iteration_cap(remaining(deadline), cost, int(kwargs[cap_key]))})
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = qpsolvers.solve_problem(prob, solver=self.solver, initvals=x0, **kwargs)
        except SOLVER_ERRORS.get(self.solver, ()) + (qpsolvers.QPError,) as exc:  # the solver's own failures
            return None, f"{type(exc).__name__}: {exc}", None
        if cap_key is not None:
            self._note_iteration_cost(nx, time.perf_counter() - t0, sol)
        if not sol.found and sol.x is not None and "CLOSEST_PRIMAL_FEASIBLE" in str(sol.extras.get("info", "") and
                                                                              sol.extras["info"].status):
            return np.asarray(sol.x, dtype=float), "closest primal feasible", None
        if not sol.found or sol.x is None:
            return None, "not found", None
        if self.solver == "osqp" and kwargs.get("eps_abs", 0) >= 1e-4:
            info = sol.extras.get("info")
            if info is None or getattr(info, "status_polish", 0) != 1:
                return None, "loose osqp solve without a successful polish", None
        return np.asarray(sol.x, dtype=float), "found", None

    def _note_iteration_cost(self, nx: int, seconds: float, sol) -> None:
        """Keep the largest cost of one iteration seen at this size (ProxQP reports its outer iterations)."""
        its = getattr(sol.extras.get("info"), "iter_ext", 0) or 0
        if its >= 10:  # fewer: the set-up dominates
            self._iteration_cost[nx] = max(self._iteration_cost.get(nx, 0.0), seconds / its)

    def reset(self) -> None:
        """Nothing is carried between solves (qpsolvers sets every solver up afresh on each call); the timed
        cost of an iteration (for iteration caps under a time limit) is kept."""

    def solve(self, problem: AllocationProblem) -> Solution:
        refused = check_convex(problem, self.name)
        if refused is not None:
            return refused
        problem = with_default_budget(problem, self.solver)
        # the scaled retry only for the QP criteria: for the barrier's SQP models (curvature ~1e-3) the
        # scaling would leave a nearly zero Hessian, on which HiGHS' QP solver was seen to stall
        sigma = 1.0 if is_barrier(problem.criterion.name) else solution_scale(problem)
        if is_barrier(problem.criterion.name):
            return solve_sqp(problem, self._qp(sigma), self.name, scaled_first=self.solver in SCALED_FIRST)
        deadline = deadline_of(problem)
        layout = layout_for(problem)
        Px, q, Ax, lo, up = layout.fill(problem)
        x, msg, _ = self._qp_solve(layout, Px, q, Ax, lo, up, None, deadline=deadline)
        if x is None and remaining(deadline) != 0.0:
            # infeasible wrenches end here (the retries below are for feasible problems only: they can
            # take seconds on an infeasible one)
            verdict = classify_failure(problem, self.name, f"{self.solver}: {msg}")
            if verdict.status == "infeasible":
                return verdict
            x, msg, _ = self._qp(sigma)(layout, Px, q, Ax, lo, up, None, time_limit=remaining(deadline))
        if x is None and remaining(deadline) == 0.0:
            return Solution(None, "time_limit", message=f"{self.solver}: time limit reached ({msg})")
        if x is None:
            return classify_failure(problem, self.name, f"{self.solver}: {msg}")
        return accept(problem, x[:problem.m].copy(), self.name)


def available_solvers() -> tuple:
    """The solvers qpsolvers finds installed here (the qpsolvers family's members, for the registry)."""
    return tuple(qpsolvers.available_solvers)


def create(name: str) -> QpsolversBackend:
    return QpsolversBackend(name)
