"""Energy model (Eqs. 14-23) and the spec's smoothing; the paper trajectory's states."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from allocator import energy as E
from allocator.trajectory import PaperTrajectory, initial_steering, platform_twist, trajectory_states


def test_joint_power_hand_computed():
    tau = np.array([2.0, -1.0])
    qd = np.array([3.0, 4.0])
    ka, kb = np.array([3.39, 2.98]), np.array([2.31, 1.40])
    # joint 1: 2.31*4 + 3.39*2 + [6]+ = 9.24 + 6.78 + 6; joint 2: 1.40 + 2.98 + [-4]+ = 4.38
    np.testing.assert_allclose(E.joint_power(tau, qd, ka, kb), [22.02, 4.38])
    p = E.power_split(tau, qd, ka, kb)
    assert p.output == pytest.approx(6.0) and p.loss == pytest.approx(16.02 + 4.38)
    assert p.total == pytest.approx(p.output + p.loss)


@pytest.mark.parametrize("delta", [0.01, 0.1, 1.0])
def test_smoothing_is_c1_convex_and_exact_outside(delta):
    x = np.linspace(-3 * delta, 3 * delta, 2001)
    for f, d1, exact in ((E.smooth_abs, E.smooth_abs_d1, np.abs), (E.smooth_pos, E.smooth_pos_d1,
                                                                   lambda y: np.maximum(y, 0))):
        v, g = f(x, delta), d1(x, delta)
        outside = np.abs(x) > delta
        np.testing.assert_allclose(v[outside], exact(x[outside]))
        # derivative matches finite differences and is continuous (no jumps at +-delta)
        fd = np.gradient(v, x)
        np.testing.assert_allclose(g[1:-1], fd[1:-1], atol=2 * (x[1] - x[0]) / delta + 1e-9)
        assert np.all(np.diff(g) >= -1e-12)  # monotone derivative: convex
        assert np.max(np.abs(np.diff(g))) < 0.01
        assert np.all(v >= exact(x) - 1e-15)  # an upper bound of the exact function
    assert E.smooth_abs(0.0, delta) == pytest.approx(delta / 2)
    assert E.smooth_pos(-delta, delta) == 0 and E.smooth_pos(delta, delta) == pytest.approx(delta)


def test_trajectory_energy_is_the_integral_of_power():
    t = np.linspace(0, 2, 201)
    tau = np.stack([np.sin(t), np.cos(t)], axis=1)
    qd = np.stack([np.ones_like(t), -np.ones_like(t)], axis=1)
    e = E.trajectory_energy(t, tau, qd, np.array([1.0, 1.0]), np.array([0.0, 0.0]))
    # output: int_0^2 [sin t]+ dt + int [-cos t]+ dt = (1 - cos 2) + (1 - sin(pi/2)... ) computed exactly:
    exact_out = (1 - np.cos(2.0)) + (2.0 - np.pi / 2 and (np.sin(2.0) - 1.0) * -1)
    exact_loss = (1 - np.cos(2.0)) + (1.0 + (1.0 - np.sin(2.0)))  # int |sin| + int |cos| on [0, 2]
    assert e.output == pytest.approx(exact_out, rel=1e-4)
    assert e.loss == pytest.approx(exact_loss, rel=1e-4)


def test_trajectory_analytic_derivatives():
    traj = PaperTrajectory(speed=1.7)
    h = 1e-5
    for t in (0.5, 10.0, 50.0):
        np.testing.assert_allclose(traj.velocity(t), (traj.pose(t + h) - traj.pose(t - h)) / (2 * h), atol=1e-9)
        np.testing.assert_allclose(traj.acceleration(t), (traj.velocity(t + h) - traj.velocity(t - h)) / (2 * h),
                                   atol=1e-9)
    assert traj.duration == pytest.approx(40 * np.pi / 1.7)
    np.testing.assert_allclose(PaperTrajectory().pose(0.0), 0.0)
    np.testing.assert_allclose(PaperTrajectory().pose(20 * np.pi)[:2], [8.0, 0.0], atol=1e-12)


def test_paper_states_sampling_and_alignment(paper_robot):
    states = trajectory_states(paper_robot)
    assert len(states) == 1257 and states.time[1] == pytest.approx(0.1)
    assert states.joint_velocity.shape == (1257, 8) and states.wrench.shape == (1257, 3)
    # initially aligned: each caster's rolling direction is its steering axis's direction of travel
    t = 0.5
    tw = platform_twist(PaperTrajectory().pose(t), PaperTrajectory().velocity(t))
    phi = initial_steering(paper_robot, PaperTrajectory())
    vp = np.stack([tw[0] - tw[2] * paper_robot.y, tw[1] + tw[2] * paper_robot.x], axis=1)
    cosang = (vp[:, 0] * np.cos(phi) + vp[:, 1] * np.sin(phi)) / np.linalg.norm(vp, axis=1)
    assert np.all(cosang > 0.999)
    # steering rates are the caster ODE's right-hand side
    np.testing.assert_allclose(states.steering_rate[100], paper_robot.steering_rates(states.steering[100],
                                                                                   states.twist[100]))


def test_caster_states_match_an_independent_integration(paper_robot):
    """The DOP853 states agree with an independent LSODA integration of the same ODE at 0.1 s samples."""
    traj = PaperTrajectory()
    states = trajectory_states(paper_robot, traj, duration=30.0)

    def rhs(t, phi):
        return paper_robot.steering_rates(phi, platform_twist(traj.pose(t), traj.velocity(t)))

    sol = solve_ivp(rhs, (0, 30.0), initial_steering(paper_robot, traj), method="LSODA", t_eval=states.time,
                    rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(states.steering, sol.y.T, atol=1e-6)
    # a fixed-step Euler integration at 0.1 s is off by far more than the integration tolerance
    phi = initial_steering(paper_robot, traj)
    for k in range(len(states.time) - 1):
        phi = phi + 0.1 * rhs(states.time[k], phi)
    assert np.max(np.abs(phi - states.steering[-1])) > 1e-4
