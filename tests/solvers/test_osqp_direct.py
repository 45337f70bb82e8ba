"""The osqp backend's per-step calls on osqp's extension solver (solvers.osqp_._Workspace) give exactly what
the public OSQP.update()/solve() give: same torques, iterations and statuses, step for step."""

from __future__ import annotations

import numpy as np
import pytest

from allocator import Allocator, load_robot
from allocator.trajectory import trajectory_states
from solvers.osqp_ import OSQPBackend


@pytest.fixture(scope="module")
def paper():
    robot = load_robot("paper-4pcw")
    return robot, trajectory_states(robot, duration=15.0)


def _twin(robot, criterion: str, direct: bool) -> Allocator:
    a = Allocator(robot, criterion, "osqp")
    a._backend = OSQPBackend("osqp", direct=direct)
    return a


@pytest.mark.parametrize("criterion", ["energy", "energy_zone", "min_norm"])
def test_direct_calls_equal_the_public_api_bit_for_bit(paper, criterion):
    robot, st = paper
    direct, public = _twin(robot, criterion, True), _twin(robot, criterion, False)
    scales = [1.0, 1.0, 30.0, 1.0, 1e-6]  # a wrench beyond reach (saturated) and a tiny one among them
    for k in range(0, len(st.time), 3):
        args = (st.steering[k], scales[k % len(scales)] * st.wrench[k], st.joint_velocity[k])
        a, b = direct.step(*args), public.step(*args)
        assert np.array_equal(a.torques, b.torques), k
        assert (a.status, a.iterations, a.message) == (b.status, b.iterations, b.message), k
    ws = next(iter(direct._backend._workspaces.values()))
    assert ws.ext is not None  # the direct path was the one taken
    assert all(w.ext is None for w in public._backend._workspaces.values())


def test_bounds_beyond_osqp_infinity_are_clipped_as_the_public_api_does(paper):
    """Rows with an infinite bound reach OSQP as +-OSQP_INFTY on both paths (the |.| lifting's [0, inf])."""
    robot, st = paper
    direct, public = _twin(robot, "energy", True), _twin(robot, "energy", False)
    for k in (5, 6, 7):
        limits = (np.full(robot.m, -50.0), np.full(robot.m, 50.0))
        a = direct.step(st.steering[k], st.wrench[k], st.joint_velocity[k], limits=limits)
        b = public.step(st.steering[k], st.wrench[k], st.joint_velocity[k], limits=limits)
        assert np.array_equal(a.torques, b.torques)
