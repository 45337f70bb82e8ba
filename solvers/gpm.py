"""The paper's gradient projection method (Sec. 4.2, Eqs. 31-40) as the `gpm` backend.

Steepest descent projected on the null space of C^T: from a start tau on C^T tau = F, step along the unit
projected direction (P_v)_unit = Z Z^T grad H / ||Z Z^T grad H|| (Eq. 39) by the step k that minimises H
along it ("exact" line search: 1-D safeguarded Newton, capped so the iterate stays strictly inside the limits
for barrier criteria), and repeat until the projected gradient vanishes to options.tolerance relative to
the gradient (||Z Z^T grad H||_inf <= tolerance (1 + ||grad H||_inf), feasibility.optimality_tolerance).
Starting points (options.start): all_ones, pseudo_inverse (Scheme 2
projected), warm_start (the previous torque projected, Eq. 40), auto. The non-barrier criteria (energy,
min_norm) use the active-set variant of solvers.nullspace (joints fixed on a limit, released by their
multiplier's sign). `paper` is nonconvex: gpm finds a local minimum. See docs/gpm.md.

options.preconditioner (allocator.problem.PRECONDITIONERS): "none" is the paper's direction above;
"diagonal" (the default) is the scaled gradient projection d = -Z (Z^T M Z)^-1 Z^T grad H, the projected
gradient in the metric M = diag(|H''|) taken at the start and re-taken only when a joint's curvature leaves a
factor-2 band around it (ScaledDirection). Same loop, line search, starts and stopping rule.
"""

from __future__ import annotations

import numpy as np

from allocator.errors import AllocationInputError
from allocator.problem import AllocationProblem, Solution
from solvers import circles
from solvers.nullspace import descend

CURVATURE_FLOOR = 1e-8  # relative: a joint's curvature counts as at least this times the largest |H''|


def _first_step(g, h, d):
    """The first trial step: the minimiser of the 1-D quadratic model of H along d."""
    curvature = float(h @ (d * d))
    return -float(g @ d) / curvature if curvature > 0 else np.nan


def steepest_descent_direction(Z: np.ndarray, g: np.ndarray, h: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float]:
    """Eq. 39: minus the unit projected gradient; first trial step from the 1-D quadratic model."""
    d = -r / np.linalg.norm(r)
    return d, _first_step(g, h, d)


def scaling(h: np.ndarray) -> np.ndarray:
    """D = diag(1 / |H''|), |H''| floored at CURVATURE_FLOOR max |H''| (positive definite, finite)."""
    a = np.abs(h)
    top = float(np.max(a)) if a.size and np.isfinite(a).all() else np.inf
    if not np.isfinite(top) or top <= 0:
        return np.ones_like(h)  # no usable curvature: D = I (the plain direction)
    return 1.0 / np.maximum(a, CURVATURE_FLOOR * top)


METRIC_RATIO = 2.0  # refresh the metric when a free joint's curvature left [M_j / 2, 2 M_j]: cond <= 4


class ScaledDirection:
    """Scaled gradient projection: d = -Z (Z^T M Z)^-1 Z^T grad H, the projected gradient in the metric
    M = diag(m_j) (lengths measured by d^T M d), projected onto the face M-orthogonally.

    The metric is the joints' curvature |H''| (floored) taken at the start point and kept while it stays
    within a factor METRIC_RATIO of the curvature at the current iterate on every free joint; when some
    joint leaves that band (in practice: a joint crossing the smoothing zone |tau| = delta, where H''
    jumps by two orders of magnitude) the metric is taken anew at the current iterate. While
    H''/rho <= M <= rho H'' (rho = METRIC_RATIO) the scaled reduced Hessian has condition <= rho^2 = 4, so
    every iteration contracts H - H* by at least ((rho^2 - 1)/(rho^2 + 1))^2 = 0.36 locally.
    Between refreshes the iterations use gradients only (and the curvature along d for the line search's
    first trial, as plain gpm): a first-order method with a piecewise-constant metric. Refreshed at every
    iterate it would be null-space Newton (a separable criterion's Hessian is this diagonal); it is not.
    One Cholesky of the (m-3) x (m-3) reduced metric per refresh or face change, then products only.
    """

    __slots__ = ("metric", "refreshes", "_Z", "_factor")

    def __init__(self) -> None:
        self.metric: np.ndarray | None = None
        self.refreshes = 0  # metric evaluations after the first one
        self._Z: np.ndarray | None = None
        self._factor: np.ndarray | None = None

    def __call__(self, Z: np.ndarray, g: np.ndarray, h: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float]:
        current = 1.0 / scaling(h)  # floored |H''| at the iterate
        if self.metric is None:
            self.metric, self._Z = current, None
        else:
            free = np.any(Z != 0.0, axis=1)
            q = current[free] / self.metric[free]
            if q.size and (q.max() > METRIC_RATIO or q.min() < 1.0 / METRIC_RATIO):
                self.metric, self._Z = current, None
                self.refreshes += 1
        if Z is not self._Z:  # a new metric or a new face (active set): factor the reduced metric once
            self._Z = Z
            try:
                self._factor = np.linalg.cholesky(Z.T @ (self.metric[:, None] * Z))
            except np.linalg.LinAlgError:
                self._factor = None
        if self._factor is None:
            return steepest_descent_direction(Z, g, h, r)
        L = self._factor
        y = np.linalg.solve(L.T, np.linalg.solve(L, Z.T @ g))
        d = -(Z @ y)
        if not np.all(np.isfinite(d)) or not np.any(d):
            return steepest_descent_direction(Z, g, h, r)
        return d, _first_step(g, h, d)


DIRECTIONS = {"none": lambda: steepest_descent_direction, "diagonal": ScaledDirection}  # one per solve


class GPMBackend:
    """Projected steepest descent in the null space of C^T (stateless: nothing to reset)."""

    circle = "interior"  # friction circles: exact, by the interior path of solvers.circles

    def __init__(self, name: str = "gpm") -> None:
        self.name = name

    def reset(self) -> None:
        """Nothing is carried between solves."""

    def solve(self, problem: AllocationProblem) -> Solution:
        if problem.contact is not None:  # friction circles: box first, then the interior path if needed
            sol = circles.solve(problem, self.name, self._box, f"gpm-{problem.options.preconditioner}")
            sol.info["preconditioner"] = problem.options.preconditioner
            return sol
        return self._box(problem)

    def _box(self, problem: AllocationProblem) -> Solution:
        name = problem.options.preconditioner
        if name not in DIRECTIONS:
            raise AllocationInputError("options.preconditioner",
                                       f"unknown preconditioner {name!r}; preconditioners: {list(DIRECTIONS)}")
        direction = DIRECTIONS[name]()
        sol = descend(problem, direction, self.name)
        sol.info["preconditioner"] = name
        if isinstance(direction, ScaledDirection):
            sol.info["metric_refreshes"] = direction.refreshes
        return sol


def create(name: str = "gpm") -> GPMBackend:
    return GPMBackend(name)
