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


# --- the default budget of the Python iterative methods (issue 27) --------------------------------------------
NARROW = 5e-7  # N m: joint 0's limits this wide keep gpm and newton iterating (energy_zone) for 20,000 iterations


def _narrow_case(robot):
    lo, up = (np.array(v, dtype=float) for v in robot.static_limits)
    lo[0], up[0] = 0.2, 0.2 + NARROW
    return dict(steering=[0.1, 0.2, 0.3, 0.4], wrench=[20.0, -10.0, 3.0], joint_velocity=[1, 0, 1, 0, 1, 0, 1, 0],
                limits=(lo, up)), lo, up


@pytest.mark.parametrize("backend,criterion", [("gpm", "energy_zone"), ("newton", "energy_zone"), ("gpm", "paper"),
                                               ("osqp", "feasible_zone"), ("daqp", "energy_zone"),
                                               ("qpsolvers:quadprog", "feasible_zone")])
def test_without_a_time_limit_the_python_loops_stop_at_the_default_budget(paper_robot, monkeypatch, backend,
                                                                         criterion):
    """Default options: gpm, newton and the SQP stop at deadlines.DEFAULT_SOLVE_BUDGET (here made tiny, so
    that no timing is involved) with their iterate, inside the limits and on the wrench, converged = False."""
    if not backend_spec(backend).installed:
        pytest.skip(f"{backend} not installed")
    from solvers import deadlines

    args, lo, up = _narrow_case(paper_robot)
    monkeypatch.setattr(deadlines, "DEFAULT_SOLVE_BUDGET", 1e-9)
    r = allocate(paper_robot, **args, criterion=criterion, backend=backend)
    assert not r.converged and "time limit" in r.message
    assert np.all(r.torques >= lo) and np.all(r.torques <= up)
    C = paper_robot.constraint_matrix(args["steering"])
    assert np.max(np.abs(C.T @ r.torques - np.asarray(args["wrench"]))) <= 1e-9


def test_gpm_with_default_options_ends_within_its_budget(paper_robot):
    """The case that ran gpm's 20,000 iterations (about 20 s) ends near the 0.9 s default budget (a loose bound:
    a loaded machine's scheduling, not the budget, sets the slack)."""
    import time

    args, lo, up = _narrow_case(paper_robot)
    t0 = time.perf_counter()
    r = allocate(paper_robot, **args, criterion="energy_zone", backend="gpm")
    assert time.perf_counter() - t0 < 5.0
    assert not r.converged and "time limit" in r.message
