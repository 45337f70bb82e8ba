"""The `cvxpy` backend: DPP-compliant parameterised problems, cached per structure, solver selectable.

The criteria are written with cvxpy's own atoms from the same per-joint coefficients as allocator.qp
(allocator.qp.energy_coefficients): the smoothed |.| envelope is cvxpy's `huber` (A_delta = huber(., delta) /
(2 delta)), delta = 0 is `abs`, the barrier is `inv_prod` of (u - tau, tau - l) per joint. Every datum that
changes from call to call (C^T, F, limits, coefficients) is a cp.Parameter, so re-solves skip compilation
(cvxpy's DPP cache); one Problem per (structure, delta, solver). The underlying solver is
problem.options.solver (default CLARABEL; barrier criteria need a conic solver: CLARABEL, SCS, ECOS...).
"""

from __future__ import annotations

import threading
import warnings

import cvxpy as cp
import numpy as np

from allocator.problem import AllocationProblem, Solution
from allocator.qp import (accept, check_convex, classify_failure, energy_coefficients, has_energy, is_barrier,
                          deadline_of, remaining, time_limit_settings, zone_weight)

DEFAULT_SOLVER = "CLARABEL"
SOLVER_OPTIONS = {
    "CLARABEL": dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10),
    "OSQP": dict(eps_abs=1e-9, eps_rel=1e-9, polish=True, max_iter=20000),
    "SCS": dict(eps_abs=1e-9, eps_rel=1e-9, max_iters=100000),
    "ECOS": dict(abstol=1e-10, reltol=1e-10, feastol=1e-10),
}


class _Model:
    """One parameterised cvxpy Problem for a structure."""

    def __init__(self, m: int, name: str, delta: float):
        self.tau = tau = cp.Variable(m)
        self.CT = cp.Parameter((3, m))
        self.F = cp.Parameter(3)
        self.lower = cp.Parameter(m)
        self.upper = cp.Parameter(m)
        terms = []
        self.params = {}
        if name == "min_norm":
            w = self.params["weights"] = cp.Parameter(m, nonneg=True)
            terms.append(cp.sum(cp.multiply(w, cp.square(tau))))
        if has_energy(name):
            kb = self.params["kb"] = cp.Parameter(m, nonneg=True)
            c = self.params["c"] = cp.Parameter(m, nonneg=True)
            lin = self.params["lin"] = cp.Parameter(m)
            terms.append(cp.sum(cp.multiply(kb, cp.square(tau))))
            if delta > 0:
                terms.append(cp.sum(cp.multiply(c, cp.huber(tau, delta))) / (2 * delta))
            else:
                terms.append(cp.sum(cp.multiply(c, cp.abs(tau))))
            terms.append(lin @ tau)
        if is_barrier(name):
            zw = self.params["zw"] = cp.Parameter(nonneg=True)
            # z_j >= 1/((u_j - tau_j)(tau_j - l_j)); the weight multiplies the parameter-free z (DPP)
            z = cp.Variable(m)
            barrier_cons = [z[j] >= cp.inv_prod(cp.hstack([self.upper[j] - tau[j], tau[j] - self.lower[j]]))
                            for j in range(m)]
            terms.append(zw * cp.sum(z))
        else:
            barrier_cons = []
        cons = [self.CT @ tau == self.F, tau >= self.lower, tau <= self.upper] + barrier_cons
        self.problem = cp.Problem(cp.Minimize(cp.sum(cp.hstack(terms)) if len(terms) > 1 else terms[0]), cons)
        if not self.problem.is_dpp():
            raise AssertionError("cvxpy model is not DPP")

    def set(self, p: AllocationProblem):
        crit = p.criterion
        self.CT.value = p.C.T
        self.F.value = p.wrench
        self.lower.value = p.lower
        self.upper.value = p.upper
        if "weights" in self.params:
            self.params["weights"].value = np.asarray(crit.weights, dtype=float)
        if "kb" in self.params:
            kb, c, lin, _ = energy_coefficients(crit)
            self.params["kb"].value = np.asarray(kb, dtype=float)
            self.params["c"].value = c
            self.params["lin"].value = lin
        if "zw" in self.params:
            self.params["zw"].value = zone_weight(crit)


class CvxpyBackend:
    def __init__(self, name: str = "cvxpy"):
        self.name = name
        self.lock = threading.Lock()
        self._models: dict = {}

    def solve(self, problem: AllocationProblem) -> Solution:
        refused = check_convex(problem, self.name)
        if refused is not None:
            return refused
        crit = problem.criterion
        solver = (problem.options.solver or DEFAULT_SOLVER).upper()
        delta = crit.delta if has_energy(crit.name) else 0.0
        key = (problem.structure_key, crit.name, delta)
        deadline = deadline_of(problem)
        try:
            model = self._models.get(key)
            if model is None:
                model = self._models[key] = _Model(problem.m, crit.name, delta)
            model.set(problem)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model.problem.solve(solver=solver, warm_start=True, **SOLVER_OPTIONS.get(solver, {}),
                                    **time_limit_settings(solver, problem.options.time_limit, explicit_default=True))
            status = model.problem.status
            stats = model.problem.solver_stats
            iters = getattr(stats, "num_iters", None)
            if status == cp.USER_LIMIT and remaining(deadline) == 0.0:
                return Solution(None, "time_limit", iters, message=f"{solver}: {status} (time limit)")
            if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                sol = accept(problem, np.asarray(model.tau.value, dtype=float).copy(), self.name, iterations=iters,
                             info={"status": status, "solver": solver})
                if sol.status == "failed" and remaining(deadline) == 0.0:  # SCS' inaccurate answer at its limit
                    return Solution(None, "time_limit", iters, message=f"{solver}: {status} at the time limit "
                                    f"({sol.message})")
                return sol
            if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
                return Solution(None, "infeasible", iters, message=f"{solver}: {status}")
            return classify_failure(problem, self.name, f"{solver}: {status}")
        except cp.error.SolverError as exc:
            if remaining(deadline) == 0.0:  # cvxpy raises when a solver stopped at its time limit without x
                return Solution(None, "time_limit", message=f"{solver}: time limit reached ({exc})")
            return classify_failure(problem, self.name, f"{solver}: {exc}")
        except Exception as exc:  # noqa: BLE001
            return Solution(None, "failed", message=f"{self.name} ({solver}): {type(exc).__name__}: {exc}")


def create(name: str = "cvxpy"):
    return CvxpyBackend(name)
