"""polish() and closest_wrench() (allocator/feasibility.py): the shared post-processing of every backend."""

from __future__ import annotations

import numpy as np

from allocator.feasibility import closest_wrench, polish


def _case(paper_robot, seed):
    rng = np.random.default_rng(seed)
    C = paper_robot.constraint_matrix(rng.uniform(-np.pi, np.pi, paper_robot.n))
    lo, up = paper_robot.torque_limits()
    tau = rng.uniform(0.5 * lo, 0.5 * up)
    return C, C.T @ tau, lo, up, tau


def test_polish_removes_a_small_wrench_error_by_the_minimum_norm_correction(paper_robot):
    for seed in range(10):
        C, F, lo, up, tau = _case(paper_robot, seed)
        noisy = tau + 1e-6 * np.random.default_rng(seed + 100).normal(size=tau.size)
        out, r = polish(C, F, lo, up, noisy)
        assert np.array_equal(r, F - C.T @ out)  # the residual it returns is the one of what it returns
        assert np.max(np.abs(r)) <= 1e-12 * (1 + np.max(np.abs(F)))
        # all joints free: one least-norm step, i.e. the projection of noisy onto C^T tau = F
        proj = noisy + C @ np.linalg.solve(C.T @ C, F - C.T @ noisy)
        np.testing.assert_allclose(out, proj, atol=1e-12)


def test_polish_clips_into_the_limits_and_corrects_on_the_free_joints(paper_robot):
    C, F, lo, up, tau = _case(paper_robot, 3)
    outside = tau.copy()
    outside[0] = up[0] + 0.2  # beyond the limit: clipped, then the others take the wrench error
    out, r = polish(C, F, lo, up, outside)
    assert np.all(out >= lo) and np.all(out <= up)
    assert out[0] == up[0]
    assert np.max(np.abs(r)) <= 1e-10


def test_closest_wrench_is_within_limits_and_exact_when_feasible(paper_robot):
    C, F, lo, up, tau = _case(paper_robot, 5)
    t, unalloc = closest_wrench(C, F, lo, up)
    assert np.max(np.abs(unalloc)) <= 1e-9
    t2, unalloc2 = closest_wrench(C, 100 * F, lo, up)  # far beyond the limits
    assert np.all(t2 >= lo) and np.all(t2 <= up)
    np.testing.assert_allclose(unalloc2, 100 * F - C.T @ t2, atol=1e-12)
    assert np.linalg.norm(unalloc2) > 1.0
