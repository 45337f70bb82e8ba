"""The `newton` backend: Newton's method in the null space of C^T with gpm's box-safe line search."""

from __future__ import annotations

import numpy as np
import pytest
from test_gpm import bfgs_reference, check_point, random_case

from allocator import allocate, load_robot
from allocator.interface import build_problem, make_options, solve_with
from allocator.schemes import weighted_min_norm
from solvers import gpm, newton
from solvers.newton import newton_direction


@pytest.fixture(scope="module")
def robot():
    return load_robot("paper-4pcw")


@pytest.mark.parametrize("seed", range(5))
def test_quadratic_criterion_in_one_step(robot, seed):
    """min_norm is quadratic: one Newton step from any start lands on the closed form W^-1 C (C^T W^-1 C)^-1 F."""
    steering, wrench, qd = random_case(seed, robot, scale=0.5)
    w = np.random.default_rng(seed).uniform(0.5, 3.0, robot.m)
    res = allocate(robot, steering, wrench, qd, "min_norm", "newton", start="all_ones", weights=w,
                   tolerance=1e-10)
    assert res.iterations == 1
    np.testing.assert_allclose(res.torques, weighted_min_norm(robot.constraint_matrix(steering), wrench, w),
                               atol=1e-10)


@pytest.mark.parametrize("criterion", ("paper", "energy_zone", "energy", "feasible_zone"))
def test_far_fewer_iterations_than_gpm(robot, criterion):
    its = {"gpm": [], "newton": []}
    for seed in range(4):
        steering, wrench, qd = random_case(seed, robot)
        for b in its:
            extra = {"preconditioner": "none"} if b == "gpm" else {}  # the paper's plain steepest descent
            res = allocate(robot, steering, wrench, qd, criterion, b, start="all_ones", tolerance=1e-8,
                           max_iterations=20000, **extra)
            check_point(robot, res, steering, wrench, 1e-8, strict=criterion != "energy")
            its[b].append(res.iterations)
    assert max(its["newton"]) <= 30
    # feasible_zone alone is well conditioned in the null space (no smoothing zone): gpm is quick there too
    factor = 2 if criterion == "feasible_zone" else 5
    assert np.mean(its["newton"]) * factor <= np.mean(its["gpm"]), its


@pytest.mark.parametrize("seed", range(4))
def test_optimum_near_the_limits(robot, seed):
    """A wrench that needs most of the limits: the barrier optimum is near the boundary, strictly inside."""
    rng = np.random.default_rng(50 + seed)
    steering = rng.uniform(-np.pi, np.pi, robot.n)
    lo, up = robot.torque_limits(None)
    C = robot.constraint_matrix(steering)
    # the wrench of torques at 97% of the limits with random signs: reachable, but barely
    wrench = C.T @ (0.97 * np.where(rng.uniform(size=robot.m) > 0.5, up, lo))
    for criterion in ("feasible_zone", "paper", "energy_zone"):
        res = allocate(robot, steering, wrench, None, criterion, "newton", tolerance=1e-8)
        check_point(robot, res, steering, wrench, 1e-8, strict=True)
        _, ref = bfgs_reference(build_problem(robot, steering, wrench, None, criterion))
        assert res.objective <= ref * (1 + 1e-6), (criterion, res.objective, ref)


def test_direction_descends_on_an_indefinite_model():
    """paper is nonconvex: with negative curvature in the null space, d must still be a descent direction."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        Z = np.linalg.qr(rng.normal(size=(8, 5)))[0]
        g = rng.normal(size=8)
        h = rng.normal(size=8) * 3.0  # indefinite diagonal Hessian
        d, k0 = newton_direction(Z, g, h, Z @ (Z.T @ g))
        assert float(g @ d) < 0
        np.testing.assert_allclose(Z @ (Z.T @ d), d, atol=1e-12)  # stays in the null space
        assert k0 == 1.0


def test_direction_is_the_newton_step_for_a_positive_model():
    rng = np.random.default_rng(1)
    Z = np.linalg.qr(rng.normal(size=(8, 5)))[0]
    g = rng.normal(size=8)
    h = rng.uniform(0.5, 4.0, size=8)
    d, _ = newton_direction(Z, g, h, Z @ (Z.T @ g))
    # KKT system of min g.d + d.Hd/2 s.t. d in span(Z): the reduced gradient of the model vanishes
    np.testing.assert_allclose(Z.T @ (g + h * d), 0.0, atol=1e-12)


def test_warm_start_one_step_on_the_trajectory(robot):
    """Along the trajectory the previous optimum projected (Eq. 40) is nearly optimal: newton needs <= 3."""
    from allocator.trajectory import trajectory_states

    states = trajectory_states(robot, duration=12.0)
    B = newton.create()
    prev, its = None, []
    for k in range(60, 110):
        p = build_problem(robot, states.steering[k], states.wrench[k], states.joint_velocity[k], "paper",
                          warm_start=prev, options=make_options(tolerance=1e-10))
        res = solve_with(B, "newton", p)
        check_point(robot, res, states.steering[k], states.wrench[k], 1e-10,
                    *robot.torque_limits(states.joint_velocity[k]), strict=True)
        its.append(res.iterations)
        prev = res.torques
    assert max(its[1:]) <= 3, its


def test_time_limit_stops_with_a_message(robot):
    steering, wrench, qd = random_case(0, robot)
    res = allocate(robot, steering, wrench, qd, "paper", "gpm", start="all_ones", tolerance=1e-14,
                   max_iterations=10**6, time_limit=1e-4)
    assert "time limit" in res.message
    assert res.iterations < 10**6


def test_each_allocator_owns_its_backend(robot):
    """Every Allocator creates its own backend instance (no lock, no sharing through the robot)."""
    from allocator import Allocator
    a, b = Allocator(robot, backend="newton"), Allocator(robot, backend="newton")
    g = Allocator(robot, backend="gpm")
    assert isinstance(a._backend, newton.NewtonBackend) and isinstance(g._backend, gpm.GPMBackend)
    assert a._backend is not b._backend
    assert not hasattr(a._backend, "lock") and not hasattr(robot, "workspace")
