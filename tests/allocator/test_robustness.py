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


@pytest.mark.parametrize("backend", ["osqp", "clarabel", "cvxpy"])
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
        if len(out) == 2 and all(r.status == "optimal" for r in out.values()):
            compared += 1
            a, b = out["osqp"].objective, out["clarabel"].objective
            assert abs(a - b) <= 1e-5 * (1 + abs(b)), (seed, a, b)
    assert failures == {"osqp": 0, "clarabel": 0} and compared > 10
