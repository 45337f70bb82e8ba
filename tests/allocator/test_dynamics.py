"""Dynamics (Eqs. 6-13) checked against power balance and world-frame Newton-Euler."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.integrate import trapezoid

from allocator import load_robot
from allocator.trajectory import PaperTrajectory, platform_acceleration, platform_twist, trajectory_states
from robotgen import random_description


def kinetic_energy(robot, steering, twist):
    return 0.5 * twist @ robot.mass_matrix(steering) @ twist


def test_power_balance_along_paper_trajectory(paper_robot):
    """F . xdot = d/dt (1/2 xdot^T Lambda xdot), the derivative taken by finite differences of the states."""
    h = 1e-4
    worst = 0.0
    centres = np.linspace(1.0, 120.0, 25)
    times = np.sort(np.concatenate([centres - h, centres, centres + h]))
    states = trajectory_states(paper_robot, PaperTrajectory(), times=times)
    for k0 in range(1, len(times), 3):
        ke = [kinetic_energy(paper_robot, states.steering[k], states.twist[k]) for k in (k0 - 1, k0 + 1)]
        dke = (ke[1] - ke[0]) / (2 * h)
        power = states.wrench[k0] @ states.twist[k0]
        scale = max(abs(power), 1e-3)
        worst = max(worst, abs(power - dke) / scale)
    assert worst <= 1e-6, worst


@dataclass(frozen=True)
class RestToRest(PaperTrajectory):
    """Like Eq. 41 but with periods 20, 10, 20/3 s: every coordinate is at rest at t = 20 pi."""

    period = np.array([20.0, 10.0, 20.0 / 3.0])

    @property
    def duration(self):
        return 20 * np.pi / self.speed


def test_work_from_rest_to_rest_is_zero(paper_robot):
    traj = RestToRest(speed=2.0)
    states = trajectory_states(paper_robot, traj, step=0.01)
    power = np.einsum("ij,ij->i", states.wrench, states.twist)
    work = trapezoid(power, states.time)
    positive = trapezoid(np.maximum(power, 0), states.time)
    assert positive > 1e-2  # it did move
    assert abs(work) < 1e-4 * positive


def test_work_equals_kinetic_energy_change(paper_robot):
    states = trajectory_states(paper_robot, PaperTrajectory(), step=0.01, duration=30.0)
    power = np.einsum("ij,ij->i", states.wrench, states.twist)
    work = trapezoid(power, states.time)
    dke = kinetic_energy(paper_robot, states.steering[-1], states.twist[-1]) - kinetic_energy(
        paper_robot, states.steering[0], states.twist[0])
    assert abs(work - dke) < 1e-4 * max(abs(dke), 1e-3)


@pytest.mark.parametrize("seed", range(8))
def test_massless_wheels_give_platform_newton_euler(seed):
    """With massless wheels F equals the platform's Newton-Euler wrench computed in the world frame and
    rotated into the platform frame, mass-centre offset included."""
    rng = np.random.default_rng(seed)
    com = rng.uniform(-0.1, 0.1, 2)
    robot = load_robot(random_description(rng, massless=True, com=com))
    m, I_c = robot.platform_mass, robot.platform_inertia
    pose = rng.normal(size=3)
    vel_w = rng.normal(size=3)
    acc_w = rng.normal(size=3)
    th, w, wdot = pose[2], vel_w[2], acc_w[2]
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    Rd = w * np.array([[-np.sin(th), -np.cos(th)], [np.cos(th), -np.sin(th)]])
    Rdd = wdot * Rd / w + w * w * np.array([[-np.cos(th), np.sin(th)], [-np.sin(th), -np.cos(th)]])
    a_c = acc_w[:2] + Rdd @ com  # world acceleration of the mass centre
    f_world = m * a_c
    rc = R @ com
    m_o = I_c * wdot + (rc[0] * f_world[1] - rc[1] * f_world[0])
    expected = np.array([*(R.T @ f_world), m_o])
    twist = platform_twist(pose, vel_w)
    acc = platform_acceleration(pose, vel_w, acc_w)
    steering = rng.uniform(-np.pi, np.pi, robot.n)
    np.testing.assert_allclose(robot.required_wrench(steering, twist, acc), expected, rtol=1e-10, atol=1e-10)


def test_platform_acceleration_is_derivative_of_platform_twist():
    traj = PaperTrajectory()
    h = 1e-5
    for t in (3.0, 40.0, 77.0):
        fd = (platform_twist(traj.pose(t + h), traj.velocity(t + h))
              - platform_twist(traj.pose(t - h), traj.velocity(t - h))) / (2 * h)
        np.testing.assert_allclose(platform_acceleration(traj.pose(t), traj.velocity(t), traj.acceleration(t)),
                                   fd, atol=1e-8)


def test_mass_matrix_is_symmetric_positive_definite(paper_robot):
    rng = np.random.default_rng(1)
    for _ in range(20):
        L = paper_robot.mass_matrix(rng.uniform(-np.pi, np.pi, 4))
        np.testing.assert_allclose(L, L.T)
        assert np.all(np.linalg.eigvalsh(L) > 0)
    # translational inertia of the whole 72 kg robot at least (wheel masses move with their centres)
    L = paper_robot.mass_matrix([0.0, 0.0, 0.0, 0.0])
    assert L[0, 0] >= 72.0


def test_joint_friction_enters_the_allocated_wrench():
    desc = {"wheels": [{"x": 0.3, "y": 0.2, "radius": 0.05, "offset": 0.04},
                       {"x": -0.3, "y": -0.2, "radius": 0.05, "offset": 0.04}],
            "platform": {"mass": 30.0}, "friction": {"rolling_coulomb": 0.1, "rolling_viscous": 0.01}}
    robot = load_robot(desc)
    qd = np.array([2.0, 0.0, -3.0, 0.0])
    np.testing.assert_allclose(robot.joint_friction(qd), [0.1 + 0.02, 0, -0.1 - 0.03, 0])
