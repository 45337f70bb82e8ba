"""Kinematics (Eqs. 3-5) checked against independent routes: moving positions, finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from allocator import load_robot
from robotgen import random_description


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _wheel_centre_world(robot, k, pose0, twist, phi0, phidot, t):
    """World position of wheel k's centre at time t under a constant body twist (exact rigid motion)."""
    vx, vy, w = twist
    x0, y0, th0 = pose0
    if abs(w) > 1e-12:
        M = np.array([[np.sin(w * t), -(1 - np.cos(w * t))], [1 - np.cos(w * t), np.sin(w * t)]]) / w
    else:
        M = np.eye(2) * t
    P = np.array([x0, y0]) + _rot(th0) @ M @ np.array([vx, vy])
    th = th0 + w * t
    phi = phi0 + phidot * t
    local = np.array([robot.x[k], robot.y[k]]) - robot.offset[k] * np.array([np.cos(phi), np.sin(phi)])
    return P + _rot(th) @ local, th + phi


@pytest.mark.parametrize("seed", range(25))
def test_no_slip_from_moving_positions(seed):
    """Move the rigid platform and the wheel centre by a tiny step (positions, not the formula): the wheel
    centre's velocity has no lateral part and a rolling part r * rhodot from C."""
    rng = np.random.default_rng(seed)
    robot = load_robot(random_description(rng))
    steering = rng.uniform(-np.pi, np.pi, robot.n)
    twist = rng.normal(size=3) * np.array([0.5, 0.5, 1.0])
    pose0 = rng.normal(size=3)
    qd = robot.constraint_matrix(steering) @ twist
    h = 1e-6  # truncation O(h^2 b phidot^3) and round-off O(eps/h) both ~1e-10
    for k in range(robot.n):
        rhodot, phidot = qd[2 * k], qd[2 * k + 1]
        p_plus, heading = _wheel_centre_world(robot, k, pose0, twist, steering[k], phidot, h)
        p_minus, _ = _wheel_centre_world(robot, k, pose0, twist, steering[k], phidot, -h)
        v = (p_plus - p_minus) / (2 * h)
        heading0 = pose0[2] + steering[k]
        e = np.array([np.cos(heading0), np.sin(heading0)])
        n = np.array([-np.sin(heading0), np.cos(heading0)])
        scale = 1.0 + np.linalg.norm(v)
        assert abs(n @ v) < 1e-7 * scale, "lateral slip"
        assert abs(e @ v - robot.radius[k] * rhodot) < 1e-7 * scale, "rolling speed"


@pytest.mark.parametrize("seed", range(10))
def test_cdot_matches_finite_differences(seed):
    rng = np.random.default_rng(100 + seed)
    robot = load_robot(random_description(rng))
    phi = rng.uniform(-np.pi, np.pi, robot.n)
    rate = rng.normal(size=robot.n)
    h = 1e-6
    fd = (robot.constraint_matrix(phi + h * rate) - robot.constraint_matrix(phi - h * rate)) / (2 * h)
    np.testing.assert_allclose(robot.constraint_matrix_dot(phi, rate), fd, atol=1e-7)


def test_constraint_matrix_hand_derived_case(paper_robot):
    """Wheel 1 at (0.25, 0.25) pointing forward (phi = 0): pure forward motion rolls it at v/r and does
    not steer; pure rotation about the centre rolls it at -0.25 w / r and steers it at (0.25/b - 1) w."""
    C = paper_robot.constraint_matrix([0.0, 0.0, 0.0, 0.0])
    r, b = 0.05, 0.046
    np.testing.assert_allclose(C[0], [1 / r, 0.0, -0.25 / r])
    np.testing.assert_allclose(C[1], [0.0, 1 / b, 0.25 / b - 1.0])
    # sideways motion to the left makes a forward-pointing trailing caster swing (counter-clockwise)
    assert C[1, 1] > 0


def test_statics_is_dual_of_kinematics(paper_robot):
    """tau^T qdot = F^T xdot for every twist when C^T tau = F (docs/spec.md section 1)."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        phi = rng.uniform(-np.pi, np.pi, 4)
        C = paper_robot.constraint_matrix(phi)
        tau = rng.normal(size=8)
        twist = rng.normal(size=3)
        assert np.isclose(tau @ (C @ twist), (C.T @ tau) @ twist)


@pytest.mark.parametrize("seed", range(5))
def test_odometry_recovers_the_twist(seed):
    rng = np.random.default_rng(200 + seed)
    robot = load_robot(random_description(rng))
    phi = rng.uniform(-np.pi, np.pi, robot.n)
    twist = rng.normal(size=3)
    qd = robot.joint_velocity(phi, twist) + 1e-9 * rng.normal(size=robot.m)
    np.testing.assert_allclose(robot.odometry(phi, qd), twist, atol=1e-6)


def test_rank_three_for_distinct_contact_points(paper_robot):
    rng = np.random.default_rng(3)
    for _ in range(50):
        C = paper_robot.constraint_matrix(rng.uniform(-np.pi, np.pi, 4))
        assert np.linalg.matrix_rank(C) == 3
