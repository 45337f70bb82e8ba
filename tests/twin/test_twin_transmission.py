"""A coupled caster robot driven through its transmission in MuJoCo (issue 30): each motor on a fixed tendon
whose coefficients are its row of G. MuJoCo's own transmission of tendon forces to the joints gives
G^T tau_m, its tendon rates G q_dot, and the allocated motor torques deliver the acceleration they were
allocated for, as a direct robot's joint torques do (tests/twin/test_twin_forward.py)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from twinhelp import random_drive, random_robot  # noqa: E402

from allocator import Allocator, load_robot  # noqa: E402
from twin.engine import Twin  # noqa: E402
from twin.mjcf import ContactSettings  # noqa: E402

COUPLED = {"kind": "coupled", "coupling": 0.8, "rolling_ratio": 10.0, "steering_ratio": 14.0}
G2 = np.array([[10.0, 8.0], [0.0, 14.0]])  # COUPLED's G, written out


def coupled_robot(n: int, seed: int):
    d = random_robot(n, seed).to_description()
    for w in d["wheels"]:
        w["transmission"] = dict(COUPLED)
    return load_robot(d)


def test_mujoco_applies_g_transpose_and_measures_g_qdot():
    robot = coupled_robot(4, 41)
    twin = Twin(robot)
    rng = np.random.default_rng(4)
    phi, xd, _ = random_drive(rng, robot)
    twin.set_state([0.0, 0.0, 0.1], phi, xd)
    tau_m = rng.normal(size=robot.m)
    twin.apply(tau_m)
    twin.forward()
    G = np.kron(np.eye(robot.n), G2)
    np.testing.assert_allclose(twin.joint_torques(), G.T @ tau_m, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(twin.motor_velocity(), G @ twin.joint_velocity(), rtol=1e-12, atol=1e-12)
    # the motors' power is the joints' (MuJoCo's numbers on both sides)
    assert twin.motor_torques() @ twin.motor_velocity() == pytest.approx(twin.joint_torques() @ twin.joint_velocity())


def delivered_error(robot, dt, phi, xd, xdd, settle=0.02) -> float:
    """|a - xddot| / |xddot| after `settle` s of allocating (motor torques, energy, daqp) the wrench the model
    says gives xddot at the twin's state and applying it through the tendons."""
    twin = Twin(robot, ContactSettings(timestep=dt))
    alloc = Allocator(robot, "energy", "daqp", delta=0.0)
    twin.set_state([0.0, 0.0, 0.3], phi, xd)
    for _ in range(int(round(settle / dt)) + 1):
        phi_k, xd_k = twin.steering(), twin.twist()
        r = alloc.step(phi_k, robot.required_wrench(phi_k, xd_k, xdd), twin.joint_velocity())
        assert r.status == "optimal" and r.wrench_residual < 1e-9
        twin.apply(r.torques)
        twin.step()
    twin.apply(r.torques)
    twin.forward()
    return float(np.linalg.norm(twin.acceleration() - xdd) / np.linalg.norm(xdd))


def test_allocated_motor_torques_deliver_the_acceleration_through_the_transmission():
    """The contact softness leaves an error first order in the timestep; extrapolated to dt -> 0 it is
    within 1e-3 of the acceleration (the direct robot's bound in test_twin_forward.py)."""
    robot = coupled_robot(4, 34)
    pytest.importorskip("daqp")
    rng = np.random.default_rng(204)
    phi, xd, xdd = random_drive(rng, robot)
    e2, e4 = (delivered_error(robot, dt, phi, xd, xdd) for dt in (5e-4, 2.5e-4))
    assert 1.5 < e2 / e4 < 2.6, (e2, e4)
    assert abs(2 * e4 - e2) <= 1e-3, (e2, e4)
