"""Schemes 1 and 2 (Eqs. 28-29) and the weighted minimum norm: against a hand-derived case, the paper's
literal pseudo-inverse formulas, and scipy's constrained minimisation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from allocator import load_robot
from allocator.schemes import contact_scaling, scheme1, scheme2, weighted_min_norm
from robotgen import random_description

# C^T tau = F reads tau1 + tau2 = F1, tau3 + tau4 = F2, tau5 + tau6 = F3: decoupled pairs.
PAIRS = np.array([[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]], dtype=float)


def test_scheme1_hand_derived():
    """min tau1^2 + tau2^2 with tau1 + tau2 = F1 splits F1 evenly (and so on for each pair)."""
    F = np.array([3.0, -1.0, 0.5])
    np.testing.assert_allclose(scheme1(PAIRS, F), [1.5, 1.5, -0.5, -0.5, 0.25, 0.25], atol=1e-14)


def test_scheme2_hand_derived():
    """min (tau1/b1)^2 + (tau2/b2)^2 with tau1 + tau2 = F1: Lagrange gives tau_j = F1 b_j^2 / (b1^2 + b2^2)."""
    F = np.array([3.0, -1.0, 0.5])
    B = np.array([1.0, 2.0, 0.5, 0.5, 3.0, 1.0])
    expect = [3 * 1 / 5, 3 * 4 / 5, -0.5, -0.5, 0.5 * 9 / 10, 0.5 * 1 / 10]
    np.testing.assert_allclose(scheme2(PAIRS, F, B), expect, atol=1e-14)


def test_weighted_min_norm_hand_derived():
    """min w1 tau1^2 + w2 tau2^2 with tau1 + tau2 = F1: tau_j = F1 (1/w_j) / (1/w1 + 1/w2)."""
    F = np.array([2.0, 0.0, 1.0])
    w = np.array([1.0, 3.0, 1.0, 1.0, 2.0, 2.0])
    np.testing.assert_allclose(weighted_min_norm(PAIRS, F, w), [1.5, 0.5, 0.0, 0.0, 0.5, 0.5], atol=1e-14)


@pytest.fixture(scope="module")
def robot():
    return load_robot("paper-4pcw")


def _case(seed, robot):
    rng = np.random.default_rng(seed)
    return robot.constraint_matrix(rng.uniform(-np.pi, np.pi, robot.n)), rng.normal(size=3) * [20, 20, 5]


@pytest.mark.parametrize("seed", range(10))
def test_schemes_are_the_papers_pseudo_inverse_formulas(robot, seed):
    """Eq. 28: tau = ((B^-1 A)_LPI)^T F with A = B C (so B^-1 A = C); Eq. 29: tau = B^T (A_LPI)^T F."""
    C, F = _case(seed, robot)
    B = contact_scaling(robot)
    A = B[:, None] * C
    np.testing.assert_allclose(scheme1(C, F), np.linalg.pinv(np.diag(1 / B) @ A).T @ F, atol=1e-10)
    np.testing.assert_allclose(scheme2(C, F, B), np.diag(B).T @ np.linalg.pinv(A).T @ F, atol=1e-10)
    np.testing.assert_allclose(B, np.tile([0.05, 0.046], 4))


@pytest.mark.parametrize("seed", range(6))
def test_schemes_against_scipy_minimisation(robot, seed):
    """Each scheme is the minimiser of its quadratic on C^T tau = F (SLSQP from a far-away start)."""
    C, F = _case(seed, robot)
    B = contact_scaling(robot)
    w = np.random.default_rng(seed).uniform(0.2, 5.0, robot.m)
    cons = [{"type": "eq", "fun": lambda t: C.T @ t - F, "jac": lambda t: C.T}]
    cases = [(scheme1(C, F), np.ones(robot.m)), (scheme2(C, F, B), 1 / B**2), (weighted_min_norm(C, F, w), w)]
    for tau, weights in cases:
        res = minimize(lambda t: np.sum(weights * t * t), np.full(robot.m, 3.0),
                       jac=lambda t: 2 * weights * t, constraints=cons, method="SLSQP",
                       options={"ftol": 1e-14, "maxiter": 500})
        assert res.success
        np.testing.assert_allclose(tau, res.x, atol=1e-6 * (1 + np.max(np.abs(tau))))
        np.testing.assert_allclose(C.T @ tau, F, atol=1e-10)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.floats(0.01, 100.0))
def test_scheme2_with_uniform_contact_scaling_is_scheme1(seed, c):
    rng = np.random.default_rng(seed)
    robot = load_robot(random_description(rng, massless=True))
    C = robot.constraint_matrix(rng.uniform(-np.pi, np.pi, robot.n))
    F = rng.normal(size=3)
    np.testing.assert_allclose(scheme2(C, F, np.full(robot.m, c)), scheme1(C, F), atol=1e-9)
    np.testing.assert_allclose(C.T @ scheme2(C, F, robot.lever), F, atol=1e-9)


def test_schemes_ignore_the_limits(robot):
    """docs/spec.md: neither scheme respects the limits: a large wrench gives torques beyond them."""
    C = robot.constraint_matrix(np.zeros(robot.n))
    lo, up = robot.torque_limits(None)
    tau = scheme1(C, np.array([1000.0, 0.0, 0.0]))
    assert np.any(tau > up)
    np.testing.assert_allclose(tau[0::2], 1000.0 / 4 * 0.05)  # each rolling joint carries F / 4 times r
