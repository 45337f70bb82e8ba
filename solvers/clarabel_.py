"""The `clarabel` backend: Clarabel (interior-point conic solver) through its own API.

The QP criteria use solvers.qp's canonical layout converted to Clarabel's A x + s = b, s in K form (zero
cone for C^T tau = F, nonnegative cone for the bounds and the |.| lifting); the barrier criteria are solved
directly as second-order cones (z_j >= 1/((u_j - tau_j)(tau_j - l_j)), see solvers.qp), not by SQP.
A new Clarabel solver for every solve. Clarabel can update a solver's data in place, but the update keeps the
equilibration (Ruiz scaling) computed for the set-up's data, so an answer depends on the problems solved
before it: on the agreement corpus, an energy_zone (delta = 0) case with a failed motor came out 2.6e-3 N m
from the fresh answer after another failed-motor case of the same structure (both "Solved"; the KKT measure
3.6 against 0.006). The set-up costs about 0.12 ms per step on the paper robot (0.43 against 0.31 ms for
`energy`); every answer is the fresh one (tests/solvers/test_backends.py).
"""

from __future__ import annotations

import clarabel
import numpy as np

from allocator.problem import AllocationProblem, Solution
from solvers.newton import refine
from solvers.qp import accept, check_convex, classify_failure, layout_for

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
    if time_limit:
        s.time_limit = float(time_limit)
    return s


_SOLVED = {clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved}
_INFEASIBLE = {clarabel.SolverStatus.PrimalInfeasible, clarabel.SolverStatus.AlmostPrimalInfeasible}


class ClarabelBackend:
    circle = "cone"  # friction circles: second-order cones, exact

    def __init__(self, name: str = "clarabel") -> None:
        self.name = name

    def reset(self) -> None:
        """Nothing is carried between solves (every solve sets Clarabel up anew)."""

    def solve(self, problem: AllocationProblem) -> Solution:
        refused = check_convex(problem, self.name)
        if refused is not None:
            return refused
        layout = layout_for(problem, conic=True)
        Px, q, Ax, lo, up, _ = layout.fill(problem)
        Acx, b = layout.conic_data(problem, Px, q, Ax, lo, up)
        try:  # Clarabel's own calls: it raises plain Exception on bad data or a failed factorisation
            cp = layout.conic_pattern
            cones = [clarabel.ZeroConeT(cp["n_zero"]), clarabel.NonnegativeConeT(cp["n_nonneg"])]
            cones += [clarabel.SecondOrderConeT(3)] * cp["n_soc"]
            solver = clarabel.DefaultSolver(layout.P_matrix(Px), q, layout.conic_A_matrix(Acx), b, cones,
                                            _settings(problem.options.time_limit))
            sol = solver.solve()
        except Exception as exc:  # noqa: BLE001 - only Clarabel's calls are in the try
            return Solution(None, "failed", message=f"{self.name}: {type(exc).__name__}: {exc}")
        status = sol.status
        x = np.asarray(sol.x)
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
