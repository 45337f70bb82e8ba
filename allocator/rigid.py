"""Rigid-body dynamics of the platform and every PCW's bodies under the no-slip constraints (docs/spec.md section 9,
`dynamics = "rigid"`; derivation in docs/model.md, "Rigid-body dynamics").

Kane's method with the platform twist u = (v_x, v_y, omega) (body frame, at the reference point) as the
generalised speeds. Every body's velocity is linear in u given the steering angles, V_b = J_b(phi) u, because
the joint rates are q_dot = C(phi) u (Eq. 5). The joint torques' generalised force is C^T tau = F (they do
power tau^T q_dot = F^T u); the ground's no-slip forces do no work and gravity none in the plane. So

    F = sum_b J_b^T M_b (J_b u_dot + beta_b) = Lambda(phi) u_dot + mu(phi, u),

with u_dot the time derivative of the body-frame twist (what the rest of the project calls x_ddot) and beta_b
the body's acceleration at u_dot = 0 (frame rotation, centripetal terms and the steering's Cdot u). One
function per body term:

- platform_terms: the platform, mass at its mass centre, yaw inertia (Eq. 9, allocator.dynamics);
- caster_link_terms: each caster link's mass at its own mass centre, which moves with the caster in every
  direction, and its yaw inertia on the caster's absolute yaw rate Omega_i = omega + phi_dot_i;
- wheel_terms: each wheel's mass at its centre, its yaw inertia on Omega_i and its axle inertia on rho_dot_i;
- rotor_terms: the rotor inertias on the joint rates rho_dot_i and phi_dot_i.

A point rigidly on caster i at d (platform frame, from the steering axis p_i) moves at
    V = v + omega z x p_i + Omega_i z x d,
and accelerates (in the world, expressed in the platform frame) at
    A = J u_dot + omega z x v - omega^2 p_i - Omega_i^2 d + (Cdot_s,i u) z x d,
where J = [I | z x p_i] + (z x d)(e_3 + C_s,i)^T and C_s,i is the steering row of C_i.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import dynamics, kinematics
from .bodies import Bodies, caster_com_offset, wheel_centre_offset

Terms = tuple[np.ndarray, np.ndarray]  # (Lambda (3, 3), mu (3,)) of one body term


@dataclass(frozen=True)
class CasterMotion:
    """What every body term needs of one state, per wheel: the constraint blocks C_i (n, 2, 3), Cdot_i u (n, 2),
    the casters' absolute yaw rates Omega_i = (e_3 + C_s,i) u (n,) and their Jacobian (n, 3)."""

    x: np.ndarray
    y: np.ndarray
    steering: np.ndarray
    twist: np.ndarray
    C: np.ndarray
    Cdot_twist: np.ndarray
    yaw_jacobian: np.ndarray
    yaw_rate: np.ndarray


def caster_motion(x: np.ndarray, y: np.ndarray, radius: np.ndarray, offset: np.ndarray, steering: np.ndarray,
                  twist: np.ndarray) -> CasterMotion:
    """The state's CasterMotion: C_i (Eq. 4), phi_dot = C_s u, Cdot_i u = (dC_i/dphi_i) phi_dot_i u."""
    C = kinematics.wheel_constraint_blocks(x, y, radius, offset, steering)
    phidot = C[:, 1, :] @ twist
    dC = kinematics.constraint_matrix_derivative(x, y, radius, offset, steering)
    yaw_jacobian = C[:, 1, :] + np.array([0.0, 0.0, 1.0])
    return CasterMotion(x, y, steering, twist, C, (dC @ twist) * phidot[:, None], yaw_jacobian,
                        yaw_jacobian @ twist)


def caster_point_jacobian(motion: CasterMotion, d: np.ndarray) -> np.ndarray:
    """J of points rigidly on the casters at d (n, 2) from the steering axes: V = J u, shape (n, 2, 3)."""
    n = len(motion.x)
    J = np.zeros((n, 2, 3))
    J[:, 0, 0] = J[:, 1, 1] = 1.0
    J[:, 0, 2], J[:, 1, 2] = -motion.y, motion.x
    z_d = np.column_stack([-d[:, 1], d[:, 0]])
    return J + z_d[:, :, None] * motion.yaw_jacobian[:, None, :]


def caster_point_bias(motion: CasterMotion, d: np.ndarray) -> np.ndarray:
    """The acceleration of those points at u_dot = 0: omega z x v - omega^2 p - Omega^2 d + (Cdot_s u) z x d,
    shape (n, 2)."""
    vx, vy, w = motion.twist
    p = np.column_stack([motion.x, motion.y])
    z_d = np.column_stack([-d[:, 1], d[:, 0]])
    return (w * np.array([-vy, vx]) - w * w * p - (motion.yaw_rate**2)[:, None] * d
            + motion.Cdot_twist[:, 1:2] * z_d)


