"""Torques allocated for a desired acceleration deliver it in MuJoCo, with contacts (issue 25, item 2).

MuJoCo's contacts are soft: the tyres creep by about the contact time constant times the contact points'
acceleration, and the acceleration they deliver is off by that much. The time constant is two timesteps
(twin/mjcf.py), so the error halves with the timestep: the test shows it does, and that the error
extrapolated to a zero timestep (Richardson: 2 e(dt/2) - e(dt)) is within 1e-3 of the acceleration."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from twinhelp import random_drive, random_robot  # noqa: E402

from allocator import Allocator  # noqa: E402
from twin.engine import Twin  # noqa: E402
from twin.mjcf import ContactSettings  # noqa: E402

SETTLE = 0.02  # s: contacts settle from a freshly set state (one mj_forward there is far off; measured: the
# error decays with a time constant of about 4 timesteps)


def delivered_error(robot, dt, phi, xd, xdd) -> float:
    """|a - xddot| / |xddot| after SETTLE s (a few contact time constants at the largest timestep) of
    allocating, every step, the wrench that the model says gives xddot at the twin's current state (energy
    criterion, daqp), then applying it."""
    twin = Twin(robot, ContactSettings(timestep=dt))
    alloc = Allocator(robot, "energy", "daqp", delta=0.0)
    twin.set_state([0.0, 0.0, 0.3], phi, xd)
    for k in range(int(round(SETTLE / dt)) + 1):
        phi_k, xd_k = twin.steering(), twin.twist()
        r = alloc.step(phi_k, robot.required_wrench(phi_k, xd_k, xdd), twin.joint_velocity())
        assert r.status == "optimal" and r.wrench_residual < 1e-9
        twin.apply(r.torques)
        if k == 0:
            twin.forward()
            first = np.linalg.norm(twin.acceleration() - xdd) / np.linalg.norm(xdd)
        twin.step()
    twin.apply(r.torques)
    twin.forward()
    assert first > 10 * (np.linalg.norm(twin.acceleration() - xdd) / np.linalg.norm(xdd))  # the pitfall
    return float(np.linalg.norm(twin.acceleration() - xdd) / np.linalg.norm(xdd))


@pytest.mark.parametrize("n, dynamics", [(3, "rigid"), (4, "paper"), (4, "rigid"), (6, "rigid")])
def test_allocated_torques_deliver_the_acceleration_within_the_contact_softness(n, dynamics):
    robot = random_robot(n, seed=30 + n, dynamics=dynamics)
    rng = np.random.default_rng(200 + n)
    phi, xd, xdd = random_drive(rng, robot)
    e1, e2, e4 = (delivered_error(robot, dt, phi, xd, xdd) for dt in (1e-3, 5e-4, 2.5e-4))
    assert 1.5 < e1 / e2 < 2.6 and 1.5 < e2 / e4 < 2.6, (e1, e2, e4)  # first order in the timestep
    assert abs(2 * e4 - e2) <= 1e-3, (e1, e2, e4)  # extrapolated to dt -> 0
