"""The `clarabel` backend: Clarabel (interior-point conic solver) through its own API.

The QP criteria use solvers.qp's canonical layout converted to Clarabel's A x + s = b, s in K form (zero
cone for C^T tau = F, nonnegative cone for the bounds and the |.| lifting); the barrier criteria are solved
directly as second-order cones (z_j >= 1/((u_j - tau_j)(tau_j - l_j)), see solvers.qp), not by SQP.
One solver per structure, updated in place (presolve off, structural zeros kept) while the data's scales stay
near the set-up's. Clarabel's in-place update keeps the equilibration (Ruiz scaling) computed for the
set-up's data, so an answer can depend on the problems solved before it: on the agreement corpus, an
energy_zone (delta = 0) case with a failed motor came out 2.6e-3 N m from the fresh answer after another
failed-motor case of the same structure (both "Solved"; KKT measure 3.6 against 3.6e-6). So the solver is
set up anew when any column or row scale of [P; A], or |q|, has moved by more than SCALE_DRIFT from the
set-up's (along a trajectory the data move smoothly and the update is kept: 0.33 against 0.42 ms a step on
the paper robot). Over the agreement corpus solved in order, every answer is within 2.3e-6 N m of a fresh
solver's (SCALE_DRIFT 2: 7.7e-6; no rule: 2.6e-3); tests/solvers/test_backends.py holds it to 1e-5.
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


SCALE_DRIFT = 1.25  # set Clarabel up anew when a data scale moved by more than this factor since its set-up


class _Scales:
    """The column and row infinity norms of [P; A] and |q|_inf (what Clarabel's equilibration is computed
    from), for one conic pattern; P is diagonal in solvers.qp's layout."""

    def __init__(self, pattern: dict) -> None:
        rows, indptr = pattern["rows"], pattern["indptr"]
        counts = np.diff(indptr)
        self.cols = np.flatnonzero(counts)
        self.col_starts = indptr[:-1][self.cols]
        self.order = np.argsort(rows, kind="stable")
        sorted_rows = rows[self.order]
        self.rows = np.unique(sorted_rows)
        self.row_starts = np.searchsorted(sorted_rows, self.rows)
        self.n = len(counts)

    def of(self, Px: np.ndarray, q: np.ndarray, Acx: np.ndarray) -> np.ndarray:
        a = np.abs(Acx)
        col = np.zeros(self.n)
        if a.size:
            col[self.cols] = np.maximum.reduceat(a, self.col_starts)
        col = np.maximum(col, np.abs(Px))
        row = np.maximum.reduceat(a[self.order], self.row_starts) if a.size else np.zeros(0)
        return np.concatenate([col, row, [float(np.abs(q).max()) if q.size else 0.0]])


def drifted(scales: np.ndarray, reference: np.ndarray, factor: float = SCALE_DRIFT) -> bool:
    """Whether any scale moved by more than `factor` from the reference (scales below 1e-9 of the largest
    count as that floor, so that entries crossing zero do not count as drift)."""
    floor = 1e-9 * max(float(reference.max()), float(scales.max()), 1e-300)
    s, r = np.maximum(scales, floor), np.maximum(reference, floor)
    return bool(np.any(s > factor * r) or np.any(r > factor * s))


class ClarabelBackend:
    circle = "cone"  # friction circles: second-order cones, exact

    def __init__(self, name: str = "clarabel") -> None:
        self.name = name
        self._solvers: dict = {}  # structure -> (solver, its settings' time_limit, the set-up's scales)
        self._scales: dict = {}  # structure -> _Scales of its conic pattern

    def reset(self) -> None:
        """Drop the cached solvers: the next solve builds Clarabel afresh (as a new backend would)."""
        self._solvers.clear()

    def solve(self, problem: AllocationProblem) -> Solution:
        refused = check_convex(problem, self.name)
        if refused is not None:
            return refused
        key = (problem.structure_key, problem.criterion.name, problem.criterion.delta > 0)
        layout = layout_for(problem, conic=True)
        Px, q, Ax, lo, up, _ = layout.fill(problem)
        Acx, b = layout.conic_data(problem, Px, q, Ax, lo, up)
        cp = layout.conic_pattern
        scaler = self._scales.get(key)
        if scaler is None:
            scaler = self._scales[key] = _Scales(cp)
        scales = scaler.of(Px, q, Acx)
        limit = problem.options.time_limit
        try:  # Clarabel's own calls: it raises plain Exception on bad data or a failed factorisation
            cached = self._solvers.get(key)
            if cached is None or drifted(scales, cached[2]):
                cones = [clarabel.ZeroConeT(cp["n_zero"]), clarabel.NonnegativeConeT(cp["n_nonneg"])]
                cones += [clarabel.SecondOrderConeT(3)] * cp["n_soc"]
                solver = clarabel.DefaultSolver(layout.P_matrix(Px), q, layout.conic_A_matrix(Acx), b, cones,
                                                _settings(limit))
                self._solvers[key] = (solver, limit, scales)
            else:
                solver = cached[0]
                solver.update(P=Px, q=q, A=Acx, b=b)
                if cached[1] != limit:
                    solver.update(settings=_settings(limit))
                    self._solvers[key] = (solver, limit, cached[2])
            sol = solver.solve()
        except Exception as exc:  # noqa: BLE001 - only Clarabel's calls are in the try
            self._solvers.pop(key, None)  # rebuild on the next call
            return Solution(None, "failed", message=f"{self.name}: {type(exc).__name__}: {exc}")
        status = sol.status
        x = np.asarray(sol.x)
        if status not in _SOLVED or not np.isfinite(x).all():
            self._solvers.pop(key, None)  # a failed solve leaves no trace: the next call starts from a new solver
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
