"""Issue 13's reproducers, each a regression test (the fuzz families are in test_fuzz.py)."""

from __future__ import annotations

import numpy as np
import pytest

from allocator import AllocationInputError, Allocator, BackendFailure, allocate, load_robot
from fuzzgen import make_case

PHI = [0.1, 0.2, 0.3, 0.4]
QD = [1, 0, 1, 0, 1, 0, 1, 0]


def test_a_nearly_failed_motor_is_not_a_false_optimum():
    """Item 2: one joint's limits narrower than 1e-7 (a nearly failed motor): newton and gpm returned up to
    12x the QP backends' energy, labelled optimal. The joint is now fixed; every backend agrees."""
    robot = load_robot("paper-4pcw")
    lo, up = (np.array(v) for v in robot.torque_limits())
    lo[3], up[3] = -3e-8, 2e-8
    objs = {b: allocate(robot, PHI, [20.0, -10.0, 3.0], QD, backend=b, limits=(lo, up)).objective
            for b in ("osqp", "clarabel", "newton", "gpm", "qpsolvers:daqp")}
    best = min(objs.values())
    assert all(v <= best + 1e-5 * (1 + abs(best)) for v in objs.values()), objs


def test_barrier_results_never_optimal_with_an_infinite_objective():
    """Item 6: a barrier criterion whose torque was clipped onto a limit was returned optimal with objective
    inf. Along a corpus of hard cases every optimal energy_zone answer has a finite objective."""
    for seed in range(3, 400, 4):  # energy_zone cases of the fuzz corpus
        c = make_case(seed)
        for backend in ("osqp", "clarabel", "newton"):
            try:
                r = allocate(c.robot, c.steering, c.wrench, c.joint_velocity, criterion="energy_zone",
                             backend=backend, time_limit=1.0)
            except BackendFailure:
                continue
            if r.status == "optimal":
                assert np.isfinite(r.objective), (seed, backend)


@pytest.mark.parametrize("kwargs,field", [({"weights": 5.0}, "options.weights"), ({"delta": 1e300}, "options.delta"),
                                          ({"criterion": "nope", "backend": "osqp"}, "criterion")])
def test_inputs_that_once_passed_validation(kwargs, field):
    """Item 10: weights=5.0 raised TypeError; an unknown criterion was reported as 'backend cannot solve';
    delta=1e300 returned optimal with objective NaN."""
    with pytest.raises(AllocationInputError) as e:
        allocate("paper-4pcw", PHI, [1.0, 0, 0], **kwargs)
    assert e.value.field == field


def test_tiny_radius_is_refused():
    desc = {"wheels": [{"x": 0.2, "y": 0, "radius": 1e-300, "offset": 0.05},
                       {"x": -0.2, "y": 0, "radius": 0.05, "offset": 0.05}], "platform": {"mass": 10}}
    with pytest.raises(AllocationInputError) as e:
        load_robot(desc)
    assert e.value.field == "wheels[0].radius"


@pytest.mark.parametrize("backend", ["osqp", "clarabel", "cvxpy", "daqp"])
def test_answers_do_not_depend_on_earlier_calls(backend):
    """Item 11: the same problem's answer depended on what the backend solved before (up to 3.5e-5 N m).
    A reset Allocator answers as a fresh one (bit for bit; osqp, which keeps its set-up's scaling, to 1e-7 N m);
    a warm-started one within 1e-6 N m."""
    rng = np.random.default_rng(11)
    target = (PHI, [20.0, -10.0, 3.0], QD)
    fresh = Allocator("paper-4pcw", backend=backend).step(*target).torques
    alloc = Allocator("paper-4pcw", backend=backend)
    for _ in range(25):
        alloc.step(rng.uniform(-3, 3, 4), rng.normal(0, 30, 3), rng.normal(0, 2, 8))
    warm = alloc.step(*target).torques
    assert np.max(np.abs(warm - fresh)) <= 1e-6
    alloc.reset()
    again = alloc.step(*target).torques
    assert np.max(np.abs(again - fresh)) <= (1e-7 if backend == "osqp" else 0.0)


