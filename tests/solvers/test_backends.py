"""Backend behaviour (issue 4): set-up once and updated in place, saturation, failure reporting."""

from __future__ import annotations

import numpy as np
import pytest

from allocator import Allocator, allocate, build_problem, load_robot
from allocator.backends import backend_spec
from allocator.feasibility import closest_wrench
from allocator.trajectory import trajectory_states

CONVEX = ["osqp", "clarabel", "cvxpy", "daqp", "qpsolvers:daqp", "qpsolvers:quadprog", "qpsolvers:proxqp",
          "qpsolvers:piqp", "qpsolvers:highs", "qpsolvers:osqp", "qpsolvers:clarabel", "qpsolvers:scs"]


@pytest.fixture(scope="module")
def steps():
    robot = load_robot("paper-4pcw")
    return robot, trajectory_states(robot, duration=30.0)


@pytest.mark.parametrize("name", ["osqp", "clarabel", "cvxpy", "daqp"])
def test_set_up_once_per_structure_and_updated_in_place(steps, name):
    """Along a trajectory an Allocator's backend keeps one solver (osqp, clarabel, daqp) or compiled model (cvxpy)
    per structure, and its in-place updated answers equal those of a backend built from scratch for every
    step."""
    robot, st = steps
    alloc = Allocator(robot, "energy", name)
    for k in range(0, 300, 10):
        a = alloc.step(st.steering[k], 30 * st.wrench[k], st.joint_velocity[k])
        fresh = backend_spec(name).create()
        p = build_problem(robot, st.steering[k], 30 * st.wrench[k], st.joint_velocity[k], "energy")
        b = fresh.solve(p)
        assert np.max(np.abs(a.torques - b.torques)) <= 1e-6
    cache = {"osqp": "_workspaces", "clarabel": "_solvers", "cvxpy": "_models", "daqp": "_workspaces"}[name]
    assert len(getattr(alloc._backend, cache)) == 1


@pytest.mark.parametrize("name", CONVEX)
@pytest.mark.parametrize("criterion", ["energy", "min_norm", "feasible_zone", "energy_zone"])
def test_infeasible_wrench_is_saturated_within_limits(name, criterion):
    robot = load_robot("paper-4pcw")
    phi, F, qd = [0.3, -0.2, 1.0, 2.0], [900.0, -400.0, 60.0], [1, -2, 0.5, 0, -1, 1, 2, -0.5]
    r = allocate(robot, phi, F, qd, criterion=criterion, backend=name)
    lo, up = robot.torque_limits(qd)
    assert r.status == "saturated"
    assert np.all(r.torques >= lo) and np.all(r.torques <= up)
    _, unalloc = closest_wrench(robot.constraint_matrix(phi), np.array(F), lo, up)
    assert np.allclose(r.unallocated_wrench, unalloc, atol=1e-6)


def test_cvxpy_underlying_solver_is_selectable_and_reports_trouble():
    from allocator import AllocationInputError
    args = ("paper-4pcw", [0.1, 0.2, 0.3, 0.4], [20, -10, 3], [1, 0, 1, 0, 1, 0, 1, 0])
    ref = allocate(*args, criterion="energy", backend="clarabel")
    for solver in ("OSQP", "SCS", "CLARABEL"):
        r = allocate(*args, criterion="energy", backend="cvxpy", solver=solver)
        assert np.max(np.abs(r.torques - ref.torques)) <= 1e-5
    with pytest.raises(AllocationInputError, match="OSQP") as e:  # OSQP cannot take the barrier's cones:
        allocate(*args, criterion="feasible_zone", backend="cvxpy", solver="OSQP")  # refused before solving
    assert e.value.field == "options.solver"


@pytest.mark.parametrize("name", ["clarabel", "cvxpy"])
def test_the_answer_does_not_depend_on_the_problems_solved_before(name):
    """Regression (full agreement run): Clarabel updated in place keeps the equilibration of the set-up's
    data, so after one failed-motor case another of the same structure came out 2.6e-3 N m (cvxpy, which
    warm-starts Clarabel that way: 2.0e-3) from a fresh solver's answer. Clarabel's equilibration is now off
    (an updated solver answers as a new one); cvxpy never warm-starts Clarabel."""
    from studies.agreement import failed_motor_cases, run_case

    cases = {c.label: c for c in failed_motor_cases(np.random.default_rng(20190102)) if "n=6" in c.label}
    target = cases["failed[3] n=6 frac=0.5"]
    fresh = run_case(backend_spec(name).create(), name, target, "energy_zone", 0.0)
    for before in ("failed[2] n=6 frac=0.5", "failed[6] n=6 frac=0.5", "failed[2] n=6 frac=1.5"):
        solver = backend_spec(name).create()
        run_case(solver, name, cases[before], "energy_zone", 0.0)
        after = run_case(solver, name, target, "energy_zone", 0.0)
        assert after.status == fresh.status == "optimal"
        assert np.abs(after.torques - fresh.torques).max() <= 1e-9, before


@pytest.mark.parametrize("criterion,delta", [("energy", 0.0), ("feasible_zone", None), ("energy_zone", 0.0)])
def test_clarabel_in_sequence_answers_as_fresh_over_the_corpus(criterion, delta):
    """Every 3rd agreement case solved in order on one backend: each answer is a fresh backend's, bit for bit
    (Clarabel updated in place, its equilibration off)."""
    from studies.agreement import corpus, run_case

    seq = backend_spec("clarabel").create()
    worst = 0.0
    for case in corpus()[::3]:
        a = run_case(seq, "clarabel", case, criterion, delta)
        b = run_case(backend_spec("clarabel").create(), "clarabel", case, criterion, delta)
        assert a.status == b.status, case.label
        if a.torques is not None:
            worst = max(worst, float(np.abs(a.torques - b.torques).max()))
    assert worst == 0.0
