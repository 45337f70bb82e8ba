"""options.time_limit on the convex backends (the solvers' own time-limit settings, and the SQP's deadline).

A convex backend that runs out of time has no answer: allocate() raises TimeLimitReached (the service's 503
time_limit). The SQP of the barrier criteria returns its iterate instead, strictly inside the limits and on
C^T tau = F, with converged = False. A limit that is not reached changes nothing.
"""

from __future__ import annotations

import numpy as np
import pytest

from allocator import TimeLimitReached, allocate, load_robot
from allocator.backends import backend_spec

# backends whose solver has a time-limit setting (solvers.qp.TIME_LIMIT_SETTING)
TIMED = [("osqp", None), ("clarabel", None), ("cvxpy", "CLARABEL"), ("cvxpy", "OSQP"), ("cvxpy", "SCS"),
         ("qpsolvers:osqp", None), ("qpsolvers:clarabel", None), ("qpsolvers:highs", None), ("qpsolvers:scs", None)]
STEP = 600


def _args(paper_robot, paper_states, k=STEP):
    s = paper_states
    return dict(steering=s.steering[k], wrench=s.wrench[k], joint_velocity=s.joint_velocity[k])


@pytest.fixture(scope="module")
def paper_states(paper_robot):
    from allocator.trajectory import trajectory_states
    return trajectory_states(paper_robot)


@pytest.mark.parametrize("backend,solver", TIMED)
def test_a_tiny_time_limit_stops_the_solver(paper_robot, paper_states, backend, solver):
    if not backend_spec(backend).installed:
        pytest.skip(f"{backend} not installed")
    args = _args(paper_robot, paper_states)
    if solver is not None:
        args["solver"] = solver
    # a robot of its own: its backend workspaces are new, so no warm start sits at this step's solution already
    # (OSQP warm-started at the solution stops at iteration 0, before its first time check, and is right to)
    robot = load_robot("paper-4pcw")
    with pytest.raises(TimeLimitReached) as err:
        allocate(robot, **args, criterion="energy", backend=backend, delta=0.0, time_limit=1e-9)
    assert err.value.backend == backend
    # the same call without a limit, and with one it never reaches, answer
    free = allocate(robot, **args, criterion="energy", backend=backend, delta=0.0)
    roomy = allocate(robot, **args, criterion="energy", backend=backend, delta=0.0, time_limit=30.0)
    assert free.status == roomy.status == "optimal"
    assert np.max(np.abs(free.torques - roomy.torques)) <= 1e-7


@pytest.mark.parametrize("backend", ["osqp", "daqp", "qpsolvers:daqp", "qpsolvers:quadprog"])
def test_sqp_at_its_time_limit_returns_its_feasible_iterate(paper_robot, paper_states, backend):
    if not backend_spec(backend).installed:
        pytest.skip(f"{backend} not installed")
    args = _args(paper_robot, paper_states)
    r = allocate(paper_robot, **args, criterion="feasible_zone", backend=backend, time_limit=1e-9)
    assert not r.converged and "time limit" in r.message
    lo, up = paper_robot.torque_limits(args["joint_velocity"])
    assert np.all(r.torques > lo) and np.all(r.torques < up)
    assert r.wrench_residual <= 1e-9
    full = allocate(paper_robot, **args, criterion="feasible_zone", backend=backend)
    assert full.converged and full.objective <= r.objective + 1e-12