def test_exact_energy_on_narrow_limits_is_answered():
    """Item 9: osqp raised BackendFailure on 2.5 % of feasible fuzzed problems with narrow limits and the
    exact energy. Here no feasible one fails on osqp or clarabel, and both agree."""
    failures = {"osqp": 0, "clarabel": 0}
    compared = 0
    for seed in range(1, 700, 7):  # the "narrow" family
        c = make_case(seed)
        out = {}
        for backend in failures:
            try:
                out[backend] = allocate(c.robot, c.steering, c.wrench, c.joint_velocity, criterion="energy",
                                        backend=backend, delta=0.0, time_limit=1.0)
            except BackendFailure:
                failures[backend] += 1
        # an answer that stopped at its cap and says so (converged = False) claims no optimum: not compared
        if len(out) == 2 and all(r.status == "optimal" and r.converged for r in out.values()):
            compared += 1
            a, b = out["osqp"].objective, out["clarabel"].objective
            assert abs(a - b) <= 1e-5 * (1 + abs(b)), (seed, a, b)
    assert failures == {"osqp": 0, "clarabel": 0} and compared > 10


# --- item 8: a call's time with default options, and seed 20847 ------------------------------------------------
def test_newton_stops_on_a_tolerance_relative_to_the_gradient():
    """Item 8: newton's tolerance was absolute on the projected gradient; on a 31-caster robot with narrow limits
    (energy_zone, objective 1.3e6, gradient ~1e8) it cannot be met in floating point and newton ran its 20,000
    iterations (26 s). Relative to the gradient (feasibility.optimality_tolerance) it converges in a few."""
    c = make_case(99, max_wheels=32)
    r = allocate(c.robot, c.steering, c.wrench, c.joint_velocity, criterion=c.criterion, backend="newton")
    ref = allocate(c.robot, c.steering, c.wrench, c.joint_velocity, criterion=c.criterion, backend="osqp")
    assert len(c.steering) == 31 and r.status == "optimal" and r.converged, r.message
    assert r.iterations <= 50, r.iterations
    assert r.objective <= ref.objective + 1e-9 * abs(ref.objective)


@pytest.mark.parametrize("seed,wheels", [(123, 32), (4575, 8), (13903, 8)])
@pytest.mark.parametrize("backend", ["newton", "gpm"])
def test_null_space_descent_stops_when_stalled(backend, seed, wheels):
    """Item 8: a saturated energy_zone case (two aligned casters): the least-cost allocation of the reached
    wrench starts pinned in a sliver of the open box (barrier gradient ~1e28); every step moved tau by 4e-16 and
    the descent ran 20,000 of them (58 s newton, 72 s gpm). It now stops after STALL_ITERATIONS such steps.
    Seeds 4575 and 13903 (4 and 2 casters): the same, each ulp-sized step still lowering H by 1e-5 of itself
    (newton 33 s with default options; 1 s, the limit, in the fuzz run). Where the reached wrench's sliver has
    no width at all in floating point (closest_wrench's vertex differs in its last bits between hosts: seeds
    123 and 4575 on an AMD EPYC host) the descent stops at once for want of an interior start instead; both
    are the quick stop this test is about, and the allocation is saturated either way."""
    from allocator.feasibility import closest_wrench
    from allocator.interface import build_problem
    from solvers import gpm, newton

    c = make_case(seed, max_wheels=wheels)
    robot = load_robot(c.robot)
    problem = build_problem(robot, c.steering, c.wrench, c.joint_velocity, c.criterion)
    tau_t, missed = closest_wrench(problem.C, problem.wrench, problem.lower, problem.upper)
    import dataclasses
    second = dataclasses.replace(problem, wrench=problem.wrench - missed, warm_start=tau_t)
    sol = (newton if backend == "newton" else gpm).create().solve(second)
    assert (sol.iterations or 0) <= 5, (sol.iterations, sol.message)  # nullspace.STALL_ITERATIONS = 3 such steps
    assert ("stalled at floating-point resolution" in sol.message
            or "no torque strictly inside the limits meets the wrench" in sol.message), sol.message
    r = allocate(robot, c.steering, c.wrench, c.joint_velocity, criterion=c.criterion, backend=backend)
    assert r.status == "saturated"


