"""The paper's baseline torque distributions (Eqs. 27-29, docs/spec.md section 4). They ignore the limits.

Each is the minimum (weighted) norm solution of C^T tau = F, computed by least squares so that it is also
defined where C^T is rank-deficient (coincident casters, failed motors): there it is the pseudo-inverse
solution, which meets the reachable part of F; with full rank it equals the paper's closed forms."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .robot import Robot


def contact_scaling(robot: Robot) -> np.ndarray:
    """Diagonal of B in A xdot = B qdot (Eq. 27), B_i = diag(r_i, b_i), shape (2n,); with a transmission each
    motor's torque per unit contact force (docs/model.md, Eq. G5), for scheme 2 on the motors' statics."""
    return robot.motor_lever.copy()


def weighted_min_norm(C: np.ndarray, wrench: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """argmin sum_j w_j tau_j^2 subject to C^T tau = F: tau = W^-1 C (C^T W^-1 C)^-1 F."""
    s = 1.0 / np.sqrt(np.asarray(weights, dtype=float))  # tau = S y, min |y|^2 s.t. (C^T S) y = F
    return s * np.linalg.lstsq((s[:, None] * C).T, wrench, rcond=None)[0]


def scheme1(C: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """Scheme 1 (Eq. 28): tau = C (C^T C)^-1 F, the minimum sum of tau_j^2."""
    return np.linalg.lstsq(C.T, wrench, rcond=None)[0]  # = C (C^T C)^-1 F at full rank


def scheme2(C: np.ndarray, wrench: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Scheme 2 (Eq. 29): tau = B A (A^T A)^-1 F with A = B C, the minimum sum of (tau_j / B_jj)^2."""
    A = B[:, None] * C
    return B * np.linalg.lstsq(A.T, wrench, rcond=None)[0]  # = B A (A^T A)^-1 F at full rank
