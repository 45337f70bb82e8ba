"""Joint-space and operational-space dynamics (paper Sec. 2.2-2.3, Eqs. 6-13, docs/spec.md section 2)."""

from __future__ import annotations

import numpy as np


def joint_mass_diagonal(radius: np.ndarray, wheel_mass: np.ndarray, rolling_inertia: np.ndarray,
                        steering_inertia: np.ndarray) -> np.ndarray:
    """Diagonal of the joint mass matrices M_i = diag(I_r + m_w r^2, I_s) (Eq. 8), interleaved, shape (2n,)."""
    m = np.empty(2 * len(radius))
    m[0::2] = rolling_inertia + wheel_mass * radius**2
    m[1::2] = steering_inertia
    return m


def wheels_mass_matrix(C: np.ndarray, joint_mass: np.ndarray) -> np.ndarray:
    """Sum over wheels of Lambda_i = C_i^T M_i C_i (Eqs. 10-11), shape (3, 3)."""
    return C.T @ (joint_mass[:, None] * C)


def wheels_bias_wrench(C: np.ndarray, Cdot: np.ndarray, joint_mass: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Sum over wheels of mu_i = C_i^T M_i Cdot_i xdot (Eqs. 10, 12), shape (3,)."""
    return C.T @ (joint_mass * (Cdot @ twist))


def platform_mass_matrix(mass: float, inertia: float, com: np.ndarray) -> np.ndarray:
    """Lambda_p of the platform at the reference point with mass-centre offset com (Eq. 9), shape (3, 3).

    inertia is the yaw inertia about the platform's own mass centre.
    """
    cx, cy = com
    return np.array([
        [mass, 0.0, -mass * cy],
        [0.0, mass, mass * cx],
        [-mass * cy, mass * cx, inertia + mass * (cx * cx + cy * cy)],
    ])


def platform_bias_wrench(mass: float, com: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """mu_p: Coriolis and centrifugal wrench of the platform in its own (rotating) frame (Eq. 9), shape (3,).

    From Newton-Euler about the reference point with the body-frame twist (v, omega):
    f = m (vdot + omega z x v + omegadot z x c - omega^2 c), m_z = I_c omegadot + c x f.
    """
    cx, cy = com
    vx, vy, w = twist
    return np.array([
        mass * (-w * vy - w * w * cx),
        mass * (w * vx - w * w * cy),
        mass * w * (cx * vx + cy * vy),
    ])


def joint_friction(joint_velocity: np.ndarray, coulomb: np.ndarray, viscous: np.ndarray) -> np.ndarray:
    """Joint friction torques tau_f = coulomb sign(qdot) + viscous qdot (Eq. 8)."""
    qd = np.asarray(joint_velocity, dtype=float)
    return coulomb * np.sign(qd) + viscous * qd