def test_clarabel_almost_solved_answer_is_refined_to_the_optimum():
    """Seed 20847 (narrow limits, energy_zone): Clarabel ends AlmostSolved (barrier cones of 1/g ~ 1e5, gradient
    6e7) at a point that misses the wrench by 1.5e-5, where the criterion is 2e-4 below the optimum; the
    null-space refinement did reach the optimum but was discarded for not beating that infeasible point, and
    the polished answer came back 4e-5 (relative) above osqp/newton. The refinement now competes with the answer
    as polished onto C^T tau = F."""
    c = make_case(20847)
    objs = {b: allocate(c.robot, c.steering, c.wrench, c.joint_velocity, criterion=c.criterion, backend=b,
                        time_limit=1.0).objective for b in ("osqp", "clarabel", "newton", "cvxpy")}
    best = min(objs.values())
    assert all(v <= best + 1e-9 * abs(best) for v in objs.values()), objs


def spy_on_qpsolvers(monkeypatch, keyword: str) -> list:
    """The values of `keyword` that the qpsolvers backends pass to qpsolvers.solve_problem, call by call."""
    import qpsolvers

    import solvers.qpsolvers_ as Q

    seen: list = []
    solve = qpsolvers.solve_problem

    def spy(prob, solver, initvals=None, **kw):
        seen.append(kw.get(keyword))
        return solve(prob, solver=solver, initvals=initvals, **kw)

    monkeypatch.setattr(Q.qpsolvers, "solve_problem", spy)
    return seen


def test_proxqp_gets_an_iteration_cap_that_fits_the_time_limit(monkeypatch):
    """Item 8: ProxQP has no wall-clock limit (proxsuite's settings: max_iter, no time limit), so with
    time_limit = 0.5 it still took 31.7 s. Under a time limit each of its QPs now gets the iterations that fit
    in the time left (deadlines.iteration_cap), and the call takes the deadline path (the SQP's iterate,
    converged = False, or TimeLimitReached)."""
    from allocator import TimeLimitReached

    caps = spy_on_qpsolvers(monkeypatch, "max_iter")
    c = make_case(99, max_wheels=32)  # 31 casters, narrow limits, energy_zone: two of its QPs ran 2000 iterations
    try:
        r = allocate(c.robot, c.steering, c.wrench, c.joint_velocity, criterion=c.criterion,
                     backend="qpsolvers:proxqp", time_limit=0.3)
        assert r.converged or "time limit" in r.message, r.message
    except TimeLimitReached:
        pass
    assert caps and max(caps) < 2000, caps


def test_iteration_cap_is_what_fits_in_the_time_left():
    from solvers.deadlines import iteration_cap

    assert iteration_cap(None, 1e-3, 2000) == 2000  # no limit: the solver's own cap
    assert iteration_cap(0.5, 1e-3, 2000) == 500 and iteration_cap(10.0, 1e-3, 2000) == 2000
    assert iteration_cap(0.0, 1e-3, 2000) == 1


def test_unbounded_qp_solvers_run_under_a_budget_with_default_options(monkeypatch):
    """Item 8: with default options (no time limit) qpsolvers:scs took 10.3 s on fuzz seed 100529 (a nearly
    failed motor, saturated: SCS runs its 100,000 iterations before it gives up) and qpsolvers:osqp 7.7 s. The
    solvers without a bounded method now get deadlines.DEFAULT_SOLVE_BUDGET per backend solve, through their
    own time-limit setting."""
    limits = spy_on_qpsolvers(monkeypatch, "time_limit_secs")
    c = make_case(100529)
    allocate(c.robot, c.steering, c.wrench, c.joint_velocity, criterion=c.criterion, backend="qpsolvers:scs")
    assert limits and all(v is not None and v <= 1.0 for v in limits), limits  # deadlines.DEFAULT_SOLVE_BUDGET
