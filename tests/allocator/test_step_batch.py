"""Allocator.step_batch (docs/spec.md section 9, issue 29): N independent states in, arrays out."""

from __future__ import annotations

import numpy as np
import pytest

from allocator import AllocationInputError, Allocator, BatchResult, load_robot
from allocator.kinematics import constraint_matrix
from robotgen import random_description


def _states(robot, N, seed=0, beyond_every=7):
    rng = np.random.default_rng(seed)
    phi = rng.uniform(-np.pi, np.pi, (N, robot.n))
    F = rng.normal(size=(N, 3)) * [30, 30, 8]
    F[::beyond_every] *= 40  # beyond reach: saturated
    qd = rng.normal(size=(N, robot.m)) * 2
    return phi, F, qd


def test_constraint_matrices_of_a_batch_are_eq_4_state_by_state():
    robot = load_robot(random_description(np.random.default_rng(4), 5))
    phi = np.random.default_rng(1).uniform(-4, 4, (6, 5))
    Cs = robot.constraint_matrices_of(phi)
    for k in range(6):
        np.testing.assert_allclose(Cs[k], constraint_matrix(robot.x, robot.y, robot.radius, robot.offset, phi[k]),
                                   atol=1e-12)


@pytest.mark.parametrize("backend,criterion", [("dual", "energy"), ("dual", "energy_zone"), ("daqp", "energy"),
                                               ("dual", "min_norm")])
def test_each_state_gets_the_answer_step_gives_it_alone(backend, criterion):
    """Every row equals a fresh Allocator's step on that state (torques 1e-8 N m, same status, objective,
    unallocated wrench), whatever came before it in the batch; the arrays have the spec's shapes, and the residual
    and the unallocated wrench are F - C^T tau computed here from Eq. 4's C."""
    robot = load_robot("paper-4pcw")
    phi, F, qd = _states(robot, 40)
    b = Allocator(robot, criterion, backend).step_batch(phi, F, qd)
    assert isinstance(b, BatchResult) and len(b) == 40
    assert b.torques.shape == (40, 8) and b.joint_saturation.shape == (40, 8) and b.unallocated_wrench.shape == (40, 3)
    assert b.status.shape == b.objective.shape == b.wrench_residual.shape == (40,)
    assert {"optimal", "saturated"} == set(b.status)
    for k in range(40):
        r = Allocator(robot, criterion, backend).step(phi[k], F[k], qd[k])
        assert b.status[k] == r.status
        assert b.certified[k] == r.certified  # the certificate of docs/solvers.md on every row
        if r.certified:
            assert 0 <= b.optimality_gap[k] <= 1e-6 * max(1.0, abs(r.objective))
        np.testing.assert_allclose(b.torques[k], r.torques, atol=1e-8)
        assert b.objective[k] == pytest.approx(r.objective, rel=1e-9, abs=1e-9)
        np.testing.assert_array_equal(b.joint_saturation[k], r.joint_saturation)
        miss = F[k] - constraint_matrix(robot.x, robot.y, robot.radius, robot.offset, phi[k]).T @ b.torques[k]
        assert b.wrench_residual[k] == pytest.approx(np.abs(miss).max(), abs=1e-9)
        if r.status == "saturated":
            np.testing.assert_allclose(b.unallocated_wrench[k], miss, atol=1e-6)
        else:
            assert not b.unallocated_wrench[k].any()


def test_the_order_of_the_states_does_not_change_their_answers():
    robot = load_robot("paper-4pcw")
    phi, F, qd = _states(robot, 30, seed=2)
    alloc = Allocator(robot, "energy", "dual")
    a = alloc.step_batch(phi, F, qd)
    order = np.random.default_rng(0).permutation(30)
    b = alloc.step_batch(phi[order], F[order], qd[order])
    np.testing.assert_allclose(b.torques, a.torques[order], atol=1e-9)


def test_twist_failed_joints_and_an_empty_batch():
    robot = load_robot("paper-4pcw")
    phi, F, _ = _states(robot, 12, seed=3)
    twist = np.random.default_rng(5).normal(size=(12, 3))
    alloc = Allocator(robot, "energy", "dual", failed_joints=[2])
    b = alloc.step_batch(phi, F, twist=twist)
    assert np.all(b.torques[:, 2] == 0.0)
    for k in (0, 5):
        r = Allocator(robot, "energy", "dual", failed_joints=[2]).step(phi[k], F[k], twist=twist[k])
        np.testing.assert_allclose(b.torques[k], r.torques, atol=1e-8)
    empty = alloc.step_batch(np.zeros((0, 4)), np.zeros((0, 3)))
    assert len(empty) == 0 and empty.torques.shape == (0, 8)


@pytest.mark.parametrize("args,field", [
    ((np.zeros((3, 5)), np.zeros((3, 3))), "steering"),
    ((np.zeros((3, 4)), np.zeros((2, 3))), "wrench"),
    ((np.zeros((3, 4)), [[0, 0, 0], [0, np.nan, 0], [0, 0, 0]]), "wrench[1][1]"),
    ((np.zeros((3, 4)), np.zeros((3, 3)), np.full((3, 8), 2e6)), "joint_velocity[0][0]"),
])
def test_bad_batches_are_refused_naming_the_entry(args, field):
    with pytest.raises(AllocationInputError) as e:
        Allocator("paper-4pcw", "energy", "dual").step_batch(*args)
    assert e.value.field == field


@pytest.mark.parametrize("backend", ["dual", "osqp"])
def test_each_rows_power_is_eq_14_at_its_torques(backend):
    """BatchResult.power (output, loss, total) per row: Eq. 14 written here from docs/spec.md section 3
    (sum [tau qd]+, sum kappa_a |tau| + kappa_b tau^2) at the row's torques, and the power `step` reports for
    that state; None without joint velocities."""
    robot = load_robot("paper-4pcw")
    phi, F, qd = _states(robot, 12, seed=5)
    b = Allocator(robot, "energy", backend).step_batch(phi, F, qd)
    assert b.power is not None and b.power.shape == (12, 3)
    for k in range(12):
        tau = b.torques[k]
        out = np.maximum(tau * qd[k], 0.0).sum()
        loss = (robot.kappa_a * np.abs(tau) + robot.kappa_b * tau ** 2).sum()
        np.testing.assert_allclose(b.power[k], [out, loss, out + loss], rtol=1e-12, atol=1e-12)
        r = Allocator(robot, "energy", backend).step(phi[k], F[k], qd[k])
        np.testing.assert_allclose(b.power[k], [r.power.output, r.power.loss, r.power.total], rtol=1e-6, atol=1e-6)
    assert Allocator(robot, "energy", backend).step_batch(phi, F).power is None
