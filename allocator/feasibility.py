"""What every backend shares around the optimisation: feasibility, saturation, polishing, optimality.

- strictly_feasible_point: a tau with C^T tau = F and the largest margin to the limits (an LP, HiGHS);
- closest_wrench: SPEC section 4's saturated result, the in-limit tau closest to the wrench (bounded least
  squares); the unallocated wrench F - C^T tau is unique even where tau is not;
- polish: pull a solver's answer exactly into the box and back onto C^T tau = F;
- kkt_residual: the optimality measure reported for every backend.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import lstsq
from scipy.optimize import linprog, lsq_linear

if TYPE_CHECKING:
    from .criteria import Criterion


def strictly_feasible_point(C: np.ndarray, wrench: np.ndarray, lower: np.ndarray,
                            upper: np.ndarray) -> tuple[np.ndarray | None, float]:
    """The tau with C^T tau = F maximising the margin s = min_j min(tau_j - l_j, u_j - tau_j).

    Returns (tau, margin); margin <= 0 means no strictly feasible tau exists; tau is None when even the
    closed box cannot meet the wrench.
    """
    m = C.shape[0]
    half = 0.5 * float(np.min(upper - lower))
    # variables [tau, s]; maximise s
    cost = np.zeros(m + 1)
    cost[-1] = -1.0
    eye = np.eye(m)
    ones = np.ones((m, 1))
    A_ub = np.block([[-eye, ones], [eye, ones]])
    b_ub = np.concatenate([-lower, upper])
    A_eq = np.hstack([C.T, np.zeros((3, 1))])
    bounds = [(lo, up) for lo, up in zip(lower, upper)] + [(None, half)]
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=wrench, bounds=bounds, method="highs")
    if res.status != 0:
        return None, -np.inf
    tau = res.x[:m]
    return tau, float(res.x[-1])


def closest_wrench(C: np.ndarray, wrench: np.ndarray, lower: np.ndarray,
                   upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The in-limit tau minimising ||C^T tau - F|| (SPEC section 4's saturated result) and F - C^T tau."""
    res = lsq_linear(C.T, wrench, bounds=(lower, upper), method="bvls", tol=1e-12)
    tau = np.clip(res.x, lower, upper)
    return tau, wrench - C.T @ tau


def polish(C: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
           rounds: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Clip tau into [l, u] and remove the wrench error with minimum-norm corrections on the free joints.

    Returns (tau, r) with r = F - C^T tau at the returned tau."""
    tau = np.minimum(np.maximum(np.asarray(tau, dtype=float), lower), upper)  # np.clip, at half its cost
    tol = 1e-12 * (1.0 + np.abs(wrench).max())
    r = wrench - C.T @ tau
    for _ in range(rounds):
        if np.abs(r).max() <= tol:
            break
        free = (tau > lower) & (tau < upper)
        if free.sum() < 3:
            break
        step, *_ = lstsq(C[free].T, r)
        tau[free] += step
        tau = np.minimum(np.maximum(tau, lower), upper)
        r = wrench - C.T @ tau
    return tau, r


def kkt_residual(criterion: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
                 active_tol: float = 1e-9, gradient: np.ndarray | None = None) -> float:
    """Optimality measure: max_j dist(-(C lam)_j, I_j) for the least-squares multiplier lam.

    I_j is the subdifferential interval of h_j at tau_j, extended to +inf at an active upper bound and to
    -inf at an active lower bound (the normal cone of the box). For an interior point of a smooth criterion
    this is the infinity norm of the projected gradient; zero means tau satisfies the KKT conditions.
    `gradient` may pass the criterion's gradient at tau when the caller has it already.
    """
    lo, hi = criterion.subgradient_interval(tau, gradient=gradient)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return float("inf")
    scale = active_tol * (1.0 + np.abs(upper - lower))
    at_up = tau >= upper - scale
    at_lo = tau <= lower + scale
    lo_e = np.where(at_lo, -np.inf, lo)
    hi_e = np.where(at_up, np.inf, hi)
    determined = ~(at_up | at_lo) & (lo == hi)
    rows = determined if determined.sum() >= 3 else ~(at_up | at_lo)
    if rows.sum() == 0:
        return 0.0
    target = 0.5 * (lo + hi)
    lam = np.linalg.lstsq(C[rows], -target[rows], rcond=None)[0]  # numpy's: a third of scipy's call overhead
    g = -(C @ lam)
    dist = np.maximum(lo_e - g, 0.0) + np.maximum(g - hi_e, 0.0)
    return float(np.max(dist))
