"""The `cvxpy` backend: DPP-compliant parameterised problems, cached per structure, solver selectable.

The criteria are written with cvxpy's own atoms from the same per-joint coefficients as solvers.qp
(solvers.qp.energy_coefficients): the smoothed |.| envelope is cvxpy's `huber` (A_delta = huber(., delta) /
(2 delta)), delta = 0 is `abs`, the barrier is `inv_prod` of (u - tau, tau - l) per joint. Every datum that
changes from call to call (C^T, F, limits, coefficients) is a cp.Parameter, so re-solves skip compilation
(cvxpy's DPP cache); one Problem per (structure, delta, solver). The underlying solver is
problem.options.solver (default CLARABEL; barrier criteria need a conic solver: CLARABEL, SCS, ECOS...).
"""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np

from allocator.criteria import CRITERIA, CriterionInfo
from allocator.errors import AllocationInputError
from allocator.problem import AllocationProblem, Options, Solution
from solvers.deadlines import deadline_of, remaining, time_limit_settings
from solvers.newton import refine
from solvers.qp import accept, check_convex, classify_failure, energy_coefficients, has_energy, is_barrier, zone_weight

DEFAULT_SOLVER = "CLARABEL"
SOLVER_OPTIONS = {
    "CLARABEL": dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10),
    "OSQP": dict(eps_abs=1e-9, eps_rel=1e-9, polish=True, max_iter=20000),
    "SCS": dict(eps_abs=1e-9, eps_rel=1e-9, max_iters=100000),
    "ECOS": dict(abstol=1e-10, reltol=1e-10, feastol=1e-10),
}
# solvers that cvxpy warm-starts by updating the previous solve's solver in place, which keeps the
# equilibration computed for that solve's data: the answer then depends on the problems solved before
# (Clarabel: 1.1 on the KKT measure, 2.0e-3 N m, on an agreement case; see solvers/clarabel_.py). Never
# warm-started, so every answer is a fresh solver's.
NO_WARM_START = frozenset({"CLARABEL"})


class _Model:
    """One parameterised cvxpy Problem for a structure."""

    def __init__(self, m: int, name: str, delta: float, contact: tuple = ()) -> None:
        self.tau = tau = cp.Variable(m)
        self.CT = cp.Parameter((3, m))
        self.F = cp.Parameter(3)
        self.lower = cp.Parameter(m)
        self.upper = cp.Parameter(m)
        terms = []
        self.params = {}
        if CRITERIA[name].quadratic:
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
        self.contact = contact
        if contact:  # friction circles: ||(tau_a / r, tau_b / b)|| <= mu N per wheel, one SOC each (DPP)
            K = len(contact)
            ja = [a for a, _ in contact]
            jb = [b for _, b in contact]
            self.inv_a = cp.Parameter(K, nonneg=True)
            self.inv_b = cp.Parameter(K, nonneg=True)
            self.bound = cp.Parameter(K, nonneg=True)
            forces = cp.vstack([cp.multiply(self.inv_a, tau[ja]), cp.multiply(self.inv_b, tau[jb])])
            cons.append(cp.SOC(self.bound, forces, axis=0))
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
            kb, c, lin = energy_coefficients(crit)
            self.params["kb"].value = np.asarray(kb, dtype=float)
            self.params["c"].value = c
            self.params["lin"].value = lin
        if "zw" in self.params:
            self.params["zw"].value = zone_weight(crit)
        if self.contact:
            self.inv_a.value = p.contact.inv_lever[:, 0]
            self.inv_b.value = p.contact.inv_lever[:, 1]
            self.bound.value = p.contact.bound


def _takes(solver: str, criterion: CriterionInfo) -> bool:
    """Whether cvxpy's solver can take the criterion's program (second-order cones for the barrier, a
    quadratic objective or cones for the rest)."""
    from cvxpy.constraints import SOC
    from cvxpy.reductions.solvers.defines import QP_SOLVERS, SOLVER_MAP_CONIC

    conic = SOLVER_MAP_CONIC.get(solver)
    has_soc = conic is not None and SOC in conic.SUPPORTED_CONSTRAINTS
    return has_soc if criterion.barrier else (has_soc or solver in QP_SOLVERS)


class CvxpyBackend:
    circle = "cone"  # friction circles: second-order cones, exact

    def __init__(self, name: str = "cvxpy") -> None:
        self.name = name
        self._models: dict = {}
        self._warm = False  # whether the next solve may warm-start from the previous one's solution

    def check(self, criterion: CriterionInfo, options: Options) -> None:
        """Refuse, before any solve, an underlying solver that is not installed or cannot take the
        criterion: the QP criteria need a QP solver or a conic one with second-order cones; the barrier
        criteria (cones) a conic solver with second-order cones."""
        solver = (options.solver or DEFAULT_SOLVER).upper()
        installed = cp.installed_solvers()
        if solver not in installed:
            raise AllocationInputError("options.solver", f"cvxpy solver {options.solver!r} is not installed; "
                                       f"installed: {sorted(installed)}")
        able = sorted(s for s in installed if _takes(s, criterion))
        if solver not in able:
            raise AllocationInputError("options.solver", f"cvxpy solver {solver!r} cannot solve "
                                       f"{criterion.name!r}; solvers that can: {able}")

    def reset(self) -> None:
        """The next solve starts cold. The compiled (DPP) models are kept: they depend on the structure
        only, never on the data, so a kept model answers as a new one would."""
        self._warm = False

    def solve(self, problem: AllocationProblem) -> Solution:
        refused = check_convex(problem, self.name)
        if refused is not None:
            return refused
        crit = problem.criterion
        solver = (problem.options.solver or DEFAULT_SOLVER).upper()
        delta = crit.delta if has_energy(crit.name) else 0.0
        key = (problem.structure_key, crit.name, delta)
        deadline = deadline_of(problem)
        model = self._models.get(key)
        if model is None:
            contact = () if problem.contact is None else problem.contact.signature[0]
            model = self._models[key] = _Model(problem.m, crit.name, delta, contact)
        model.set(problem)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model.problem.solve(solver=solver, warm_start=self._warm, **SOLVER_OPTIONS.get(solver, {}),
                                    **time_limit_settings(solver, problem.options.time_limit, explicit_default=True))
        except cp.error.SolverError as exc:
            self._warm = False
            if remaining(deadline) == 0.0:  # cvxpy raises when a solver stopped at its time limit without x
                return Solution(None, "time_limit", message=f"{solver}: time limit reached ({exc})")
            return classify_failure(problem, self.name, f"{solver}: {exc}")
        status = model.problem.status
        stats = model.problem.solver_stats
        iters = getattr(stats, "num_iters", None)
        self._warm = status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and solver not in NO_WARM_START
        if status == cp.USER_LIMIT and remaining(deadline) == 0.0:
            return Solution(None, "time_limit", iters, message=f"{solver}: {status} (time limit)")
        if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            sol = accept(problem, refine(problem, np.asarray(model.tau.value, dtype=float).copy()), self.name,
                         iterations=iters,
                         info={"status": status, "solver": solver})
            if sol.status == "failed" and remaining(deadline) == 0.0:  # SCS' inaccurate answer at its limit
                return Solution(None, "time_limit", iters, message=f"{solver}: {status} at the time limit "
                                f"({sol.message})")
            return sol
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            return Solution(None, "infeasible", iters, message=f"{solver}: {status}")
        return classify_failure(problem, self.name, f"{solver}: {status}")


def create(name: str = "cvxpy") -> CvxpyBackend:
    return CvxpyBackend(name)