def point_masses_terms(motion: CasterMotion, mass: np.ndarray, d: np.ndarray) -> Terms:
    """Point masses m_i on the casters at d_i: Lambda = sum m J^T J, mu = sum m J^T beta."""
    J = caster_point_jacobian(motion, d).reshape(-1, 3)  # the 2n rows of every point's J
    mJ = np.repeat(mass, 2)[:, None] * J
    return mJ.T @ J, mJ.T @ caster_point_bias(motion, d).reshape(-1)


def yaw_terms(motion: CasterMotion, inertia: np.ndarray) -> Terms:
    """Yaw inertias I_i on the casters' absolute yaw rates Omega_i = J_Omega u:
    Lambda = sum I J_Omega^T J_Omega, mu = sum I J_Omega (Cdot_s u)."""
    JO = motion.yaw_jacobian
    return ((inertia[:, None] * JO).T @ JO, JO.T @ (inertia * motion.Cdot_twist[:, 1]))


def joint_rate_terms(motion: CasterMotion, inertia: np.ndarray, joint: int) -> Terms:
    """Inertias I_i on the joint rates q_dot = C_j u (joint 0: rolling, 1: steering):
    Lambda = sum I C_j^T C_j, mu = sum I C_j (Cdot_j u) (the paper's Eqs. 10-12 for one joint)."""
    Cj = motion.C[:, joint, :]
    return ((inertia[:, None] * Cj).T @ Cj, Cj.T @ (inertia * motion.Cdot_twist[:, joint]))


def platform_terms(mass: float, inertia: float, com: tuple[float, float], twist: np.ndarray) -> Terms:
    """The platform: mass at its mass centre com, yaw inertia about it (Eq. 9)."""
    c = np.asarray(com, dtype=float)
    return dynamics.platform_mass_matrix(mass, inertia, c), dynamics.platform_bias_wrench(mass, c, twist)


def caster_link_terms(motion: CasterMotion, bodies: Bodies) -> Terms:
    """The caster links: mass at the link's mass centre (along, across) in the caster frame, yaw inertia about
    it on Omega_i."""
    L1, m1 = point_masses_terms(motion, bodies.caster_mass, caster_com_offset(bodies, motion.steering))
    L2, m2 = yaw_terms(motion, bodies.caster_yaw_inertia)
    return L1 + L2, m1 + m2


def wheel_terms(motion: CasterMotion, bodies: Bodies, offset: np.ndarray) -> Terms:
    """The wheels: mass at the wheel centre p_i - b_i e_i, yaw inertia on Omega_i, axle inertia on rho_dot_i.
    (The axle's spin turning with the caster is a gyroscopic couple about a horizontal axis: the floor's
    normal forces take it; it does no work in the plane.)"""
    L1, m1 = point_masses_terms(motion, bodies.wheel_mass, wheel_centre_offset(offset, motion.steering))
    L2, m2 = yaw_terms(motion, bodies.wheel_yaw_inertia)
    L3, m3 = joint_rate_terms(motion, bodies.wheel_axle_inertia, 0)
    return L1 + L2 + L3, m1 + m2 + m3


def rotor_terms(motion: CasterMotion, bodies: Bodies) -> Terms:
    """Rotor inertias on the joint rates: rolling on rho_dot_i, steering on phi_dot_i."""
    L1, m1 = joint_rate_terms(motion, bodies.rotor_rolling, 0)
    L2, m2 = joint_rate_terms(motion, bodies.rotor_steering, 1)
    return L1 + L2, m1 + m2


def rigid_terms(x: np.ndarray, y: np.ndarray, radius: np.ndarray, offset: np.ndarray, bodies: Bodies,
                platform: tuple[float, float, tuple[float, float]], steering: np.ndarray,
                twist: np.ndarray) -> Terms:
    """(Lambda(phi), mu(phi, u)) of the whole multibody system: the sum of the four body terms.
    platform = (mass, yaw inertia about its mass centre, mass centre (x, y))."""
    twist = np.asarray(twist, dtype=float)
    motion = caster_motion(x, y, radius, offset, np.asarray(steering, dtype=float), twist)
    parts = (platform_terms(*platform, twist), caster_link_terms(motion, bodies), wheel_terms(motion, bodies, offset),
             rotor_terms(motion, bodies))
    return sum(p[0] for p in parts), sum(p[1] for p in parts)  # type: ignore[return-value]
