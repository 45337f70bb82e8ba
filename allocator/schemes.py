"""The paper's baseline torque distributions (Eqs. 27-29, SPEC section 4). They ignore the limits."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .robot import Robot


def contact_scaling(robot: Robot) -> np.ndarray:
    """Diagonal of B in A xdot = B qdot (Eq. 27), B_i = diag(r_i, b_i), shape (2n,)."""
    return robot.lever.copy()


def weighted_min_norm(C: np.ndarray, wrench: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """argmin sum_j w_j tau_j^2 subject to C^T tau = F: tau = W^-1 C (C^T W^-1 C)^-1 F."""
    winv = 1.0 / np.asarray(weights, dtype=float)
    CW = winv[:, None] * C
    return CW @ np.linalg.solve(C.T @ CW, wrench)


def scheme1(C: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """Scheme 1 (Eq. 28): tau = C (C^T C)^-1 F, the minimum sum of tau_j^2."""
    return C @ np.linalg.solve(C.T @ C, wrench)


def scheme2(C: np.ndarray, wrench: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Scheme 2 (Eq. 29): tau = B A (A^T A)^-1 F with A = B C, the minimum sum of (tau_j / B_jj)^2."""
    A = B[:, None] * C
    return B * (A @ np.linalg.solve(A.T @ A, wrench))
