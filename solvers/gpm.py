"""The paper's gradient projection method (Sec. 4.2, Eqs. 31-40) as the `gpm` backend.

Steepest descent projected on the null space of C^T: from a start tau on C^T tau = F, step along the unit
projected direction (P_v)_unit = Z Z^T grad H / ||Z Z^T grad H|| (Eq. 39) by the step k that minimises H
along it ("exact" line search: 1-D safeguarded Newton, capped so the iterate stays strictly inside the limits
for barrier criteria), and repeat until the projected gradient vanishes to options.tolerance
(||Z Z^T grad H||_inf <= tolerance). Starting points (options.start): all_ones, pseudo_inverse (Scheme 2
projected), warm_start (the previous torque projected, Eq. 40), auto. The non-barrier criteria (energy,
min_norm) use the active-set variant of solvers.nullspace (joints fixed on a limit, released by their
multiplier's sign). `paper` is nonconvex: gpm finds a local minimum. See docs/gpm.md.
"""

from __future__ import annotations

import numpy as np

from allocator.problem import AllocationProblem, Solution
from solvers.nullspace import descend


def steepest_descent_direction(Z: np.ndarray, g: np.ndarray, h: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float]:
    """Eq. 39: minus the unit projected gradient; first trial step from the 1-D quadratic model."""
    d = -r / np.linalg.norm(r)
    curvature = float(h @ (d * d))
    k0 = -float(g @ d) / curvature if curvature > 0 else np.nan
    return d, k0


class GPMBackend:
    """Projected steepest descent in the null space of C^T (stateless: nothing to reset)."""

    def __init__(self, name: str = "gpm") -> None:
        self.name = name

    def reset(self) -> None:
        """Nothing is carried between solves."""

    def solve(self, problem: AllocationProblem) -> Solution:
        return descend(problem, steepest_descent_direction, self.name)


def create(name: str = "gpm") -> GPMBackend:
    return GPMBackend(name)
