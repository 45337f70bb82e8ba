"""Newton's method in the null space of C^T (the `newton` backend; beyond the paper).

Same loop, starting points, stopping rule and barrier-safe line search as `gpm` (solvers.nullspace); only
the direction differs: d = -Z (Z^T diag(H'') Z)^-1 Z^T grad H, with the diagonal Hessian of the separable
criterion (criterion.hessian_diagonal) and Z the basis of the current face (the null space of C^T, or of
C_free^T when joints sit on a limit). The reduced Hessian is (m - 3) x (m - 3) (5 x 5 for four casters).
Where it is not positive definite (the nonconvex `paper` criterion near the limits) its eigenvalues are
reflected and floored (|lambda|, at least 1e-8 max |lambda|) so that d stays a descent direction. The line
search tries the full Newton step k = 1 first.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from allocator.feasibility import polish
from allocator.problem import AllocationProblem, Solution
from solvers import circles
from solvers.nullspace import descend, reduced_newton_solve


def newton_direction(Z: np.ndarray, g: np.ndarray, h: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float]:
    """Newton step on the face spanned by Z; k0 = 1 (the full step)."""
    y = reduced_newton_solve(Z.T @ (h[:, None] * Z), Z.T @ g)
    return -(Z @ y), 1.0


class NewtonBackend:
    """Newton's method in the null space of C^T (stateless: nothing to reset)."""

    circle = "interior"  # friction circles: exact, by the interior path of solvers.circles

    def __init__(self, name: str = "newton") -> None:
        self.name = name

    def reset(self) -> None:
        """Nothing is carried between solves."""

    def solve(self, problem: AllocationProblem) -> Solution:
        if problem.contact is not None:  # friction circles: box first, then the interior path if needed
            return circles.solve(problem, self.name, self._box, "newton")
        return descend(problem, newton_direction, self.name)

    def _box(self, problem: AllocationProblem) -> Solution:
        return descend(problem, newton_direction, self.name)


def refine(problem: AllocationProblem, tau: np.ndarray, max_iterations: int = 10) -> np.ndarray:
    """An interior-point answer on a smooth convex barrier criterion, refined by Newton steps in the null space
    (quadratic convergence from a point this close). An interior-point solver stops at its gap tolerance,
    which on a nearly flat direction of the barrier can leave the torques 1e-4 N m from the optimum while the
    objective agrees to 1e-12; the refinement is kept only if it does not raise the criterion above that of
    the answer as the interface would return it (polished onto C^T tau = F: an answer that misses the wrench,
    as Clarabel's AlmostSolved ones do by 1e-5, can sit below the optimum). Not applied under friction circles
    (the null-space method knows only the box)."""
    crit = problem.criterion
    if not (crit.barrier and crit.convex and crit.smooth) or getattr(problem, "contact", None) is not None:
        return tau
    opts = dataclasses.replace(problem.options, start="warm_start", max_iterations=max_iterations, time_limit=None)
    sol = descend(dataclasses.replace(problem, warm_start=tau, options=opts), newton_direction, "newton")
    if sol.torques is None or sol.status not in ("optimal", "max_iterations") or not np.isfinite(sol.torques).all():
        return tau
    as_returned = polish(problem.C, problem.wrench, problem.lower, problem.upper, tau)[0]
    return sol.torques if crit.value(sol.torques) <= crit.value(as_returned) else tau


def create(name: str = "newton") -> NewtonBackend:
    return NewtonBackend(name)
