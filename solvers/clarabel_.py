"""The `clarabel` backend: Clarabel (interior-point conic solver) through its own API.

The QP criteria use solvers.qp's canonical layout converted to Clarabel's A x + s = b, s in K form (zero
cone for C^T tau = F, nonnegative cone for the bounds and the |.| lifting); the barrier criteria are solved
directly as second-order cones (z_j >= 1/((u_j - tau_j)(tau_j - l_j)), see solvers.qp), not by SQP.
One solver per structure, updated in place (presolve off, structural zeros kept) on later calls, with
Clarabel's equilibration off. Clarabel's in-place update keeps the equilibration (Ruiz scaling) computed for
the set-up's data, so with it on, an answer depended on the problems solved before: on the agreement corpus
an energy_zone (delta = 0) failed-motor case came out 2.6e-3 N m from the fresh answer after another case of
the same structure (both "Solved"; KKT measure 3.6 against 3.6e-6). Our layout is scaled already (solvers.qp:
torques in N m, rows of C^T and the box of similar size), and without equilibration an updated solver
answers exactly as a new one (bit for bit over the agreement corpus in order; tests/solvers/test_backends.py).
Checked after the change: the agreement corpus (672 cases, clarabel against osqp, daqp, piqp: all agree),
the circle corpus, and 7,500 fuzz cases (0 violations; the one failure, seed 19167, failed before too).
"""

from __future__ import annotations

import clarabel
import numpy as np

from allocator.problem import AllocationProblem, Solution
from solvers.newton import refine
from solvers.qp import accept, check_convex, classify_failure, layout_for, non_finite

TOL = 1e-10


def _settings(time_limit=None):
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.presolve_enable = False
    s.input_sparse_dropzeros = False
    s.tol_gap_abs = TOL
    s.tol_gap_rel = TOL
    s.tol_feas = TOL
    s.tol_ktratio = 1e-8
    s.max_iter = 200
    s.equilibrate_enable = False  # an in-place update would keep the set-up's scaling (module docstring)
    if time_limit:
        s.time_limit = float(time_limit)
    return s


_SOLVED = {clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved}
_INFEASIBLE = {clarabel.SolverStatus.PrimalInfeasible, clarabel.SolverStatus.AlmostPrimalInfeasible}


class ClarabelBackend:
    circle = "cone"  # friction circles: second-order cones, exact

    def __init__(self, name: str = "clarabel") -> None:
        self.name = name
        self._solvers: dict = {}
        self._time_limits: dict = {}  # the time_limit each cached solver's settings carry

    def reset(self) -> None:
        """Drop the cached solvers: the next solve builds Clarabel afresh (as a new backend would)."""
        self._solvers.clear()
        self._time_limits.clear()

    def _discard(self, key) -> None:
        self._solvers.pop(key, None)
        self._time_limits.pop(key, None)

    def solve(self, problem: AllocationProblem) -> Solution:
        refused = check_convex(problem, self.name)
        if refused is not None:
            return refused
        key = (problem.structure_key, problem.criterion.name, problem.criterion.delta > 0)
        layout = layout_for(problem, conic=True)
        Px, q, Ax, lo, up = layout.fill(problem)
        Acx, b = layout.conic_data(problem, Px, q, Ax, lo, up)
        bad = non_finite(Px, q, Acx, b, b)
        if bad:
            return Solution(None, "failed", message=f"{self.name}: {bad}")
        try:  # Clarabel's own calls: it raises plain Exception on bad data or a failed factorisation
            solver = self._solvers.get(key)
            if solver is None:
                cp = layout.conic_pattern
                cones = [clarabel.ZeroConeT(cp["n_zero"]), clarabel.NonnegativeConeT(cp["n_nonneg"])]
                cones += [clarabel.SecondOrderConeT(3)] * cp["n_soc"]
                solver = clarabel.DefaultSolver(layout.P_matrix(Px), q, layout.conic_A_matrix(Acx), b, cones,
                                                _settings(problem.options.time_limit))
                self._solvers[key] = solver
                self._time_limits[key] = problem.options.time_limit
            else:
                solver.update(P=Px, q=q, A=Acx, b=b)
                if self._time_limits.get(key) != problem.options.time_limit:
                    solver.update(settings=_settings(problem.options.time_limit))
                    self._time_limits[key] = problem.options.time_limit
            sol = solver.solve()
        except Exception as exc:  # noqa: BLE001 - only Clarabel's calls are in the try
            self._discard(key)  # rebuild on the next call
            return Solution(None, "failed", message=f"{self.name}: {type(exc).__name__}: {exc}")
        status = sol.status
        x = np.asarray(sol.x)
        if status not in _SOLVED or not np.isfinite(x).all():
            self._discard(key)  # a failed solve leaves no trace: the next call starts from a new solver
        if status == clarabel.SolverStatus.MaxTime:
            return Solution(None, "time_limit", sol.iterations, message=f"clarabel: {status} after "
                            f"{sol.iterations} iterations")
        if status in _SOLVED:
            return accept(problem, refine(problem, x[:problem.m].copy()), self.name, iterations=sol.iterations,
                          info={"status": str(status)})
        if status in _INFEASIBLE:
            return Solution(None, "infeasible", sol.iterations, message=str(status))
        return classify_failure(problem, self.name, str(status))


def create(name: str = "clarabel") -> ClarabelBackend:
    return ClarabelBackend(name)
