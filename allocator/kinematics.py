"""Kinematics of a robot with n powered caster wheels (paper Sec. 2.1, Eqs. 3-5).

Convention (docs/spec.md section 1): platform frame x forward, y left, z up; the steering axis of wheel i is at
p_i = (x_i, y_i); the steering angle phi_i runs counter-clockwise from +x to the rolling direction
e_i = (cos phi_i, sin phi_i); the wheel trails its axis, its centre (and contact point) is at p_i - b_i e_i.
Joints per wheel: rolling rho_i, then steering phi_i.

Derivation of C_i (replaces the paper's Eq. 3, see docs/model.md). With the twist (v, omega) at the
reference point, the steering axis moves at v_p = v + omega z x p. The wheel centre is at p - b e, and e turns
at the absolute rate omega + phidot, so its velocity is v_c = v_p - b (omega + phidot) n with
n = (-sin phi, cos phi). Rolling without slip, e . v_c = r rhodot, and no lateral slip, n . v_c = 0, give

    rhodot = (e . v_p) / r,        phidot = (n . v_p) / b - omega.
"""

from __future__ import annotations

import numpy as np


def steering_axis_velocity(x: np.ndarray, y: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Velocity v_p = v + omega z x p of every steering axis, shape (n, 2), in the platform frame."""
    vx, vy, w = np.asarray(twist, dtype=float)
    return np.stack([vx - w * np.asarray(y), vy + w * np.asarray(x)], axis=-1)


def wheel_constraint_blocks(x: np.ndarray, y: np.ndarray, radius: np.ndarray, offset: np.ndarray,
                            steering: np.ndarray) -> np.ndarray:
    """The 2x3 wheel constraint matrices C_i of Eq. 4, stacked as an array of shape (n, 2, 3)."""
    c, s = np.cos(steering), np.sin(steering)
    blocks = np.empty((c.shape[0], 2, 3))
    blocks[:, 0, 0] = c / radius
    blocks[:, 0, 1] = s / radius
    blocks[:, 0, 2] = (x * s - y * c) / radius
    blocks[:, 1, 0] = -s / offset
    blocks[:, 1, 1] = c / offset
    blocks[:, 1, 2] = (x * c + y * s) / offset - 1.0
    return blocks


def constraint_matrix(x: np.ndarray, y: np.ndarray, radius: np.ndarray, offset: np.ndarray,
                      steering: np.ndarray) -> np.ndarray:
    """Constraint matrix C (Eq. 5), shape (2n, 3): joint velocities qdot = C xdot."""
    return wheel_constraint_blocks(x, y, radius, offset, steering).reshape(-1, 3)


def constraint_matrix_linear_map(x: np.ndarray, y: np.ndarray, radius: np.ndarray,
                                 offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 4 written as linear in (cos phi, sin phi): vec(C) = K @ [cos phi; sin phi] + k0, shape (6n, 2n) and
    (6n,), for a robot built once and a C evaluated every control step with one product.

    Row 0 of C_i: (c, s, x s - y c) / r; row 1: (-s, c, x c + y s) / b - (0, 0, 1)."""
    x, y, r, b = (np.asarray(v, dtype=float) for v in (x, y, radius, offset))
    n = x.shape[0]
    K = np.zeros((n, 2, 3, 2 * n))
    k0 = np.zeros((n, 2, 3))
    i = np.arange(n)
    c, s = i, n + i  # columns of cos phi_i and sin phi_i
    K[i, 0, 0, c] = 1 / r
    K[i, 0, 1, s] = 1 / r
    K[i, 0, 2, s], K[i, 0, 2, c] = x / r, -y / r
    K[i, 1, 0, s] = -1 / b
    K[i, 1, 1, c] = 1 / b
    K[i, 1, 2, c], K[i, 1, 2, s] = x / b, y / b
    k0[:, 1, 2] = -1.0
    return K.reshape(6 * n, 2 * n), k0.reshape(6 * n)


def constraint_matrix_derivative(x: np.ndarray, y: np.ndarray, radius: np.ndarray, offset: np.ndarray,
                                 steering: np.ndarray) -> np.ndarray:
    """Partial derivative dC_i/dphi_i of each wheel block, shape (n, 2, 3)."""
    c, s = np.cos(steering), np.sin(steering)
    d = np.empty((c.shape[0], 2, 3))
    d[:, 0, 0] = -s / radius
    d[:, 0, 1] = c / radius
    d[:, 0, 2] = (x * c + y * s) / radius
    d[:, 1, 0] = -c / offset
    d[:, 1, 1] = -s / offset
    d[:, 1, 2] = (-x * s + y * c) / offset
    return d


def constraint_matrix_dot(x: np.ndarray, y: np.ndarray, radius: np.ndarray, offset: np.ndarray, steering: np.ndarray,
                          steering_rate: np.ndarray) -> np.ndarray:
    """Time derivative Cdot of the constraint matrix given the steering rates, shape (2n, 3)."""
    d = constraint_matrix_derivative(x, y, radius, offset, steering)
    return (d * np.asarray(steering_rate, dtype=float)[:, None, None]).reshape(-1, 3)


def steering_rates(x: np.ndarray, y: np.ndarray, offset: np.ndarray, steering: np.ndarray,
                   twist: np.ndarray) -> np.ndarray:
    """Caster rates phidot_i = (n_i . v_p,i) / b_i - omega: the steering rows of Eq. 4 (the caster ODE)."""
    vp = steering_axis_velocity(x, y, twist)
    n_x, n_y = -np.sin(steering), np.cos(steering)
    return (n_x * vp[:, 0] + n_y * vp[:, 1]) / offset - float(twist[2])


def odometry(C: np.ndarray, joint_velocity: np.ndarray) -> np.ndarray:
    """Least-squares twist from measured joint velocities: argmin ||C xdot - qdot||."""
    twist, *_ = np.linalg.lstsq(C, np.asarray(joint_velocity, dtype=float), rcond=None)
    return twist
