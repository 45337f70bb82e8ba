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

import math

import numpy as np

from .compiled import inline_kernel, kernel


def steering_axis_velocity(x: np.ndarray, y: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Velocity v_p = v + omega z x p of every steering axis, shape (n, 2), in the platform frame."""
    vx, vy, w = np.asarray(twist, dtype=float)
    return np.stack([vx - w * np.asarray(y), vy + w * np.asarray(x)], axis=-1)


def wheel_constraint_blocks(x: np.ndarray, y: np.ndarray, radius: np.ndarray, offset: np.ndarray,
                            steering: np.ndarray) -> np.ndarray:
    """The 2x3 wheel constraint matrices C_i of Eq. 4, stacked as an array of shape (n, 2, 3)."""
    return constraint_matrix(x, y, radius, offset, steering).reshape(-1, 2, 3)


def constraint_matrix(x: np.ndarray, y: np.ndarray, radius: np.ndarray, offset: np.ndarray,
                      steering: np.ndarray) -> np.ndarray:
    """Constraint matrix C (Eq. 5), shape (2n, 3): joint velocities qdot = C xdot."""
    C = np.empty((2 * len(steering), 3))
    constraint_matrix_into(wheel_geometry(x, y, radius, offset), np.array(steering, dtype=float), C)
    return C


def wheel_geometry(x: np.ndarray, y: np.ndarray, radius: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The rows (x, y, r, b) of every wheel, shape (4, n): what constraint_matrix_into reads."""
    return np.array([x, y, radius, offset], dtype=float).reshape(4, -1)


@inline_kernel
def constraint_matrix_into(geometry: np.ndarray, steering: np.ndarray, C: np.ndarray) -> None:
    """C (Eq. 5, shape (2n, 3)) at these steering angles into C, wheel by wheel (Eq. 4); geometry: the rows
    (x, y, r, b), shape (4, n). Row 2i: (c, s, x s - y c) / r; row 2i + 1: (-s, c, x c + y s) / b - (0, 0, 1)."""
    for i in range(steering.shape[0]):
        x, y, r, b = geometry[0, i], geometry[1, i], geometry[2, i], geometry[3, i]
        c, s = math.cos(steering[i]), math.sin(steering[i])
        C[2 * i, 0] = c / r
        C[2 * i, 1] = s / r
        C[2 * i, 2] = (x * s - y * c) / r
        C[2 * i + 1, 0] = -s / b
        C[2 * i + 1, 1] = c / b
        C[2 * i + 1, 2] = (x * c + y * s) / b - 1.0


@kernel
def constraint_matrices_into(geometry: np.ndarray, steering: np.ndarray, C: np.ndarray) -> None:
    """C of N states (steering (N, n)) into C (N, 2n, 3)."""
    for k in range(steering.shape[0]):
        constraint_matrix_into(geometry, steering[k], C[k])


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
